"""Exact linearisation of the closed-loop step map (fbmm.step_jacobian, ClosedLoopStepMap.jacobian).

References:

* central differences of each force element's ``compute`` (independent loops written here) for the elements'
  analytical derivatives, and of Pinocchio's frame Jacobians for the kinematic Hessian as read by
  ``fbmm.forces.base.point_jacobians``;
* closed forms: the semi-implicit Euler map of a 1-DOF mass–spring–damper with its accelerometer filter, and of a
  1-DOF mass under a Python PID controller (an internal integrator state), derived by hand below;
* the central differences of the whole one-step map that the exact Jacobian replaces
  (``linearise(method="fd")``), on the planar and spatial scenarios, every vibration case and both controllers, in
  free motion and in contact (sliding and sticking friction), on both engines, with sensor noise and a control
  period of two steps, and with a force element written in Python (no analytical derivative).
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from test_analysis import MSD_URDF

import fbmm
from fbmm.analysis import FunctionStepMap, linearise
from fbmm.controller import Command, Measurement
from fbmm.forces import ForceElement, JointActuator, LinearSuspension, PlaneContact, PointActuator, Tyre
from fbmm.forces.base import point_jacobian, point_jacobians
from fbmm.step_jacobian import element_derivatives, own_derivative
from sims.cli import main
from sims.modal import ClosedLoop, ClosedLoopStepMap, analyse
from sims.scenario import load_scenario

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: The check of the issue: exact against the central differences it replaces, relative Frobenius norm.
TOLERANCE = 1e-6


def kinematics(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, hessians: bool = True) -> None:
    pin.forwardKinematics(model, data, q, v)
    pin.updateFramePlacements(model, data)
    pin.computeJointJacobians(model, data)
    if hessians:
        pin.computeJointKinematicHessians(model, data)


def random_state(robot: fbmm.Robot, seed: int, spread: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = pin.integrate(robot.model, robot.q0, spread * rng.normal(size=robot.nv))
    return q, rng.normal(size=robot.nv)


def central_tau(el: ForceElement, model: pin.Model, q: np.ndarray, v: np.ndarray,
                h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """∂τ/∂q (tangent) and ∂τ/∂v of ``el.compute`` by central differences, written out independently."""
    data = model.createData()
    nv = model.nv

    def tau(qq: np.ndarray, vv: np.ndarray) -> np.ndarray:
        kinematics(model, data, qq, vv, hessians=False)
        out = np.zeros(nv)
        el.compute(model, data, qq, vv, 0.0, out)
        return out

    dq, dv = np.zeros((nv, nv)), np.zeros((nv, nv))
    for k in range(nv):
        e = np.zeros(nv)
        e[k] = h
        dq[:, k] = (tau(pin.integrate(model, q, e), v) - tau(pin.integrate(model, q, -e), v)) / (2 * h)
        dv[:, k] = (tau(q, v + e) - tau(q, v - e)) / (2 * h)
    return dq, dv


def analytic_tau(el: ForceElement, model: pin.Model, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = model.createData()
    kinematics(model, data, q, v)
    el.compute(model, data, q, v, 0.0, np.zeros(model.nv))
    out = el.tau_derivatives(model, data, q, v, 0.0)
    assert out is not None
    return out


def assert_close(analytic: np.ndarray, reference: np.ndarray, rel: float = 1e-7) -> None:
    scale = max(float(np.max(np.abs(reference))), 1.0)
    assert np.max(np.abs(analytic - reference)) <= rel * scale, np.max(np.abs(analytic - reference))


# -- kinematic Hessian and element derivatives ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_point_jacobians_hessian_is_the_derivative_of_the_frame_jacobian(name: str) -> None:
    robot = fbmm.load_robot(name)
    model = robot.model
    q, v = random_state(robot, 3, 0.4)
    data, probe = model.createData(), model.createData()
    kinematics(model, data, q, v)
    h = 1e-6
    for fid in [robot.ee_frame_id, *(robot.frame_id(f) for f in robot.suspension_frames)]:
        jac, hess = point_jacobians(model, data, fid)
        assert jac.shape == (3, model.nv) and hess.shape == (3, model.nv, model.nv)
        for k in range(model.nv):
            e = np.zeros(model.nv)
            e[k] = h
            cols = []
            for sign in (1.0, -1.0):
                pin.computeJointJacobians(model, probe, pin.integrate(model, q, sign * e))
                pin.updateFramePlacements(model, probe)
                cols.append(point_jacobian(model, probe, fid))
            assert_close(hess[:, :, k], (cols[0] - cols[1]) / (2 * h), 1e-8)


def test_suspension_tyre_derivatives_match_central_differences() -> None:
    planar = fbmm.load_robot("planar")
    q, v = random_state(planar, 1)
    susp = next(el for el in planar.force_elements if isinstance(el, LinearSuspension))
    for a, b in zip(analytic_tau(susp, planar.model, q, v), central_tau(susp, planar.model, q, v), strict=True):
        assert_close(a, b)
    spatial = fbmm.load_robot("spatial")
    q, v = random_state(spatial, 2)
    tyres = [el for el in spatial.force_elements if isinstance(el, Tyre)]
    assert len(tyres) == 4
    for tyre in tyres:
        for a, b in zip(analytic_tau(tyre, spatial.model, q, v), central_tau(tyre, spatial.model, q, v), strict=True):
            assert_close(a, b)


@pytest.mark.parametrize("height", [-0.02, 0.03])
def test_unilateral_tyre_derivatives_in_compression_and_lifted(height: float) -> None:
    robot = fbmm.load_robot("spatial")
    q, v = robot.q0.copy(), 0.01 * random_state(robot, 4)[1]
    q[2] = height  # the base level, below (tyres compressed) or above (lifted) their unloaded height
    tyre = next(el for el in robot.force_elements if isinstance(el, Tyre))
    uni = Tyre(tyre.link, tyre.point, tyre.K1, tyre.K2, tyre.c, tyre.z0, unilateral=True, name=tyre.name)
    uni.bind(robot)
    a_q, a_v = analytic_tau(uni, robot.model, q, v)
    c_q, c_v = central_tau(uni, robot.model, q, v)
    assert_close(a_q, c_q)
    assert_close(a_v, c_v)
    assert (np.max(np.abs(a_q)) > 0) == (height < 0)


def test_plane_contact_and_actuator_derivatives_match_central_differences() -> None:
    sc = load_scenario("spatial", "avee")
    robot, model = sc.robot, sc.robot.model
    q = sc.q0.copy()
    data = model.createData()
    kinematics(model, data, q, np.zeros(robot.nv))
    p = data.oMf[robot.ee_frame_id].translation.copy()
    # a wall 5 mm behind the EE, with damping, and a point moving into it
    wall = PlaneContact(p + np.array([0.0, -0.005, 0.0]), [0.0, -1.0, 0.0], 1000.0, 20.0, 0.3)
    wall.bind(robot)
    _, v = random_state(robot, 5)
    v *= 0.01
    for a, b in zip(analytic_tau(wall, model, q, v), central_tau(wall, model, q, v), strict=True):
        assert_close(a, b)
    fn, dfn_q, dfn_v = wall.normal_force_derivatives(model, _with_kinematics(model, q, v), q, v)
    assert fn > 0 and np.max(np.abs(dfn_q)) > 0
    avee = PointActuator([robot.ee_frame], gate=wall, name="avee")
    avee.bind(robot)
    avee.set_command(np.array([1.7]))
    avcb = robot.actuators["avcb"]
    avcb.set_command(np.array([3.0, -2.0, 1.0, 0.5]))
    for act in (avee, avcb):
        for a, b in zip(analytic_tau(act, model, q, v), central_tau(act, model, q, v), strict=True):
            assert_close(a, b)
        data = _with_kinematics(model, q, v)
        b_u = act.command_derivative(model, data, q)
        ref = element_derivatives(act, model, q, v, 0.0, command=act.command)[2]
        assert b_u is not None and ref is not None
        assert_close(b_u, ref)
    planar = fbmm.load_robot("planar")
    joint = JointActuator(["y"], name="avcb")
    joint.bind(planar)
    b_u = joint.command_derivative(planar.model, planar.model.createData(), planar.q0)
    assert b_u is not None and b_u.shape == (4, 1) and b_u[1, 0] == 1.0 and np.sum(np.abs(b_u)) == 1.0


def _with_kinematics(model: pin.Model, q: np.ndarray, v: np.ndarray) -> pin.Data:
    data = model.createData()
    kinematics(model, data, q, v)
    return data


class _SubTyre(Tyre):
    """A tyre whose law is changed by a subclass: its inherited derivative is not its law's."""

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        before = tau.copy()
        super().compute(model, data, q, v, t, tau)
        tau[:] = before + 2.0 * (tau - before)


def test_a_subclass_that_changes_compute_is_finite_differenced() -> None:
    robot = fbmm.load_robot("spatial")
    tyre = next(el for el in robot.force_elements if isinstance(el, Tyre))
    sub = _SubTyre(tyre.link, tyre.point, tyre.K1, tyre.K2, tyre.c, tyre.z0, name=tyre.name)
    sub.bind(robot)
    assert own_derivative(tyre, "tau_derivatives") and not own_derivative(sub, "tau_derivatives")
    q, v = random_state(robot, 6)
    fd = element_derivatives(sub, robot.model, q, v, 0.0)
    ref = central_tau(sub, robot.model, q, v)
    assert_close(fd[0], ref[0])
    assert_close(fd[1], ref[1])


# -- closed forms -------------------------------------------------------------------------------------------
#: The 1-DOF model of tests/test_analysis.py without its suspension: a mass on a slide, actuated.
MASS_URDF = re.sub(r"<fbmm_suspension[^>]*/>", "", MSD_URDF)


def sensor_rows(n: int, dt: float, alpha: float, i_v: int, i_prev: int, i_acc: int) -> np.ndarray:
    """The accelerometer rows of the map: p⁺ = ẋ (the EE moves with the slide), α⁺ = (1 − a)α + a(ẋ − p)/dt."""
    rows = np.zeros((2, n))
    rows[0, i_v] = 1.0
    rows[1, i_v] = alpha / dt
    rows[1, i_prev] = -alpha / dt
    rows[1, i_acc] = 1.0 - alpha
    return rows


@pytest.mark.parametrize("engine", ["native", "reference"])
def test_mass_spring_damper_map_in_closed_form(engine: str) -> None:
    """x⁺ = x + dt v⁺, v⁺ = v + dt(−k x − c v)/m, and the filters of the two accelerometers (the EE and the body on
    the suspension, both moving with the slide); no force latency (no surface)."""
    m, k, c, dt = 2.0, 400.0, 3.0, 1e-3
    robot = fbmm.Robot("msd", MSD_URDF.format(m=m, k=k, c=c))
    loop = ClosedLoop(robot, dt=dt, q0=np.array([0.01]), engine=engine)
    op = loop.advance(loop.initial(), 10 * dt)
    smap = ClosedLoopStepMap(loop, op, axes=[0])
    assert smap.names == ["dq:slide", "v:slide", "acc_prev[0].x", "acc_prev[1].x", "acc_filt[0].x", "acc_filt[1].x",
                          "force_latency.x"]
    a_v = [-dt * k / m, 1.0 - dt * c / m]
    expected = np.zeros((7, 7))
    expected[1, :2] = a_v
    expected[0, :2] = [1.0 + dt * a_v[0], dt * a_v[1]]
    alpha = loop.sim.setup.alpha
    for p in range(2):
        expected[[2 + p, 4 + p]] = sensor_rows(7, dt, alpha, 1, 2 + p, 4 + p)
    assert np.max(np.abs(smap.jacobian() - expected)) < 1e-12
    assert np.max(np.abs(linearise(smap, method="fd") - expected)) < 1e-6


class PID:
    """u = −K_P x − K_D ẋ − K_I z on the slide, with ż = x integrated at the call (explicit Euler, z first)."""

    def __init__(self, kp: float, kd: float, ki: float, dt: float) -> None:
        self.kp, self.kd, self.ki, self.dt = kp, kd, ki, dt
        self.z = np.zeros(1)

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.z = np.zeros(1)

    def __call__(self, t: float, measurement: Measurement) -> Command:
        x, v = measurement.q[0], measurement.v[0]
        self.z = self.z + self.dt * x
        return Command(tau=np.array([-self.kp * x - self.kd * v - self.ki * self.z[0]]))

    def state(self) -> dict[str, np.ndarray]:
        return {"z": self.z.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self.z = np.array(state["z"], dtype=float)


@pytest.mark.parametrize("engine", ["native", "reference"])
def test_pid_loop_map_in_closed_form(engine: str) -> None:
    """A 1-DOF mass (no spring) under the PID: the controller's part of A_d in closed form.

    With u = −(K_P + K_I dt) x − K_D v − K_I z (z advanced first): z⁺ = z + dt x, v⁺ = v + dt u/m, x⁺ = x + dt v⁺.
    """
    m, kp, kd, ki, dt = 2.0, 300.0, 20.0, 500.0, 1e-3
    robot = fbmm.Robot("mass", MASS_URDF.format(m=m))
    assert list(robot.actuated) == [0] and robot.suspension_frames == []
    loop = ClosedLoop(robot, controller=PID(kp, kd, ki, dt), dt=dt, q0=np.array([0.02]), engine=engine)
    op = loop.advance(loop.initial(), 5 * dt)
    smap = ClosedLoopStepMap(loop, op, axes=[0])
    assert smap.names == ["dq:slide", "v:slide", "z[0]", "acc_prev[0].x", "acc_filt[0].x", "force_latency.x"]
    g = dt / m
    row_v = [-g * (kp + ki * dt), 1.0 - g * kd, -g * ki]
    expected = np.zeros((6, 6))
    expected[1, :3] = row_v
    expected[0, :3] = [1.0 + dt * row_v[0], dt * row_v[1], dt * row_v[2]]
    expected[2, [0, 2]] = [dt, 1.0]
    expected[3:5] = sensor_rows(6, dt, loop.sim.setup.alpha, 1, 3, 4)
    assert np.max(np.abs(smap.jacobian() - expected)) < 1e-9
    assert np.max(np.abs(linearise(smap, method="fd") - expected)) < 1e-6


# -- the scenarios: exact against the central differences it replaces --------------------------------------
def row_blocks(smap: ClosedLoopStepMap) -> dict[str, np.ndarray]:
    """Rows of each kind of state component: configuration, velocity, controller, sensors, force latency."""
    kinds = ["ctrl" if g == "controller" else "sensor" if g == "sensor" else "latency" if g == "contact"
             else n.split(":")[0] for n, g in zip(smap.names, smap.groups, strict=True)]
    return {k: np.array([i for i, kk in enumerate(kinds) if kk == k]) for k in dict.fromkeys(kinds)}


def compare(smap: ClosedLoopStepMap, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact and central-difference A_d; asserts the relative Frobenius error, whole and per row block."""
    x = smap.state() if x0 is None else x0
    exact = linearise(smap, x, method="exact")
    fd = linearise(smap, x, method="fd")
    assert np.linalg.norm(exact - fd) <= TOLERANCE * np.linalg.norm(fd)
    for kind, rows in row_blocks(smap).items():
        ref = np.linalg.norm(fd[rows])
        assert np.linalg.norm(exact[rows] - fd[rows]) <= TOLERANCE * ref, kind
    return exact, fd


def contact_force(loop: ClosedLoop, state: fbmm.State) -> tuple[float, float]:
    """The normal force and the friction of the first surface at the state (from a one-step record)."""
    res, _ = loop.run(state, loop.dt)
    name = loop.sim.surfaces[0].name
    return float(res.arrays[f"contact.{name}.normal_force"][0]), \
        float(np.linalg.norm(res.arrays[f"contact.{name}.friction"][0]))


#: Operating times: free motion (the approach) and in contact; the spatial scenario also on its circle.
#: The spatial approach is shortened (documented test choice) to keep the Python-controller cases quick.
OPS = {"planar": ({}, [("free", 1.0), ("contact", 2.5)]),
       "spatial": ({"approach_end": 2.0, "circle_start": 2.6},
                   [("free", 0.8), ("contact", 2.5), ("circle", 3.0)])}


@pytest.mark.parametrize("controller", ["smic", "impedance"])
@pytest.mark.parametrize("vibration", ["none", "avcb", "avee", "arm"])
@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_exact_matches_central_differences_on_the_scenarios(name: str, vibration: str, controller: str) -> None:
    overrides, ops = OPS[name]
    loop = ClosedLoop.from_scenario(load_scenario(name, vibration, controller, **overrides))
    state = loop.initial()
    for label, t in ops:
        state = loop.advance(state, t - state.t)
        fn, friction = contact_force(loop, state)
        assert (fn > 0) == (label != "free"), (label, fn)
        if name == "spatial" and label != "free":
            assert friction > 0  # mu = 0.3: the friction solve is differentiated
        compare(ClosedLoopStepMap(loop, state))


def test_sticking_friction_and_a_shifted_point() -> None:
    """Spatial in contact with friction large enough to stick (mu = 3: the EE sticks from 3.14 s to 4.27 s); also
    about x0 ≠ the operating point (dq ≠ 0)."""
    loop = ClosedLoop.from_scenario(load_scenario("spatial", "avee", mu=3.0))
    state = loop.advance(loop.initial(), 3.9)
    fn, friction = contact_force(loop, state)
    assert 0 < friction < 0.5 * 3.0 * fn  # well inside the cone
    res, _ = loop.run(state, loop.dt)
    assert res.arrays["contact.wall.sticking"][0] == 1.0
    smap = ClosedLoopStepMap(loop, state)
    compare(smap)
    x0 = smap.state()
    x0[:smap.model.nv] += 1e-4 * np.random.default_rng(0).normal(size=smap.model.nv)
    compare(smap, x0)


@pytest.mark.parametrize(("name", "t_op", "contact"), [("planar", 2.2, True), ("spatial", 0.5, False)])
def test_both_engines_give_the_same_jacobian(name: str, t_op: float, contact: bool) -> None:
    """Exact on either engine, against each other and the central differences: planar AVEE in sliding contact
    (mu = 0.3), spatial AVEE in free motion (the free-flyer base on its tyres)."""
    results = []
    for engine in ("native", "reference"):
        loop = ClosedLoop.from_scenario(load_scenario(name, "avee", mu=0.3), engine=engine)
        op = loop.advance(loop.initial(), t_op)
        assert (contact_force(loop, op)[1] > 0) == contact
        results.append(compare(ClosedLoopStepMap(loop, op))[0])
    assert np.linalg.norm(results[0] - results[1]) <= 1e-9 * np.linalg.norm(results[0])


def test_noise_and_a_control_period_of_two_steps() -> None:
    """Sensor noise (fixed draws per evaluation) and held commands over two steps per period."""
    sc = load_scenario("planar", "avee", mu=0.3, noise_q=1e-5, noise_force=0.02, noise_accel=0.05,
                       control_period=2e-3)
    loop = ClosedLoop.from_scenario(sc)
    assert loop.ctrl_every == 2
    compare(ClosedLoopStepMap(loop, loop.advance(loop.initial(), 2.2)))


class PythonSpring(ForceElement):
    """A spring pulling the EE towards a world point: a force element with no analytical derivative."""

    def __init__(self, anchor: np.ndarray, k: float) -> None:
        super().__init__("python_spring")
        self.anchor, self.k = np.asarray(anchor, dtype=float), k
        self.frame_id = -1

    def bind(self, robot: fbmm.Robot) -> None:
        self.frame_id = robot.ee_frame_id

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        d = self.anchor - data.oMf[self.frame_id].translation
        tau += pin.getFrameJacobian(model, data, self.frame_id, RF)[:3].T @ (self.k * d)


def test_a_python_force_element_without_derivative() -> None:
    sc = load_scenario("planar", "avcb")
    robot = sc.robot
    spring = PythonSpring(np.array([0.6, 0.0, 0.9]), 50.0)
    spring.bind(robot)
    robot.force_elements.append(spring)
    try:
        assert spring.tau_derivatives(robot.model, robot.model.createData(), robot.q0, robot.v0, 0.0) is None
        loop = ClosedLoop.from_scenario(sc)
        compare(ClosedLoopStepMap(loop, loop.advance(loop.initial(), 1.0)))
    finally:
        robot.force_elements.remove(spring)


# -- the API ------------------------------------------------------------------------------------------------
def test_linearise_methods() -> None:
    a = np.array([[0.9, 0.1], [-0.2, 0.8]])
    smap = FunctionStepMap(lambda x: a @ x, np.zeros(2), 0.01)
    assert np.allclose(linearise(smap), a) and np.allclose(linearise(smap, method="fd"), a)
    with pytest.raises(fbmm.ParameterError, match="jacobian"):
        linearise(smap, method="exact")
    with pytest.raises(fbmm.ParameterError, match="method"):
        linearise(smap, method="analytic")

    class WithJacobian(FunctionStepMap):
        def jacobian(self, x0: np.ndarray, eps: float, *, scale: Any = None) -> np.ndarray:
            return np.eye(3)

    with pytest.raises(fbmm.SimulationError, match="shape"):
        linearise(WithJacobian(lambda x: a @ x, np.zeros(2), 0.01), method="auto")


def test_exact_needs_the_start_of_a_control_period() -> None:
    loop = ClosedLoop.from_scenario(load_scenario("planar", "avee", control_period=2e-3))
    op = loop.sim.step(loop.advance(loop.initial(), 0.01), 1)  # one step into a period
    smap = ClosedLoopStepMap(loop, op)
    with pytest.raises(fbmm.ParameterError, match="control period"):
        smap.jacobian()
    assert linearise(smap, method="fd").shape == (len(smap.names),) * 2


def test_modes_command_linearise_option(capsys: pytest.CaptureFixture[str]) -> None:
    """``fbmm modes --linearise exact|fd``: the same base mode (the default is exact)."""
    args = ["modes", "planar", "--vibration", "avee", "--duration", "2.5", "--json"]
    modes = {}
    for option in ([], ["--linearise", "fd"], ["--linearise", "exact"]):
        assert main(args + option) == 0
        modes[tuple(option)] = json_of(capsys.readouterr().out)["base_mode"]
    lam = {k: complex(*v["eigenvalue"]) for k, v in modes.items()}
    assert lam[()] == lam[("--linearise", "exact")]
    assert abs(lam[()] - lam[("--linearise", "fd")]) < 1e-6 * abs(lam[()])
    ma = analyse("planar", "avee", duration=2.5, method="fd")
    assert math.isclose(abs(ma.base_mode().eigenvalue), abs(lam[("--linearise", "fd")]), rel_tol=1e-12)


def json_of(text: str) -> dict[str, Any]:
    return dict(json.loads(text))


@pytest.mark.parametrize(("name", "options"), [("planar", {}), ("spatial", {"endpoint_correction": True})])
def test_arm_damping_kernel_and_python_class_give_the_same_jacobian(name: str, options: dict[str, Any]) -> None:
    """The closed loop with arm damping linearised with the native kernel and with the Python controller: the same
    state vector (the controller's states under the same keys) and the same exact Jacobian, in contact."""
    sc = load_scenario(name, "arm", duration=2.5 if name == "planar" else 3.5, **options)
    out = []
    for native in (True, False):
        loop = ClosedLoop.from_scenario(sc, native_controller=native)
        assert (loop.sim._engine.controller_kernel is not None) == native
        op = loop.advance(loop.initial(), sc.duration)
        smap = ClosedLoopStepMap(loop, op)
        out.append((smap.names, smap.state(), smap.jacobian()))
    (names_n, x_n, a_n), (names_p, x_p, a_p) = out
    assert names_n == names_p and "arm_damping.shift[0]" in names_n
    assert ("endpoint.estimate[0]" in names_n) == bool(options)
    # the two runs to the operating point differ by rounding (measured: states 1e-10, Jacobians 7e-11 to 2e-10)
    np.testing.assert_allclose(x_n, x_p, rtol=0, atol=1e-8 * (1 + np.abs(x_p).max()))
    assert np.linalg.norm(a_n - a_p) <= 1e-8 * np.linalg.norm(a_p)
