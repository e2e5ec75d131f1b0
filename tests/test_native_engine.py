"""The native engine against the reference engine (the oracle) and the Python extension points.

References: ``fbmm/core/reference.py`` — the same physics in plain Python — per element on random states (1e-12) and
per step on random states, then whole runs of the scenarios; the Python noise generator (bit for bit); and a
Python force element written here from the tyre law, which must give what the native tyre gives.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import fbmm
import sims
from fbmm.core.extension import engine as native_module
from fbmm.noise import NoiseGenerator, det_log

RNG = np.random.default_rng(20261215)


def random_state(robot: fbmm.Robot, scale: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    q0 = robot.static_equilibrium(robot.q0)
    return pin.integrate(robot.model, q0, RNG.normal(0.0, scale, robot.nv)), RNG.normal(0.0, 0.3, robot.nv)


def test_noise_generator_is_bit_identical_to_python() -> None:
    mod = native_module()
    for seed in (0, 7, 2**33 + 1):
        g = NoiseGenerator(seed)
        assert mod.noise_normals(seed, 5000) == [g.normal() for _ in range(5000)]
    for x in RNG.uniform(1e-300, 1.0, 2000):
        assert mod.det_log(float(x)) == det_log(float(x))


@pytest.mark.parametrize("name", ["planar", "spatial", "ur5"])
def test_passive_elements_match_the_python_elements(name: str) -> None:
    """Every native force element and contact against its Python class, on random states, to 1e-12."""
    robot = fbmm.load_robot(name) if name != "ur5" else fbmm.mount("ur5")
    p_ee = robot.ee_position(robot.static_equilibrium(robot.q0))
    walls = [fbmm.PlaneContact(p_ee + [0.0, 0.0, 0.01], [0, 0, -1], 3000.0, 20.0, 0.4, name="ceiling"),
             fbmm.PlaneContact(p_ee - [0.01, 0.0, 0.0], [1, 0, 0], 2000.0, 5.0, 0.0, name="side")]
    sim = fbmm.Simulator(robot, walls)
    eng = sim._engine._eng
    setup = sim.setup
    data = robot.model.createData()
    for _ in range(20):
        q, v = random_state(robot, 0.02)
        t = float(RNG.uniform(0, 5))
        tau_native, values = eng.passive_forces(q, v, t)
        pin.forwardKinematics(robot.model, data, q, v)
        pin.updateFramePlacements(robot.model, data)
        pin.computeJointJacobians(robot.model, data)
        tau = np.zeros(robot.nv)
        for el, native_values in zip(setup.elements, values, strict=True):
            el.compute(robot.model, data, q, v, t, tau)
            flat = np.concatenate([np.ravel(x) for x in el.values.values()])
            np.testing.assert_allclose(native_values, flat, rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(flat))))
        np.testing.assert_allclose(tau_native, tau, rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(tau))))


SCENARIO_KW: dict[str, dict[str, Any]] = {
    "planar": {"duration": 1.7, "mu": 0.3, "approach_end": 1.2},
    "spatial": {"duration": 2.6, "approach_end": 2.2, "circle_start": 2.3},
    "ur5-wall": {"duration": 1.4},
    "panda-wall": {"duration": 1.4},
}


def step_compare(sc: sims.Scenario, steps: int, noise: bool) -> None:
    """One control period from the same copied state, in both engines, at several points of a run."""
    kw = {"sensors": fbmm.Sensors(fbmm.SensorNoise(q=1e-5, v=1e-4, force=0.01, accel=0.05), seed=3)} if noise \
        else {"sensors": sc.sensors}
    ref = fbmm.Simulator(sc.robot, sc.surface, sc.controller, dt=sc.dt, engine="reference", **kw)
    # the controller in Python in both engines: the plant's step is compared from one and the same state
    nat = fbmm.Simulator(sc.robot, sc.surface, sc.controller, dt=sc.dt, engine="native", native_controller=False, **kw)
    state = ref.reset(sc.q0, sc.v0)
    for _ in range(4):
        ref.step(state, steps)
        a = ref.step(state.copy(), 1)
        b = nat.step(state.copy(), 1)
        for name in ("q", "v"):
            x, y = getattr(a, name), getattr(b, name)
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(x))), err_msg=name)
        da, db = a.to_dict(), b.to_dict()
        for key in ("tau_cmd", "active_cmd", "sensor_prev", "sensor_acc", "friction_prev", "actuator_force_prev"):
            np.testing.assert_allclose(db[key], da[key], rtol=1e-10, atol=1e-10 * (1 + np.max(np.abs(da[key]))),
                                       err_msg=key)
        assert da["rng"] == db["rng"] and da["k"] == db["k"]


@pytest.mark.parametrize("noise", [False, True], ids=["clean", "noisy"])
def test_one_step_matches_the_reference_in_contact(noise: bool) -> None:
    sc = sims.load_scenario("planar", "avee", **SCENARIO_KW["planar"])
    step_compare(sc, 400, noise)


@pytest.mark.parametrize(("name", "vibration", "controller"), [
    ("planar", "none", "smic"), ("planar", "avcb", "smic"), ("planar", "avee", "smic"),
    ("planar", "avee", "impedance"), ("spatial", "avee", "smic"), ("spatial", "avcb", "smic"),
    ("ur5-wall", "avee", "smic"), ("panda-wall", "avcb", "smic"),
])
def test_whole_runs_match_the_reference(name: str, vibration: str, controller: str) -> None:
    """Closed-loop runs in contact (friction, AVEE/AVCB); the engines differ by rounding, which the loop
    amplifies slowly: trajectories agree to 1e-9 relative to their scale (1e-8 for the sticking friction, an
    ill-conditioned solve that amplifies the velocities' rounding by the inertia over dt, ~1e4)."""
    sc = sims.load_scenario(name, vibration, controller, **SCENARIO_KW[name])
    a = sims.run(sc, engine="reference")
    b = sims.run(sc, engine="native")
    assert a.contact_normal_force.max() > 0
    assert sorted(a.arrays) == sorted(b.arrays)
    friction = ("friction", "contact_force", "contact.", "force.wall", "force.roof", "ee_force_sensor", "info.e_f",
                "tau", "a")
    for key in a.arrays:
        x, y = np.asarray(a.arrays[key], dtype=float), np.asarray(b.arrays[key], dtype=float)
        scale = 1.0 + np.max(np.abs(x)) if x.size else 1.0
        tol = 1e-8 if key.startswith(friction) else 1e-9
        np.testing.assert_allclose(y, x, rtol=0, atol=tol * scale, err_msg=key)


class PythonTyre(fbmm.ForceElement):
    """The tyre law written again in Python on a frame: the extension protocol, not fbmm.Tyre."""

    def __init__(self, frame_id: int, K1: float, K2: float, c: float, z0: float, name: str) -> None:
        super().__init__(name)
        self.frame_id, self.K1, self.K2, self.c, self.z0 = frame_id, K1, K2, c, z0
        self.values = {"force": np.zeros(1), "compression": np.zeros(1)}

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        delta = self.z0 - data.oMf[self.frame_id].translation[2]
        vz = pin.getFrameVelocity(model, data, self.frame_id, rf).linear[2]
        f = (self.K1 * delta + self.K2) * delta - self.c * vz
        tau += pin.getFrameJacobian(model, data, self.frame_id, rf)[2] * f
        self.values["force"][0], self.values["compression"][0] = f, delta


def test_python_force_element_and_controller_are_called_back() -> None:
    """A spatial run whose four tyres are Python elements equals the run with the native tyres, and a Python
    controller's info is recorded at every sample."""
    sc = sims.load_scenario("spatial", "avee", duration=0.3)
    robot = sc.robot
    native_run = fbmm.simulate(robot, sc.q0, sc.v0, 0.3, sc.dt, sc.controller, sc.surface, engine="native")
    tyres = list(robot.force_elements)
    robot.force_elements = [PythonTyre(el.frame_id, el.K1, el.K2, el.c, el.z0, el.name) for el in tyres]
    try:
        sc2 = sims.load_scenario("spatial", "avee", duration=0.3)
        python_run = fbmm.simulate(robot, sc.q0, sc.v0, 0.3, sc.dt, sc2.controller, sc.surface, engine="native")
    finally:
        robot.force_elements = tyres
    for key in ("q", "v", "force.tyre_fl.force", "force.tyre_rr.compression", "info.s"):
        x, y = native_run.arrays[key], python_run.arrays[key]
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-10 * (1 + np.max(np.abs(x))), err_msg=key)
    assert np.all(python_run.arrays["force.tyre_fl.compression"] != 0.0)


class NaNAfter:
    """Zero torque, then NaN on the first arm joint from the 5th call on."""

    def reset(self, robot: fbmm.Robot, measurement: fbmm.Measurement) -> None:
        self.nv, self.k = robot.nv, 0

    def __call__(self, t: float, measurement: fbmm.Measurement) -> fbmm.Command:
        tau = np.zeros(self.nv)
        if self.k >= 5:
            tau[2] = np.nan
        self.k += 1
        return fbmm.Command(tau=tau)


def test_native_divergence_reports_like_the_reference() -> None:
    robot = fbmm.load_robot("planar")
    errors = []
    for engine in ("reference", "native"):
        with pytest.raises(fbmm.SimulationDiverged) as info:
            fbmm.simulate(robot, duration=0.1, controller=NaNAfter(), engine=engine)
        errors.append(info.value)
    a, b = errors
    assert (a.step, a.time, a.coordinate, str(a)) == (b.step, b.time, b.coordinate, str(b))
    assert len(a.result) == len(b.result) == 6
