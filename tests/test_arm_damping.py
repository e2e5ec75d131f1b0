"""Arm damping and end-point correction (issue 18), checked against independent computations.

* the coupling the controller pushes the base with (CRBA's flexible × actuated block) against Pinocchio's
  centroidal momentum map, and against the planar model's closed form;
* the reaction the controller's command puts on the base, from forward dynamics (ABA) of that command, against
  the reaction it asked for; the EE acceleration unchanged by it;
* the quasi-static rate map against finite differences of ``Robot.static_equilibrium``, the base stiffness
  against the tyres' closed form;
* on a nearly rigid base the task is not disturbed; with zero gains, and with the option off, the runs are
  today's bit for bit;
* the end-point filter against its closed-form discrete response; the states copy and continue exactly.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pinocchio as pin
import pytest

import fbmm
import sims
import sims.arm_wall  # noqa: F401  (registers ur5-wall)
from controllers import ArmDamping, EndpointCorrection
from controllers.arm_damping import coupling_in_task_null_space, flexible_kinds, static_stiffness
from fbmm.controller import Measurement
from fbmm.errors import ParameterError
from fbmm.forces import Tyre

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _mass(model: pin.Model, q: np.ndarray) -> np.ndarray:
    m = pin.crba(model, model.createData(), q)
    return np.triu(m) + np.triu(m, 1).T


def _measurement(robot: fbmm.Robot, t: float, q: np.ndarray, v: np.ndarray) -> Measurement:
    k = len(robot.suspension_frames)
    return Measurement(t=t, q=q, v=v, ee_force=np.zeros(3), in_contact=False, ee_acceleration=np.zeros(3),
                       base_acceleration=np.zeros((k, 3)))


# ------------------------------------------------------------------------------------------------
# The coupling
# ------------------------------------------------------------------------------------------------
def test_free_flyer_coupling_is_the_centroidal_map_seen_from_the_base() -> None:
    """CRBA's base rows = the centroidal momentum map (``pin.computeCentroidalMap``) moved to the base frame."""
    robot = fbmm.load_robot("spatial")
    model = robot.model
    rng = np.random.default_rng(3)
    q = pin.integrate(model, robot.static_equilibrium(robot.q0), rng.normal(0, 0.2, model.nv))
    data = model.createData()
    ag = pin.computeCentroidalMap(model, data, q)  # at the CoM, world-aligned axes
    b_m_g = data.oMi[1].actInv(pin.SE3(np.eye(3), data.com[0]))
    moved = np.column_stack([b_m_g.act(pin.Force(ag[:, j])).vector for j in range(model.nv)])
    np.testing.assert_allclose(_mass(model, q)[:6], moved, atol=1e-9 * np.abs(moved).max())


def test_planar_coupling_in_the_task_null_space_matches_the_closed_form() -> None:
    """Planar: no redundancy in the arm alone; with the vehicle, rank 1 with the closed-form singular value."""
    sc = sims.load_scenario("planar")
    robot, q = sc.robot, sc.q0
    p = robot.params
    arm_only = coupling_in_task_null_space(robot, q, sc.task_rows, columns=robot.arm)
    assert arm_only.null_dim == 0 and arm_only.rank == 0
    both = coupling_in_task_null_space(robot, q, sc.task_rows)
    assert both.null_dim == 1 and both.rank == 1
    # Closed form: vertical momentum of the links, p_z = Σ m_i ż_ci (the suspension y moves everything above it).
    th1, th2 = q[2], q[3]
    l1, l2, m1, m2 = p["L1"], p["L2"], p["m1"], p["m2"]
    m_y = np.array([0.0, m1 * l1 / 2 * math.cos(th1) + m2 * (l1 * math.cos(th1) + l2 / 2 * math.cos(th1 + th2)),
                    m2 * l2 / 2 * math.cos(th1 + th2)])  # ∂p_z/∂(ẋ, θ̇1, θ̇2)
    jac = np.array([[1.0, -l1 * math.sin(th1) - l2 * math.sin(th1 + th2), -l2 * math.sin(th1 + th2)],
                    [0.0, l1 * math.cos(th1) + l2 * math.cos(th1 + th2), l2 * math.cos(th1 + th2)]])  # EE (x, z)
    null = np.linalg.svd(jac)[2][-1]
    assert both.singular_values[0] == pytest.approx(abs(m_y @ null), rel=1e-9)
    assert both.flexible_inertia[0] == pytest.approx(p["m_b"] + m1 + m2, rel=1e-12)


def test_flexible_coordinates_are_named_by_their_motion() -> None:
    assert flexible_kinds(fbmm.load_robot("planar")) == ["heave"]
    assert flexible_kinds(fbmm.load_robot("spatial")) == ["heave", "roll", "pitch"]


# ------------------------------------------------------------------------------------------------
# The law's ingredients
# ------------------------------------------------------------------------------------------------
def test_base_stiffness_matches_the_tyres_closed_form() -> None:
    """Heave stiffness at equilibrium = R_zz² Σ_i (K2 + 2 K1 δ_i).

    The tyre force is ``f = K1 δ² + K2 δ``; the heave coordinate moves along the base's (tilted) z axis, whose
    world-z component is ``R_zz``, so ``δ`` changes by ``−R_zz`` per metre of heave and its force acts on heave
    with ``R_zz`` again; gravity does not depend on heave.
    """
    robot = fbmm.load_robot("spatial")
    q = robot.static_equilibrium(robot.q0)
    k = static_stiffness(robot.model, robot.model.createData(), robot.force_elements, robot.flexible, q)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    tyres = [el for el in robot.force_elements if isinstance(el, Tyre)]
    r_zz = pin.Quaternion(q[3:7]).toRotationMatrix()[2, 2]
    expected = r_zz**2 * sum(el.K2 + 2 * el.K1 * (el.z0 - data.oMf[el.frame_id].translation[2]) for el in tyres)
    assert k[0, robot.flexible[0]] == pytest.approx(expected, rel=1e-6)


def test_quasi_static_rate_map_matches_finite_differences_of_the_equilibrium() -> None:
    """``S = ∂q_f,eq/∂q_a`` against re-solving ``Robot.static_equilibrium`` with each arm joint moved."""
    robot = fbmm.load_robot("spatial")
    model = robot.model
    q = robot.static_equilibrium(robot.q0)
    damping = ArmDamping(0.3)
    damping.bind(robot)
    damping.refresh(q, _mass(model, q)[np.ix_(robot.flexible, robot.flexible)])
    s_map = damping.rate_map
    h = 1e-5
    for col, j in enumerate(robot.actuated):
        if j not in robot.arm:
            continue
        dq = np.zeros(model.nv)
        dq[j] = h
        plus = robot.static_equilibrium(pin.integrate(model, q, dq))
        minus = robot.static_equilibrium(pin.integrate(model, q, -dq))
        fd = pin.difference(model, minus, plus)[robot.flexible] / (2 * h)
        np.testing.assert_allclose(s_map[:, col], fd, atol=1e-6 + 1e-4 * np.abs(fd).max())


# ------------------------------------------------------------------------------------------------
# The reaction the command puts on the base
# ------------------------------------------------------------------------------------------------
def _spatial_controller(zeta: float) -> tuple[sims.Scenario, object]:
    sc = sims.load_scenario("spatial", "arm", task_feedback="measured", arm_zeta_heave=zeta, arm_zeta_roll=zeta,
                            arm_zeta_pitch=zeta, arm_highpass=0.0)
    return sc, sc.controller


def test_the_commanded_reaction_reaches_the_base_and_leaves_the_ee_alone() -> None:
    """Forward dynamics (ABA) of the command with and without damping: the base feels ``ρ_des``, the EE nothing."""
    out = {}
    for zeta in (0.0, 0.4):
        sc, ctrl = _spatial_controller(zeta)
        robot = sc.robot
        model = robot.model
        q0 = sc.q0
        ctrl.reset(robot, _measurement(robot, 0.0, q0, np.zeros(model.nv)))
        q = pin.integrate(model, q0, np.r_[0.0, 0.0, 2e-3, 5e-3, -4e-3, 0.0, 0.0, 0.0, 0.0, 0.0])
        v = np.r_[0.0, 0.0, 0.01, 0.05, -0.03, 0.0, 0.02, -0.01, 0.01, 0.0]
        cmd = ctrl(1e-3, _measurement(robot, 1e-3, q, v))
        data = model.createData()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        tau = cmd.tau.copy()
        tau[robot.flexible] = 0.0
        tau += robot.passive_force(q, v)
        a = pin.aba(model, data, q, v, tau)
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        ee_acc = pin.getFrameClassicalAcceleration(model, data, robot.ee_frame_id, RF).linear
        out[zeta] = (a, ee_acc, cmd.info)
    a0, ee0, _ = out[0.0]
    a1, ee1, info = out[0.4]
    m_ff = _mass(model, q)[np.ix_(robot.flexible, robot.flexible)]
    reaction = m_ff @ (a1 - a0)[robot.flexible]  # the generalised force the damping motion put on the base
    rho_des = np.asarray(info["rho_des"])
    assert np.abs(rho_des).max() > 1.0  # a real demand, N and N·m
    np.testing.assert_allclose(reaction, rho_des, rtol=1e-6, atol=1e-8 * np.abs(rho_des).max())
    np.testing.assert_allclose(ee1, ee0, atol=1e-9)
    assert np.abs(a1 - a0)[robot.actuated].max() > 1e-3  # and it did move the drive and the arm


# ------------------------------------------------------------------------------------------------
# No disturbance where none is needed; today's results with the option off
# ------------------------------------------------------------------------------------------------
def test_nearly_rigid_base_the_task_is_not_disturbed() -> None:
    """A 100x stiffer planar suspension: the base barely moves, so the damping changes the EE by < 1 µm."""
    stiff = {"duration": 2.5, "robot_k": 2e5, "robot_c": 1000.0}
    a = sims.run(sims.load_scenario("planar", "none", **stiff))
    b = sims.run(sims.load_scenario("planar", "arm", **stiff))
    assert a.contact_normal_force.max() > 2.0
    assert np.abs(a.ee_position - b.ee_position).max() < 1e-6
    assert np.abs(a.contact_normal_force - b.contact_normal_force).max() < 1e-3  # N, on a 2.25 N contact


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_zero_gains_are_the_option_off_bit_for_bit(name: str) -> None:
    """Zero damping ratios: the Python resolution is the option-off one bit for bit (reference engine, where both
    run the same Python controller), and the native kernel's within rounding."""
    duration = {"planar": 2.0, "spatial": 0.8}[name]
    zeros = {"arm_zeta_heave": 0.0, "arm_zeta_roll": 0.0, "arm_zeta_pitch": 0.0}
    off = sims.run(sims.load_scenario(name, "none", duration=duration), engine="reference")
    zero = sims.run(sims.load_scenario(name, "arm", duration=duration, **zeros), engine="reference")
    native_off = sims.run(sims.load_scenario(name, "none", duration=duration), engine="native")
    for key in ("q", "v", "tau", "contact_normal_force"):
        np.testing.assert_array_equal(zero.arrays[key], off.arrays[key], err_msg=key)
        scale = max(1.0, float(np.abs(off.arrays[key]).max()))
        np.testing.assert_allclose(native_off.arrays[key], off.arrays[key], rtol=0, atol=1e-9 * scale, err_msg=key)


#: SHA-256 (first 16 hex digits) of q, v, tau, contact_normal_force of short runs of ``main`` at 3ae4328 (before
#: the arm damping existed, when the Python engine was the only one; unchanged at 9dab67e) with numpy 2.4.6,
#: pin 4.1.0, scipy 1.17.1, per CPU (``/proc/cpuinfo``'s model name): the last bits of a run depend on the SIMD
#: kernels numpy and OpenBLAS pick for the CPU at run time, so one set of digests cannot hold on every machine.
#: The Intel set was recorded with 3ae4328 itself; the AMD set by running 3ae4328's code on that machine (in a
#: fresh interpreter with the compiled modules off the path, as ``benchmarks/baseline.py`` runs a baseline), where
#: it also equals this tree's. Checked on the reference engine, which runs the same Python step. A CPU with no
#: recorded set skips the test; record one the same way.
MAIN_FINGERPRINTS: dict[str, dict[tuple[str, str], str]] = {
    "Intel(R) Xeon(R) Processor": {
        ("planar", "none"): "27bbeff4fc1719a8", ("planar", "avcb"): "ccfb17a5e5992b1d",
        ("planar", "avee"): "9540fb289b3aab0f", ("spatial", "none"): "27cb06510e6ac94a",
        ("ur5-wall", "none"): "b62d090c91b29643"},
    "AMD EPYC": {
        ("planar", "none"): "c7e5c61fb07e8700", ("planar", "avcb"): "9d8b476b623c9880",
        ("planar", "avee"): "b29614fd2029a061", ("spatial", "none"): "ba2eed11768c910c",
        ("ur5-wall", "none"): "49696c48f9a50d20"},
}
DURATIONS = {"planar": 2.0, "spatial": 2.5, "ur5-wall": 2.0}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            return next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), "")
    except OSError:
        return ""


CPU_MODEL = _cpu_model()


@pytest.mark.skipif((np.__version__, pin.__version__) != ("2.4.6", "4.1.0"),
                    reason="fingerprints recorded with numpy 2.4.6 and pin 4.1.0")
@pytest.mark.skipif(CPU_MODEL not in MAIN_FINGERPRINTS,
                    reason=f"fingerprints recorded on {sorted(MAIN_FINGERPRINTS)} only, not on {CPU_MODEL!r}")
@pytest.mark.parametrize("case", sorted(next(iter(MAIN_FINGERPRINTS.values()))))
def test_option_off_is_todays_result_bit_for_bit(case: tuple[str, str]) -> None:
    name, vibration = case
    r = sims.run(sims.load_scenario(name, vibration, duration=DURATIONS[name]), engine="reference")
    h = hashlib.sha256()
    for key in ("q", "v", "tau", "contact_normal_force"):
        h.update(np.ascontiguousarray(r.arrays[key]).tobytes())
    assert h.hexdigest()[:16] == MAIN_FINGERPRINTS[CPU_MODEL][case]


# ------------------------------------------------------------------------------------------------
# End-point correction, states, errors
# ------------------------------------------------------------------------------------------------
def test_endpoint_filter_follows_its_closed_form() -> None:
    """Constant deflection δ: δ̂_k = g δ + (δ̂_0 − g δ)(1 − ω dt)^k, and δ̂' = ω (g δ − δ̂)."""
    corr = EndpointCorrection(cutoff=2.0, gain=0.8, contact_only=False)
    corr.reset(np.array([0.0, 0.01]))
    delta, dt, w = np.array([0.02, -0.01]), 1e-3, 2 * math.pi * 2.0
    start = corr.estimate.copy()
    for k in range(1, 401):
        est, rate, acc = corr.update(dt, delta, np.zeros(2))
        expected = 0.8 * delta + (start - 0.8 * delta) * (1 - w * dt) ** k
        np.testing.assert_allclose(est, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(rate, w * (0.8 * delta - est), rtol=1e-12)
        np.testing.assert_allclose(acc, -w * rate, rtol=1e-12)


def test_endpoint_correction_engages_at_contact_with_a_ramp() -> None:
    """No correction before the first contact; then the gain rises linearly over ``ramp`` and stays."""
    corr = EndpointCorrection(cutoff=1.0, gain=1.0, ramp=0.1)
    corr.reset(np.array([0.05]))
    assert corr.estimate[0] == 0.0
    for _ in range(20):
        est, rate, _ = corr.update(1e-3, np.array([0.05]), np.zeros(1), in_contact=False)
        assert est[0] == 0.0 and rate[0] == 0.0
    gains = []
    for k in range(200):
        corr.update(1e-3, np.array([0.05]), np.zeros(1), in_contact=k < 5)  # the switch may open again
        gains.append(corr._gain())
    np.testing.assert_allclose(gains[:100], np.minimum(1.0, np.arange(100) * 1e-3 / 0.1), atol=1e-12)
    assert gains[-1] == 1.0


def test_endpoint_correction_logs_the_true_desired_position() -> None:
    """``info.x_d`` stays the task's trajectory (the world metrics measure against it); ``x_ref`` is shifted."""
    sc = sims.load_scenario("spatial", "arm", duration=2.6, endpoint_correction=True, endpoint_ramp=0.1)
    r = sims.run(sc)
    desired = np.array([sc.trajectory(t)[0] for t in r.t])
    np.testing.assert_array_equal(r.arrays["info.x_d"], desired)
    shift = np.abs(r.arrays["info.x_ref"] - desired).max(axis=1)
    onset = r.metrics()["contact_onset_s"]
    assert shift[r.t < onset].max() == 0.0 and shift[r.t > onset + 0.2].min() > 1e-4


@pytest.mark.parametrize("native", [True, False])
def test_states_copy_and_continue_bit_identically(native: bool) -> None:
    """A state copied mid-run (arm damping and end-point correction on) continues as the uninterrupted run, with the
    native kernel (its states in the engine's state) and with the Python controller (in the state's copy of it)."""
    sc = sims.load_scenario("spatial", "arm", duration=0.6, endpoint_correction=True, approach_end=1.0)
    sim = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                         native_controller=native)
    assert (sim._engine.controller_kernel is not None) == native
    whole = sim.run(sim.reset(sc.q0, sc.v0), sc.duration)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 301)
    tail = sim.run(state.copy(), sc.duration - 301 * sc.dt)
    for key in ("q", "v", "tau", "info.rho_des"):
        np.testing.assert_array_equal(tail.arrays[key], whole.arrays[key][301:], err_msg=key)
    keys = set(sim.controller_state(state))
    assert {"arm_damping.shift", "arm_damping.slow_rate", "endpoint.estimate", "endpoint.engaged", "Z"} <= keys


def test_set_state_round_trip_and_errors() -> None:
    sc = sims.load_scenario("planar", "arm")
    ctrl = sc.controller
    robot = sc.robot
    ctrl.reset(robot, _measurement(robot, 0.0, sc.q0, np.zeros(robot.nv)))
    st = ctrl.state()
    st["arm_damping.shift"] = st["arm_damping.shift"] + 0.1
    ctrl.set_state(st)
    np.testing.assert_array_equal(ctrl.state()["arm_damping.shift"], st["arm_damping.shift"])
    with pytest.raises(ParameterError, match="state"):
        ctrl.set_state({"Z": st["Z"]})


@pytest.mark.parametrize(("make", "name"), [
    (lambda: ArmDamping(-0.1), "zeta"),
    (lambda: ArmDamping({"yaw": 0.1}), "zeta"),
    (lambda: ArmDamping(0.3, washout=0.0), "washout"),
    (lambda: ArmDamping(0.3, reaction_threshold=-1.0), "reaction_threshold"),
    (lambda: EndpointCorrection(0.0), "cutoff"),
    (lambda: sims.load_scenario("planar", "arm", endpoint_correction=True), "endpoint_correction"),
    (lambda: sims.load_scenario("spatial", "arm", arm_zeta_roll=-1.0), "arm_zeta_roll"),
])
def test_bad_input_is_a_named_parameter_error(make: object, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        make()  # type: ignore[operator]


def test_a_damping_ratio_is_needed_for_every_flexible_coordinate() -> None:
    damping = ArmDamping({"heave": 0.1})
    with pytest.raises(ParameterError, match="roll"):
        damping.bind(fbmm.load_robot("spatial"))
