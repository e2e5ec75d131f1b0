"""The force-element protocol and its worked example, SpringDamper (docs/design.md §4, "Force elements").

References: the exact discrete solution of semi-implicit Euler for a linear oscillator and the closed-form damped
oscillation (a slider on a spring), central differences of the element's force, the Python class against its
native twin, and a Python-only element against the same physics run natively.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import fbmm
from fbmm.errors import ParameterError
from sims.scenario import load_scenario

RNG = np.random.default_rng(11)

SLIDER = """<robot name="slider">
  <link name="world"/>
  <link name="cart"><inertial><origin xyz="0 0 0"/><mass value="{m}"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="x" type="prismatic"><parent link="world"/><child link="cart"/><axis xyz="1 0 0"/>
    <limit lower="-10" upper="10" effort="1e3" velocity="1e3"/></joint>
  <link name="ee"/>
  <joint name="ee_joint" type="fixed"><parent link="cart"/><child link="ee"/></joint>
  {tag}
</robot>"""


class PythonSpring(fbmm.SpringDamper):
    """The same law written again in Python only: redefining compute drops the native twin."""

    def compute(self, model, data, q, v, t, tau):  # type: ignore[no-untyped-def]
        super().compute(model, data, q, v, t, tau)


def slider(m: float = 2.0, tag: str = "") -> fbmm.Robot:
    return fbmm.Robot("slider", SLIDER.format(m=m, tag=tag), root="fixed")


@pytest.mark.parametrize("engine", ["native", "reference"])
@pytest.mark.parametrize("cls", [fbmm.SpringDamper, PythonSpring])
def test_slider_follows_the_exact_discrete_oscillator(engine: str, cls: type) -> None:
    """m q̈ = −k (q + 1 − L0) − c q̇ stepped by semi-implicit Euler, against the same recurrence written out."""
    m, k, c, rest, dt, n = 2.0, 800.0, 3.0, 0.9, 1e-3, 400
    robot = slider(m)
    robot.add_force_element(cls("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], k, c, rest))
    sim = fbmm.Simulator(robot, dt=dt, engine=engine)
    state = sim.reset(np.array([0.05]), np.array([0.0]))
    q, v = 0.05, 0.0
    for _ in range(n):
        sim.step(state, 1)
        v = v + dt * (-k * (q + 1.0 - rest) - c * v) / m
        q = q + dt * v
        assert state.q[0] == pytest.approx(q, rel=1e-12, abs=1e-14)
        assert state.v[0] == pytest.approx(v, rel=1e-12, abs=1e-12)


def test_slider_matches_the_closed_form_damped_oscillation() -> None:
    """At dt = 1e-5 the run is the continuous solution x(t) = A e^{−ζωt} cos(ω_d t) + x_eq to 1e-4."""
    m, k, c, rest, dt = 2.0, 800.0, 3.0, 0.9, 1e-5
    robot = slider(m)
    robot.add_force_element(fbmm.SpringDamper("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], k, c, rest))
    result = fbmm.simulate(robot, np.array([0.05]), np.array([0.0]), duration=0.5, dt=dt, record_every=100)
    w = math.sqrt(k / m)
    zeta = c / (2.0 * math.sqrt(k * m))
    wd = w * math.sqrt(1.0 - zeta**2)
    x_eq = rest - 1.0
    a = 0.05 - x_eq
    t = result.t
    exact = x_eq + a * np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    np.testing.assert_allclose(result.q[:, 0], exact, atol=1e-4 * abs(a))


def test_native_twin_equals_the_python_class_on_random_states() -> None:
    robot = fbmm.load_robot("spatial")
    spring = robot.add_force_element(fbmm.SpringDamper("base", [0.2, 0.1, 0.3], "link3", [0.0, 0.05, 0.1],
                                                       1500.0, 12.0, 0.4, name="strut"))
    twin = spring.to_native(robot.nv)
    assert type(twin).__name__ == "SpringDamper"
    sim = fbmm.Simulator(robot)
    eng = sim._engine._eng
    data = robot.model.createData()
    for _ in range(20):
        q = pin.integrate(robot.model, robot.q0, RNG.normal(0.0, 0.3, robot.nv))
        v = RNG.normal(0.0, 0.5, robot.nv)
        tau_native, values = eng.passive_forces(q, v, 0.0)
        pin.forwardKinematics(robot.model, data, q, v)
        pin.updateFramePlacements(robot.model, data)
        pin.computeJointJacobians(robot.model, data)
        tau = np.zeros(robot.nv)
        for el in sim.setup.elements:
            el.compute(robot.model, data, q, v, 0.0, tau)
        np.testing.assert_allclose(tau_native, tau, rtol=1e-12, atol=1e-12 * (1 + np.abs(tau).max()))
        mine = sim.setup.elements[[e.name for e in sim.setup.elements].index("strut")]
        np.testing.assert_allclose(values[[e.name for e in sim.setup.elements].index("strut")],
                                   [mine.values["force"][0], mine.values["length"][0]], rtol=1e-12)


def test_derivatives_against_central_differences() -> None:
    robot = fbmm.load_robot("spatial")
    spring = robot.add_force_element(fbmm.SpringDamper("base", [0.2, 0.1, 0.3], "link3", [0.0, 0.05, 0.1],
                                                       1500.0, 12.0, 0.4, name="strut"))
    model, data = robot.model, robot.model.createData()

    def tau(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        out = np.zeros(model.nv)
        spring.compute(model, data, q, v, 0.0, out)
        return out

    for _ in range(5):
        q = pin.integrate(model, robot.q0, RNG.normal(0.0, 0.3, model.nv))
        v = RNG.normal(0.0, 0.5, model.nv)
        tau(q, v)
        pin.computeJointKinematicHessians(model, data)
        dq, dv = spring.tau_derivatives(model, data, q, v, 0.0)
        h = 1e-6
        fd_q = np.column_stack([(tau(pin.integrate(model, q, h * e), v) - tau(pin.integrate(model, q, -h * e), v))
                                / (2 * h) for e in np.eye(model.nv)])
        fd_v = np.column_stack([(tau(q, v + h * e) - tau(q, v - h * e)) / (2 * h) for e in np.eye(model.nv)])
        scale = 1.0 + np.abs(fd_q).max()
        np.testing.assert_allclose(dq, fd_q, atol=1e-6 * scale)
        np.testing.assert_allclose(dv, fd_v, atol=1e-6 * (1.0 + np.abs(fd_v).max()))


def test_energy_is_conserved_without_damping() -> None:
    """An undamped spring made from its URDF tag conserves the integrator's modified energy to rounding."""
    robot = slider(tag='<fbmm_spring name="s" link_a="world" xa="-1" ya="0" za="0" link_b="cart" xb="0" yb="0" '
                      'zb="0" k="500" rest="0.8"/>')
    (spring,) = robot.force_elements
    assert isinstance(spring, fbmm.SpringDamper) and spring.k == 500.0 and spring.c == 0.0
    result = fbmm.simulate(robot, np.array([0.1]), np.array([0.0]), duration=1.0, dt=1e-4)
    kinetic = [pin.computeKineticEnergy(robot.model, robot.model.createData(), q, v)
               for q, v in zip(result.q, result.v, strict=True)]
    energy = np.array(kinetic) + [robot.potential_energy(q) for q in result.q]
    # Semi-implicit Euler (v first, then q with the new v) conserves H = E − (dt/2)·k·x·v exactly for a linear
    # spring (x the stretch): E itself swings by ω·dt·E peak to peak and never drifts.
    dt, stretch = 1e-4, result.q[:, 0] + 1.0 - 0.8
    modified = energy - 0.5 * dt * 500.0 * stretch * result.v[:, 0]
    assert np.ptp(modified) < 1e-9 * energy[0]
    assert np.ptp(energy) == pytest.approx(math.sqrt(500.0 / 2.0) * dt * energy[0], rel=1e-2)


def test_python_element_keeps_the_native_kernels_and_the_equilibrium_solver() -> None:
    """A Python-only element is called back by the engine, its controller kernels and its equilibrium solver."""
    def run(cls: type) -> tuple[np.ndarray, fbmm.Simulator]:
        sc = load_scenario("spatial", vibration="avee")
        sc.robot.add_force_element(cls("base", [0.2, 0.1, 0.3], "link3", [0.0, 0.05, 0.1], 800.0, 8.0, 0.45,
                                       name="strut"))
        sim = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"])
        state = sim.reset(sc.robot.static_equilibrium(sc.q0), sc.v0)
        sim.step(state, 300)
        return np.array(state.q), sim

    q_native, sim_native = run(fbmm.SpringDamper)
    q_python, sim_python = run(PythonSpring)
    assert sim_native._engine.controller_kernel is not None
    assert sim_python._engine.controller_kernel is not None  # the kernel runs with the Python element
    np.testing.assert_allclose(q_python, q_native, rtol=0, atol=1e-10)

    robot = fbmm.load_robot("spatial")
    robot.add_force_element(PythonSpring("base", [0.2, 0.1, 0.3], "link3", [0.0, 0.05, 0.1], 800.0, 8.0, 0.45))
    qs = np.tile(robot.q0, (2, 1))
    assert robot._native_equilibrium() is not None
    np.testing.assert_allclose(robot.static_equilibria(qs)[0], robot.static_equilibrium(robot.q0), atol=1e-9)


def test_the_element_declares_what_the_engine_needs() -> None:
    robot = slider()
    spring = robot.add_force_element(fbmm.SpringDamper("universe", [-1.0, 0.0, 0.0], "cart", [0, 0, 0], 800.0))
    limits = fbmm.stability_estimate(robot, np.array([0.0]))
    assert limits["spring"] == pytest.approx(2.0 / math.sqrt(800.0 / 2.0))  # 2/ω, m = 2 kg
    assert robot.flexible.size == 0 and spring.base_support() is None

    class MyTyre(fbmm.Tyre):
        def compute(self, model, data, q, v, t, tau):  # type: ignore[no-untyped-def]
            super().compute(model, data, q, v, t, tau)

    assert MyTyre("base", [0, 0, 0], 0.0, 1e4, 10.0).to_native(6) is None
    assert PythonSpring("universe", [0, 0, 0], "cart", [0, 0, 0], 1.0).to_native(1) is None


@pytest.mark.parametrize("bad", ["spring", fbmm.PlaneContact([0, 0, 0], [0, 0, 1], 1e4),
                                 fbmm.JointActuator(["x"])])
def test_add_force_element_refuses_what_is_not_a_passive_element(bad: object) -> None:
    with pytest.raises(ParameterError, match="'element'"):
        slider().add_force_element(bad)  # type: ignore[arg-type]


def test_add_force_element_refuses_a_name_taken() -> None:
    robot = slider()
    robot.add_force_element(fbmm.SpringDamper("universe", [0, 0, 0], "cart", [0, 0, 0], 1.0))
    with pytest.raises(ParameterError, match="taken"):
        robot.add_force_element(fbmm.SpringDamper("universe", [0, 0, 0], "cart", [0, 0, 0], 1.0))
