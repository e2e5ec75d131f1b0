"""fbmm.ocp (issue 30): the plant is the engine's step, its derivatives are central differences', the solver's LQ
answer is the discrete Riccati equation's, and MPC's options and non-convergence are named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

import fbmm
import sims
from fbmm.ocp import (
    BaseDeflection,
    BaseVibration,
    ContactForce,
    Costs,
    EEPosition,
    Effort,
    Plant,
    Posture,
    StaticEffort,
)
from fbmm.ocp.plant import NodeDerivatives

crocoddyl = pytest.importorskip("crocoddyl")
from fbmm.ocp.solver import Plan, StateManifold, solve  # noqa: E402


def _planar_in_contact() -> tuple[sims.Scenario, np.ndarray, np.ndarray]:
    """The planar scenario and a state of its SMIC run pressing on the roof (and moving)."""
    sc = sims.load_scenario("planar", duration=2.0)
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 1700)
    return sc, state.q.copy(), state.v.copy()


def _spatial_in_contact() -> tuple[sims.Scenario, np.ndarray, np.ndarray]:
    """The spatial scenario at a state of its SMIC run on the wall (friction active)."""
    sc = sims.load_scenario("spatial")
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 3000)
    return sc, state.q.copy(), state.v.copy()


@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_node_step_is_the_engines(case: str) -> None:
    """Plant.step is Simulator.step of the same robot (a controller holding u), and the linearisation's own
    step repeats it to rounding."""
    sc, q, v = _planar_in_contact() if case == "planar" else _spatial_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 5, actuators=["avcb"])
    rng = np.random.default_rng(1)
    u = rng.normal(0.0, 2.0, plant.nu)
    x1 = plant.step(plant.state(q, v), u)

    class Hold:
        def reset(self, robot: fbmm.Robot, measurement: fbmm.Measurement) -> None:
            pass

        def __call__(self, t: float, measurement: fbmm.Measurement) -> fbmm.Command:
            tau, active = plant.command(u)
            return fbmm.Command(tau, {"avcb": active[:sc.robot.actuators["avcb"].size]})

    sim = fbmm.Simulator(sc.robot, sc.surface, Hold(), dt=sc.dt)
    state = sim.reset(q, v)
    sim.step(state, 5)
    assert np.array_equal(x1, plant.state(state.q, state.v))
    d = plant.derivatives(plant.state(q, v), u)
    assert np.allclose(d.x_next, x1, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_node_derivatives_against_central_differences(case: str) -> None:
    """F_x, F_u of a node of 5 steps against central differences of the engine's step on the manifold."""
    sc, q, v = _planar_in_contact() if case == "planar" else _spatial_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 5, actuators=["avcb"])
    u = np.linspace(-1.0, 1.0, plant.nu)
    x = plant.state(q, v)
    d = plant.derivatives(x, u)
    assert case == "planar" or d.friction_fd  # the spatial wall's friction is part of what is differentiated
    h = 1e-6
    fx = np.zeros_like(d.Fx)
    for k in range(plant.ndx):
        e = np.zeros(plant.ndx)
        e[k] = h
        fx[:, k] = (plant.difference(d.x_next, plant.step(plant.integrate(x, e), u))
                    - plant.difference(d.x_next, plant.step(plant.integrate(x, -e), u))) / (2 * h)
    fu = np.zeros_like(d.Fu)
    for k in range(plant.nu):
        e = np.zeros(plant.nu)
        e[k] = h
        fu[:, k] = (plant.difference(d.x_next, plant.step(x, u + e))
                    - plant.difference(d.x_next, plant.step(x, u - e))) / (2 * h)
    scale_x, scale_u = np.abs(fx).max(), np.abs(fu).max()
    assert np.abs(d.Fx - fx).max() <= 1e-5 * scale_x
    assert np.abs(d.Fu - fu).max() <= 1e-5 * scale_u


def test_cost_derivatives_against_central_differences() -> None:
    """The terms' Gauss-Newton Jacobians (EE position, contact force, base vibration, effort) against differences."""
    sc, q, v = _planar_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 1)
    costs = Costs(plant, [EEPosition(sc.trajectory, [0, 2], 1e3), ContactForce(2.25, weight=2.0),
                          BaseVibration(10.0), Posture([0, 2], lambda t: sc.q0 + 0.1 * t, [3.0, 4.0]),
                          Effort([0.1, 0.2, 0.3], plant.nu, np.ones(plant.nu))])
    x, u, t = plant.state(q, v), np.array([1.0, 2.0, -1.0]), 1.7
    _, r, rx, ru = costs.evaluate(x, u, t, derivatives=True)
    assert r.size == 2 + 1 + 1 + 2 + 3
    h = 1e-7
    num = np.column_stack([(costs.evaluate(plant.integrate(x, h * e), u, t)[1]
                            - costs.evaluate(plant.integrate(x, -h * e), u, t)[1]) / (2 * h)
                           for e in np.eye(plant.ndx)])
    assert np.allclose(rx, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
    num_u = np.column_stack([(costs.evaluate(x, u + h * e, t)[1] - costs.evaluate(x, u - h * e, t)[1]) / (2 * h)
                             for e in np.eye(plant.nu)])
    assert np.allclose(ru, num_u, atol=1e-8)


def test_solver_lq_equals_discrete_riccati() -> None:
    """crocoddyl's FDDP through fbmm's action model on a linear plant with quadratic costs: the first node's
    feedback gain and control are the infinite-horizon discrete Riccati solution's (scipy), the cost ½x₀ᵀPx₀."""
    rng = np.random.default_rng(0)
    n, m = 4, 2
    a = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    b = rng.standard_normal((n, m))
    q_w, r_w = np.diag([1.0, 2.0, 3.0, 4.0]), np.diag([0.5, 0.2])

    class Linear:
        nu, interval = m, 0.1

        def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
            return a @ x + b @ u

        def derivatives(self, x: np.ndarray, u: np.ndarray) -> NodeDerivatives:
            return NodeDerivatives(a @ x + b @ u, a, b, False)

        def control_limits(self) -> tuple[np.ndarray, np.ndarray]:
            return np.full(m, -np.inf), np.full(m, np.inf)

    class Quadratic:
        def __init__(self, terminal: bool) -> None:
            self.terminal = terminal

        def evaluate(self, x: np.ndarray, u: np.ndarray, t: float, derivatives: bool = False
                     ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
            wu = np.zeros((m, m)) if self.terminal else np.sqrt(r_w)
            r = np.concatenate([np.sqrt(q_w) @ x, wu @ u])
            return 0.5 * float(r @ r), r, np.vstack([np.sqrt(q_w), np.zeros((m, n))]), np.vstack([np.zeros((n, m)),
                                                                                                  wu])

    p = scipy.linalg.solve_discrete_are(a, b, q_w, r_w)
    k = np.linalg.solve(r_w + b.T @ p @ b, b.T @ p @ a)
    x0 = rng.standard_normal(n)
    for solver in ("fddp", "boxfddp"):
        plan = solve(Linear(), x0, Quadratic(False), Quadratic(True), 200, state=crocoddyl.StateVector(n),
                     solver=solver)
        assert plan.status == "converged"
        assert np.allclose(plan.K[0], k, rtol=0.0, atol=1e-8)
        assert np.allclose(plan.us[0], -k @ x0, atol=1e-8)
        assert plan.cost == pytest.approx(0.5 * x0 @ p @ x0, rel=1e-9)


def test_state_manifold_jacobians() -> None:
    """The free-flyer state manifold's integrate/difference Jacobians against central differences."""
    robot = fbmm.load_robot("spatial")
    st = StateManifold(robot.model)
    rng = np.random.default_rng(2)
    x0 = np.concatenate([robot.q0, rng.normal(size=robot.nv)])
    dx = 0.1 * rng.normal(size=2 * robot.nv)
    x1 = st.integrate(x0, dx)
    assert np.allclose(st.diff(x0, x1), dx, atol=1e-12)
    j0, j1 = st.Jdiff(x0, x1)
    ji0, ji1 = st.Jintegrate(x0, dx)
    h = 1e-6
    cols: dict[str, list[np.ndarray]] = {name: [] for name in ("d0", "d1", "i0", "i1")}
    for e in np.eye(2 * robot.nv):
        cols["d0"].append((st.diff(st.integrate(x0, h * e), x1) - st.diff(st.integrate(x0, -h * e), x1)) / (2 * h))
        cols["d1"].append((st.diff(x0, st.integrate(x1, h * e)) - st.diff(x0, st.integrate(x1, -h * e))) / (2 * h))
        cols["i0"].append((st.diff(x1, st.integrate(st.integrate(x0, h * e), dx))
                           - st.diff(x1, st.integrate(st.integrate(x0, -h * e), dx))) / (2 * h))
        cols["i1"].append((st.diff(x1, st.integrate(x0, dx + h * e))
                           - st.diff(x1, st.integrate(x0, dx - h * e))) / (2 * h))
    for mat, name in ((j0, "d0"), (j1, "d1"), (ji0, "i0"), (ji1, "i1")):
        assert np.allclose(mat, np.column_stack(cols[name]), atol=1e-7), name


@pytest.mark.parametrize("bad, match", [
    ({"weight": -1.0}, "EEPosition.weight"),
    ({"weight": float("nan")}, "EEPosition.weight"),
])
def test_negative_weight_is_a_named_error(bad: dict[str, float], match: str) -> None:
    """A weight < 0 or not finite is a ParameterError naming the term's weight."""
    with pytest.raises(fbmm.ParameterError, match=match):
        EEPosition(lambda t: (np.zeros(3),), weight=bad["weight"])


def test_horizon_below_one_is_a_named_error() -> None:
    """A horizon < 1 is a ParameterError naming 'horizon'."""
    sc = sims.load_scenario("planar")
    plant = Plant(sc.robot, sc.surface, sc.dt, 10)
    with pytest.raises(fbmm.ParameterError, match="'horizon'"):
        solve(plant, plant.state(sc.q0, sc.v0), None, None, 0)


def _short_plan(n_steps: int = 5, horizon: int = 10) -> tuple[Plant, Costs, Costs, np.ndarray, sims.Scenario]:
    sc, q, v = _planar_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, n_steps)
    from sims.planning import task_costs

    running, terminal = task_costs(sc, plant)
    return plant, running, terminal, plant.state(q, v), sc


def _plan_from_holding(plant: Plant, running: Costs, terminal: Costs, x0: np.ndarray, sc: sims.Scenario, nodes: int,
                       iterations: int) -> tuple[np.ndarray, list[np.ndarray], Plan]:
    """The holding torques, their rollout over ``nodes`` and a plan solved from it in ``iterations``."""
    from sims.planning import hold_torques

    guess = hold_torques(sc, plant)
    xs = [x0]
    for _ in range(nodes):
        xs.append(plant.step(xs[-1], guess))
    return guess, xs, solve(plant, x0, running, terminal, nodes, 0.0, xs=xs, us=[guess] * nodes,
                            max_iterations=iterations)


def test_planned_follows_its_plan_in_the_simulator() -> None:
    """controllers.Planned at the plan's interval in fbmm.Simulator retraces the plan's nodes: the engine steps
    what the planner stepped, and the feedback term is zero on the plan."""
    from controllers import Planned
    from controllers.planned import MPC_STATUS

    plant, running, terminal, x0, sc = _short_plan()
    guess, xs, plan = _plan_from_holding(plant, running, terminal, x0, sc, 10, 3)
    assert plan.status in ("converged", "max_iterations") and plan.feasible
    assert plan.cost < sum(running.evaluate(x, guess, 0.0)[0] for x in xs[:-1]) + terminal.evaluate(xs[-1], guess,
                                                                                                     0.0)[0]
    sim = fbmm.Simulator(sc.robot, sc.surface, Planned(plant, plan), dt=sc.dt, control_period=plant.interval)
    q0, v0 = plant.split(x0)
    state = sim.reset(q0, v0)
    for k in range(10):
        assert np.allclose(plant.state(state.q, state.v), plan.xs[k], rtol=0.0, atol=1e-12)
        sim.step(state, plant.n_steps)
    # the run's result says how its plan was solved; a plan that is not usable is refused, never followed
    res = fbmm.simulate(sc.robot, q0, v0, 0.05, sc.dt, Planned(plant, plan), sc.surface,
                        control_period=plant.interval)
    assert np.all(getattr(res, "info.plan_status") == MPC_STATUS[plan.status])
    assert np.all(getattr(res, "info.plan_iterations") == plan.iterations)
    for bad in (dataclasses.replace(plan, status="failed", message="a node raised"),
                dataclasses.replace(plan, status="max_iterations", gap=1e-3)):
        with pytest.raises(fbmm.SimulationError, match="not usable"):
            fbmm.simulate(sc.robot, q0, v0, 0.05, sc.dt, Planned(plant, bad), sc.surface,
                          control_period=plant.interval)


@pytest.mark.parametrize("options, name", [
    ({"horizon": 0}, "'horizon'"),
    ({"replan_period": 0.0015}, "'replan_period'"),
    ({"replan_period": -0.01}, "'replan_period'"),
    ({"control_period": 0.003, "replan_period": 0.03}, "'plant.interval'"),
    ({"max_iterations": 0}, "'max_iterations'"),
    ({"solver": "ipopt"}, "'solver'"),
    ({"force_integral": -1.0}, "'force_integral'"),
    ({"force_integral": float("nan")}, "'force_integral'"),
])
def test_mpc_bad_options_are_named_errors(options: dict[str, object], name: str) -> None:
    """A horizon < 1, a re-plan period that is not a multiple of the control period, a plan interval that is not
    one: ParameterErrors naming the option."""
    from controllers import MPC

    plant, running, terminal, _, _ = _short_plan()
    args: dict[str, object] = {"horizon": 5, "control_period": 1e-3, "replan_period": 0.01, **options}
    kwargs = {k: v for k, v in args.items() if k in ("max_iterations", "solver", "force_integral")}
    with pytest.raises(fbmm.ParameterError, match=name):
        MPC(plant, running, terminal, args["horizon"], args["control_period"], args["replan_period"],  # type: ignore[arg-type]
            **kwargs)  # type: ignore[arg-type]


def test_mpc_force_integral_integrates_the_measured_force_error() -> None:
    """MPC(force_integral=k): the ContactForce terms plan for F_d + I with dI/dt = k (F_d - f) from the sensor's
    normal force on the surface while it reads contact, held out of contact, |I| <= F_d, zero again at reset."""
    from controllers import MPC

    plant, running, terminal, x0, sc = _short_plan()
    mpc = MPC(plant, running, terminal, 5, sc.dt, plant.interval, force_integral=2.0)
    terms = [c for costs in (running, terminal) for c in costs.terms if isinstance(c, ContactForce)]
    f_d = terms[0].desired
    normal = sc.surface.normal

    def reading(f: float, contact: bool = True) -> fbmm.Measurement:
        return fbmm.Measurement(0.0, sc.q0, sc.v0, f * normal, contact, np.zeros(3), np.zeros((0, 3)),
                                surface_forces=(f * normal)[None, :], surface_contacts=np.array([contact]))

    for _ in range(10):  # 10 ms at 1 N below F_d
        mpc._integrate_force(reading(f_d - 1.0))
    assert mpc.force_offset == pytest.approx(10 * 2.0 * sc.dt * 1.0, rel=1e-12)
    assert all(c.desired == pytest.approx(f_d + mpc.force_offset, rel=1e-12) for c in terms)
    held = mpc.force_offset
    mpc._integrate_force(reading(0.0, contact=False))  # no contact: held
    assert mpc.force_offset == held
    for _ in range(100_000):  # far below for long: bounded by F_d
        mpc._integrate_force(reading(-100.0))
    assert mpc.force_offset == pytest.approx(f_d, rel=1e-12)
    mpc.reset(sc.robot, reading(0.0))
    assert mpc.force_offset == 0.0 and all(c.desired == f_d for c in terms)


def test_mpc_without_a_usable_plan_reports_it() -> None:
    """A solve that fails is a status, not a command: with a fallback the fallback commands (mpc_status 3);
    without one the run stops with a SimulationError naming the cause."""
    from controllers import MPC

    plant, _, terminal, x0, sc = _short_plan()

    class Broken:
        def evaluate(self, *args: object, **kwargs: object) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
            raise FloatingPointError("a cost that cannot be evaluated")

    q0, v0 = plant.split(x0)
    for fallback in (sc.controller, None):
        mpc = MPC(plant, Broken(), terminal, 5, sc.dt, plant.interval, fallback=fallback)
        if fallback is None:
            with pytest.raises(fbmm.SimulationError, match="MPC has no usable plan"):
                fbmm.simulate(sc.robot, q0, v0, 0.02, sc.dt, mpc, sc.surface)
            continue
        res = fbmm.simulate(sc.robot, q0, v0, 0.02, sc.dt, mpc, sc.surface)
        ref = fbmm.simulate(sc.robot, q0, v0, 0.02, sc.dt, sc.controller, sc.surface)
        assert np.all(getattr(res, "info.mpc_status") == 3.0)
        assert np.allclose(res.tau, ref.tau, rtol=0.0, atol=1e-9)


def test_mpc_guess_falls_back_on_the_last_plan_where_its_rollout_fails() -> None:
    """The warm start is the last plan rolled out under its own feedback; where that rollout leaves the model's
    physics (a plant far off the model), the rest of the guess is the last plan's own nodes at their times, not
    the measured state held (which the solver could not make feasible in two iterations: docs/STUDIES.md §8)."""
    from controllers import MPC

    plant, running, terminal, x0, sc = _short_plan()
    prev = _plan_from_holding(plant, running, terminal, x0, sc, 12, 2)[2]
    mpc = MPC(plant, running, terminal, 8, sc.dt, plant.interval)
    mpc.plan = prev
    t0 = 2 * plant.interval
    feasible = mpc._guess(t0, prev.xs[2])
    assert len(feasible[0]) == 9 and len(feasible[1]) == 8
    step, calls = plant.step, [0]

    def failing(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        calls[0] += 1
        if calls[0] > 3:
            raise fbmm.SimulationError("left the physics")
        return step(x, u)

    plant.step = failing  # type: ignore[method-assign]
    gx, gu = mpc._guess(t0, prev.xs[2])
    assert len(gx) == 9 and len(gu) == 8
    for j in range(3):  # the rollout's own nodes
        np.testing.assert_array_equal(gx[j + 1], feasible[0][j + 1])
        np.testing.assert_array_equal(gu[j], feasible[1][j])
    for j in range(3, 8):  # the last plan's, shifted by two nodes (held past its end)
        node = min(j + 2, 11)
        np.testing.assert_array_equal(gu[j], prev.us[node])
        np.testing.assert_array_equal(gx[j + 1], prev.xs[min(node + 1, 12)])


@pytest.mark.slow
def test_planar_mpc_closes_the_loop_and_beats_smic_alone_on_base_vibration() -> None:
    """``--controller mpc`` on the planar roof strike (the scenario's settings, 2.4 s: the contact at ~1.6-1.7 s
    and its transient) in fbmm.Simulator: every re-plan usable, the contact force held, and the base vibration
    after contact (docs/design.md §7, from the recorded state) below SMIC alone's on the same scenario."""
    smic = sims.run(sims.load_scenario("planar", duration=2.4))
    res = sims.run(sims.load_scenario("planar", controller="mpc", duration=2.4))
    status = getattr(res, "info.mpc_status")
    assert np.all(status <= 1.0)  # converged or a usable stop at the iteration limit; never held, never fallback
    m, m0 = res.metrics(force_desired=2.25), smic.metrics(force_desired=2.25)
    assert m["contact_onset_s"] is not None and abs(m["contact_force_steady_error_N"]) < 0.1
    assert m["base_vibration_rms_after_contact_m"] < m0["base_vibration_rms_after_contact_m"]


def _state_jacobians(plant: Plant, costs: Costs, x: np.ndarray, u: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The costs' residual, their R_x, and R_x by central differences on the manifold (controls ``u``, default
    zero; t = 0)."""
    u = np.zeros(plant.nu) if u is None else u
    _, r, rx, _ = costs.evaluate(x, u, 0.0, derivatives=True)
    h = 1e-7
    num = np.column_stack([(costs.evaluate(plant.integrate(x, h * e), u, 0.0)[1]
                            - costs.evaluate(plant.integrate(x, -h * e), u, 0.0)[1]) / (2 * h)
                           for e in np.eye(plant.ndx)])
    return r, rx, num


@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_base_deflection_derivative_and_its_zero(case: str) -> None:
    """BaseDeflection: zero at Robot.static_equilibrium, the flexible offset itself on the planar robot's linear
    suspension, and its Jacobian against central differences (in contact on both robots)."""
    sc, q, v = _planar_in_contact() if case == "planar" else _spatial_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 1)
    costs = Costs(plant, [BaseDeflection(1.0)])
    x = plant.state(q, v)
    r, rx, num = _state_jacobians(plant, costs, x)
    assert np.allclose(rx, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
    free = Costs(Plant(sc.robot, (), sc.dt, 1), [BaseDeflection(1.0)])  # no surface: the equilibrium of gravity
    q_eq = sc.robot.static_equilibrium(q)
    assert np.allclose(free.evaluate(plant.state(q_eq, 0 * v), np.zeros(plant.nu), 0.0)[1], 0.0, atol=1e-9)
    if case == "planar":
        dq = np.zeros(plant.nv)
        dq[sc.robot.flexible] = 1e-3
        r_off = free.evaluate(plant.state(pin.integrate(sc.robot.model, q_eq, dq), 0 * v), np.zeros(plant.nu), 0.0)[1]
        assert np.allclose(r_off, 1e-3, rtol=1e-9)


@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_static_effort_is_the_static_balance_and_its_derivatives(case: str) -> None:
    """StaticEffort in contact: its reference equals Pinocchio's RNEA at rest with the surface's force as an
    external force on the EE's joint (an independent static balance), its Jacobians central differences'."""
    sc, q, v = _planar_in_contact() if case == "planar" else _spatial_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 1)
    costs = Costs(plant, [StaticEffort(1.0, plant.nu)])
    x, u = plant.state(q, v), np.linspace(-1.0, 2.0, plant.nu)
    r, rx, num = _state_jacobians(plant, costs, x, u)
    assert np.allclose(rx, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
    model, data = sc.robot.model, sc.robot.model.createData()
    surface = plant.sim.setup.surfaces[0]  # bound to the model
    fn, _, _ = surface.normal_force_derivatives(model, costs.kinematics(x).data, q, v)
    assert fn > 1.0  # pressing on the surface
    frame = model.frames[sc.robot.ee_frame_id]
    pin.forwardKinematics(model, data, q)
    rot = data.oMi[frame.parentJoint].rotation
    f_local = rot.T @ (fn * np.asarray(surface.normal))
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    fext[frame.parentJoint] = pin.Force(f_local, np.cross(frame.placement.translation, f_local))
    hold = pin.rnea(model, data, q, np.zeros(model.nv), np.zeros(model.nv), fext)
    assert np.allclose(r, u - hold[plant.joints], atol=1e-9 * np.abs(hold).max())


def test_mpc_commands_the_scenarios_active_actuator_when_asked() -> None:
    """build_mpc(actuators=None) on the planar AVCB scenario: the plans command the AVCB actuator beside the joints
    (a non-zero active force in the run), every re-plan usable; by default they command the joints alone."""
    from sims.planning import build_mpc, mpc_settings

    sc = sims.load_scenario("planar", vibration="avcb", duration=1.75)
    assert mpc_settings(sc)["actuators"] == () and mpc_settings(sc, actuators=None)["actuators"] == ("avcb",)
    res = sims.run(dataclasses.replace(sc, controller=build_mpc(sc, actuators=None), controller_kind="mpc"))
    assert set(np.unique(np.asarray(getattr(res, "info.mpc_status")))) <= {1.0}
    assert np.max(res.active_force) > 0.1


def test_effort_reference_is_a_named_choice() -> None:
    """sims.planning.task_costs: the effort reference is "start" or "static" (StaticEffort), else a named error."""
    from sims.planning import task_costs

    sc = sims.load_scenario("planar", duration=0.1)
    plant = Plant(sc.robot, sc.surface, sc.dt, 1)
    kinds = {e: type(task_costs(sc, plant, effort=e)[0].terms[3]).__name__ for e in ("start", "static")}
    assert kinds == {"start": "Effort", "static": "StaticEffort"}
    from sims.planning import DEFLECTION_WEIGHTS

    deflection = [t for t in task_costs(sc, plant)[0].terms if isinstance(t, BaseDeflection)]
    assert len(deflection) == 1 and np.all(deflection[0].weight == DEFLECTION_WEIGHTS["planar"])
    assert not any(isinstance(t, BaseDeflection) for t in task_costs(sc, plant, {"deflection": 0.0})[0].terms)
    with pytest.raises(fbmm.ParameterError, match="'effort'"):
        task_costs(sc, plant, effort="gravity")


def test_posture_on_the_free_flyer_against_central_differences() -> None:
    """Posture on the spatial base's drive rows (x, y, yaw of the free flyer): its Jacobian on the manifold."""
    sc, q, v = _spatial_in_contact()
    plant = Plant(sc.robot, sc.surface, sc.dt, 1)
    costs = Costs(plant, [Posture(list(sc.robot.base), sc.q0, 2.0)])
    x = plant.state(q, v)
    r, rx, num = _state_jacobians(plant, costs, x)
    assert np.allclose(rx, num, atol=1e-7)
    assert np.allclose(r, 2.0 * pin.difference(sc.robot.model, sc.q0, q)[sc.robot.base])


def test_mpc_runs_the_same_on_both_engines() -> None:
    """``controllers.MPC`` in fbmm.Simulator on the reference engine: the run equals the native engine's (the two
    engines agree per step to rounding, and the plans, re-made from the measured state each 50 ms, follow)."""
    runs = {engine: sims.run(sims.load_scenario("planar", controller="mpc", duration=0.12), engine=engine)
            for engine in ("native", "reference")}
    nat, ref = runs["native"], runs["reference"]
    assert nat.meta["engine"] == "native" and ref.meta["engine"] == "reference"
    np.testing.assert_array_equal(getattr(nat, "info.mpc_status"), getattr(ref, "info.mpc_status"))
    np.testing.assert_allclose(ref.q, nat.q, rtol=0.0, atol=1e-12)  # measured 6e-18 m
    np.testing.assert_allclose(ref.tau, nat.tau, rtol=0.0, atol=1e-9)  # measured 1.9e-13 N·m of 4.9


def test_mpc_horizon_is_one_period_of_the_slowest_base_mode() -> None:
    """sims.planning's rule: the planar heave's 0.3 s (30 nodes of 10 ms), the spatial roll's 1.06 s (106 nodes);
    an explicit horizon wins, and the built controller takes the scenario's."""
    from sims.planning import MPC_HORIZON_S, build_mpc, mpc_settings

    assert MPC_HORIZON_S == {"planar": 0.3, "spatial": 1.06}
    planar, spatial = sims.load_scenario("planar"), sims.load_scenario("spatial")
    assert mpc_settings(planar)["horizon"] == 30 and mpc_settings(spatial)["horizon"] == 106
    assert mpc_settings(spatial, horizon=40)["horizon"] == 40
    assert build_mpc(spatial).horizon == 106
