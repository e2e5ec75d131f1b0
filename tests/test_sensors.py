"""Sensors: seeded noise, noise-free pass-through, and the accelerometer's first-order filter.

The accelerometer reference is analytic: the derivative ``a(t) = Aω cos ωt`` of ``v(t) = A sin ωt`` through
the continuous low-pass ``τ ẏ + y = a`` (τ = 1/(2π f_c)) from y(0) = 0 has

    y(t) = Aω / (1 + (ωτ)²) · (cos ωt + ωτ sin ωt − e^{−t/τ}),

steady-state gain 1/√(1 + (ωτ)²) and lag atan(ωτ)/ω. The sensor discretises it at dt (a backward
difference, half a step late, then backward Euler), so the comparison allows first-order-in-dt error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import fbmm
from fbmm.controller import Command, Measurement
from fbmm.sensors import SensorNoise, Sensors
from sims.scenario import load_scenario

NOISE = SensorNoise(q=1e-4, v=1e-3, force=0.05, accel=0.02)


def measurement_sequence(sensors: Sensors, n: int = 50) -> list[Measurement]:
    """``n`` measurements of a fixed planar state with changing accelerometer input."""
    robot = fbmm.load_robot("planar")
    dt = 1e-3
    st = sensors.initial_state(2)
    out = []
    for k in range(n):
        sensors.update(st, np.full((2, 3), 0.01 * k**2), dt, sensors.filter_gain(dt))
        out.append(sensors.measure(st, k * dt, robot.q0, np.zeros(robot.nv), np.array([0.0, 0.0, 1.0]), True,
                                   robot.model))
    return out


def as_arrays(ms: list[Measurement]) -> np.ndarray:
    return np.concatenate([np.concatenate([m.q, m.v, m.ee_force, m.ee_acceleration, m.base_acceleration.ravel()])
                           for m in ms])


def test_noise_is_reproducible_from_the_seed() -> None:
    a = as_arrays(measurement_sequence(Sensors(NOISE, seed=7)))
    b = as_arrays(measurement_sequence(Sensors(NOISE, seed=7)))
    np.testing.assert_array_equal(a, b)  # bit-identical
    reused = Sensors(NOISE, seed=7)
    first = as_arrays(measurement_sequence(reused))
    np.testing.assert_array_equal(first, as_arrays(measurement_sequence(reused)))  # each run re-seeds
    c = as_arrays(measurement_sequence(Sensors(NOISE, seed=8)))
    assert not np.array_equal(a, c)
    clean = as_arrays(measurement_sequence(Sensors()))
    assert not np.array_equal(a, clean)


@pytest.mark.slow
def test_noisy_runs_are_bit_identical_for_a_seed() -> None:
    """A whole closed-loop run with noisy sensors is reproducible from its seed and differs across seeds."""
    noise = {"noise_q": 1e-4, "noise_v": 1e-3, "noise_force": 0.05, "noise_accel": 0.02}

    def run(seed: int) -> fbmm.Result:
        return load_scenario("planar", "avcb", duration=0.3, seed=seed, **noise).run()

    r1, r2, r3 = run(3), run(3), run(4)
    assert sorted(r1.arrays) == sorted(r2.arrays)
    for key in r1.arrays:
        np.testing.assert_array_equal(r1.arrays[key], r2.arrays[key], err_msg=key)
    assert not np.array_equal(r1.q, r3.q)


def test_free_flyer_configuration_noise_keeps_a_unit_quaternion() -> None:
    robot = fbmm.load_robot("spatial")
    s = Sensors(SensorNoise(q=0.01), seed=1)
    st = s.initial_state(5)
    s.update(st, np.zeros((5, 3)), 1e-3, s.filter_gain(1e-3))
    m = s.measure(st, 0.0, robot.q0, np.zeros(robot.nv), np.zeros(3), False, robot.model)
    assert not np.array_equal(m.q, robot.q0)
    assert abs(np.linalg.norm(m.q[3:7]) - 1.0) < 1e-12


class Probe:
    """A controller that commands nothing and keeps every measurement."""

    def __init__(self) -> None:
        self.seen: list[Measurement] = []

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.nv = robot.nv

    def __call__(self, t: float, measurement: Measurement) -> Command:
        self.seen.append(measurement)
        return Command(tau=np.zeros(self.nv))


def test_zero_noise_reports_the_true_state() -> None:
    """Noise-free sensors in a run: q, v, the contact switch and the force sensor are the simulator's."""
    robot = fbmm.load_robot("planar")
    q0 = robot.q0.copy()
    p0 = robot.ee_position(q0)
    # The arm falls under gravity (no torque) and its EE drops onto a floor 2 cm below it.
    floor = fbmm.PlaneContact([0.0, 0.0, p0[2] - 0.02], [0.0, 0.0, 1.0], 1000.0, 0.0, 0.0, name="floor")
    probe = Probe()
    res = fbmm.simulate(robot, q0, None, 0.4, 1e-3, probe, floor)
    assert len(probe.seen) == len(res.t)
    q = np.array([m.q for m in probe.seen])
    v = np.array([m.v for m in probe.seen])
    f = np.array([m.ee_force for m in probe.seen])
    contact = np.array([m.in_contact for m in probe.seen])
    np.testing.assert_array_equal(q, res.q)
    np.testing.assert_array_equal(v, res.v)
    np.testing.assert_array_equal(f, res.contact_force)  # mu = 0 and no AVEE: the surface force alone
    np.testing.assert_array_equal(contact, res.contact_normal_force > 0.0)
    assert contact.any() and not contact.all()
    np.testing.assert_array_equal([m.t for m in probe.seen], res.t)


def lowpass_of_derivative(t: np.ndarray, amp: float, omega: float, tau: float) -> np.ndarray:
    """Analytic response of τ ẏ + y = d/dt(amp·sin ωt), y(0) = 0."""
    wt = omega * tau
    return amp * omega / (1.0 + wt**2) * (np.cos(omega * t) + wt * np.sin(omega * t) - np.exp(-t / tau))


@pytest.mark.parametrize(("cutoff", "freq"), [(50.0, 5.0), (10.0, 3.0), (20.0, 8.0)])
def test_accelerometer_is_the_documented_first_order_filter(cutoff: float, freq: float) -> None:
    """The estimate of a sinusoidal velocity's derivative converges to the analytic low-pass response.

    Tolerances, first order in dt (ω·dt = 0.019 to 0.050 here):
    * after 5τ, |a_est(t) − y(t − dt/2)| ≤ (ω dt / 2)·Aω  (measured 0.26 %–0.87 % of Aω against 0.94 %–2.5 %);
    * steady-state gain within ω dt / 2 relative of 1/√(1 + (ωτ)²) (measured ≤ 0.9 %);
    * steady-state lag within dt of atan(ωτ)/ω (measured 0.43–0.49 ms later: the backward difference's
      half step).
    """
    dt = 1e-3
    tau = 1.0 / (2.0 * math.pi * cutoff)
    omega = 2.0 * math.pi * freq
    amp = 0.2
    s = Sensors(accel_cutoff=cutoff)
    st = s.initial_state(1)
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    est = np.zeros_like(t)
    for k, tk in enumerate(t):
        s.update(st, np.array([[0.0, amp * math.sin(omega * tk), 0.0]]), dt, s.filter_gain(dt))  # along world y
        m = s.measure(st, tk, np.zeros(1), np.zeros(1), np.zeros(3), False)
        assert m.ee_acceleration[0] == 0.0 and m.ee_acceleration[2] == 0.0
        est[k] = m.ee_acceleration[1]
    peak = amp * omega
    tol = 0.5 * omega * dt
    after = t > 5.0 * tau
    ref = lowpass_of_derivative(t - dt / 2, amp, omega, tau)
    assert np.max(np.abs(est - ref)[after]) <= tol * peak
    # Steady state: fit a cos + b sin over the last second.
    last = t >= 1.0
    basis = np.column_stack([np.cos(omega * t[last]), np.sin(omega * t[last])])
    (a, b), *_ = np.linalg.lstsq(basis, est[last], rcond=None)
    gain = math.hypot(a, b) / peak
    lag = math.atan2(b, a) / omega
    gain_ref = 1.0 / math.sqrt(1.0 + (omega * tau) ** 2)
    lag_ref = math.atan(omega * tau) / omega
    assert abs(gain / gain_ref - 1.0) <= tol, (gain, gain_ref)
    assert 0.0 <= lag - lag_ref <= dt, (lag, lag_ref)


def test_sensor_parameters_are_checked() -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        Sensors(accel_cutoff=0.0)
    assert info.value.name == "accel_cutoff"
    with pytest.raises(fbmm.ParameterError) as info:
        SensorNoise(force=-1.0)
    assert info.value.name == "noise.force"
