"""fbmm.identify (issue 31): parameter derivatives against central differences, the sensitivity pass against the
native engine and against central differences, recovery of known parameters, honest standard errors,
non-identifiability, bad input and the CLI."""

import copy

import numpy as np
import pinocchio as pin
import pytest
from contact_cases import two_contacts

import fbmm
from fbmm import identify as ident
from fbmm.errors import ParameterError
from fbmm.forces import PlaneContact
from fbmm.step_jacobian import PAYLOAD, StepLinearisation, StepParameter, element_param_derivatives
from sims.cli import main


def _kinematics(model, data, q, v):
    pin.forwardKinematics(model, data, q, v)
    pin.updateFramePlacements(model, data)
    pin.computeJointJacobians(model, data)


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_param_derivatives_against_central_differences(name):
    robot = fbmm.load_robot(name)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(3)
    q = pin.integrate(model, robot.static_equilibrium(robot.q0), 0.01 * rng.standard_normal(model.nv))
    v = 0.3 * rng.standard_normal(model.nv)
    wall = PlaneContact(robot.ee_position(q) - 0.002 * np.array([0, 0, 1.0]), [0, 0, -1.0], 1000.0, 3.0, 0.3,
                        name="w")
    wall.bind(robot)
    _kinematics(model, data, q, v)
    for el in [*robot.force_elements, wall]:
        el.compute(model, data, q, v, 0.0, np.zeros(model.nv))
        own = el.param_derivatives(model, data, q, v, 0.0)
        assert set(own) == set(el.PARAMETERS)
        for attr in el.PARAMETERS:
            ref = element_param_derivatives(el, model, q, v, 0.0, attr)
            np.testing.assert_allclose(own[attr], ref, rtol=1e-6, atol=1e-7 * max(1.0, np.max(np.abs(ref))))
    assert wall.in_contact


def _sliding_state():
    """The planar robot pressing and sliding on the roof (mu = 0.3): a state, its command, the simulator."""
    sc = ident_scenario()
    res = fbmm.simulate(sc.robot, sc.q0, sc.v0, 2.4, sc.dt, controller=sc.controller, surface=sc.surface)
    k = len(res) - 1
    assert res.arrays["contact.roof.in_contact"][k] and not res.arrays["contact.roof.sticking"][k]
    return sc, res, k


def ident_scenario():
    import sims.identify

    return sims.identify.excitation("planar")


def test_step_parameter_derivative_against_central_differences():
    sc, res, k = _sliding_state()
    sim = fbmm.Simulator(sc.robot, sc.surface, None, dt=sc.dt, engine="reference")
    lin = StepLinearisation(sim.setup)
    refs = [StepParameter(("suspension_y",), "k"), StepParameter(("suspension_y",), "c"),
            StepParameter(("roof",), "stiffness"), StepParameter(("roof",), "mu")]
    q, v, tau = res.q[k], res.v[k], res.tau[k]
    cmd = np.zeros(lin.nu - sc.robot.nv)
    jac = lin.jacobian(q, v, tau, cmd, k * sc.dt, params=refs)
    assert jac.friction_fd and jac.P.shape == (lin.nz, 4)
    elements = {e.name: e for e in [*lin.passive, *lin.surfaces]}
    for m, ref in enumerate(refs):
        el = elements[ref.elements[0]]
        p0 = getattr(el, ref.attr)
        h = 1e-6 * max(1.0, abs(p0))
        out = []
        for value in (p0 + h, p0 - h):
            setattr(el, ref.attr, value)
            j = lin.jacobian(q, v, tau, cmd, k * sc.dt)
            out.append((pin.difference(sc.robot.model, jac.q_next, j.q_next), j.v_next))
        setattr(el, ref.attr, p0)
        nv = sc.robot.nv
        fd_q, fd_v = (out[0][0] - out[1][0]) / (2 * h), (out[0][1] - out[1][1]) / (2 * h)
        scale = np.max(np.abs(fd_v))
        assert scale > 0
        np.testing.assert_allclose(jac.P[nv:2 * nv, m], fd_v, rtol=1e-4, atol=1e-6 * scale)
        # δq⁺ = dt·D1·δv⁺ is of order dt·|δv⁺|; its differences carry the rounding of pin.difference
        np.testing.assert_allclose(jac.P[:nv, m], fd_q, atol=1e-3 * sc.dt * scale + 1e-10)


def _spatial_on_the_wall(payload):
    """The spatial SMIC run with a payload, on the wall and sliding (friction active): its state, command, robot."""
    import sims

    sc = sims.load_scenario("spatial", robot_payload=payload)
    assert sc.robot.payload == payload
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 3000)
    return sc, state.q.copy(), state.v.copy(), np.array(state.to_dict()["tau_cmd"])


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_payload_step_derivative_against_central_differences(name):
    """The step's derivative in the EE payload (Pinocchio's regressor through ABA, the friction solve's M by
    differences of the solve) against central differences of the step itself, pressing and sliding on the
    surface; the native twin of the state derivatives is rebuilt when the payload changes the model."""
    if name == "planar":
        sc, res, k = _sliding_state()
        robot = copy.copy(sc.robot)
        robot.model = sc.robot.model.copy()
        robot.payload = 0.4
        q, v, tau, t = res.q[k], res.v[k], res.tau[k], k * sc.dt
        surfaces = [sc.surface]
    else:
        sc, q, v, tau = _spatial_on_the_wall(0.8)
        robot, t, surfaces = sc.robot, 3.0, [sc.surface]
    sim = fbmm.Simulator(robot, surfaces, None, dt=sc.dt)
    lin = StepLinearisation(sim.setup)
    cmd = np.zeros(lin.nu - robot.nv)
    jac = lin.jacobian(q, v, tau, cmd, t, params=[PAYLOAD, StepParameter((surfaces[0].name,), "stiffness")])
    assert jac.friction_fd  # sliding: the solve is differentiated
    before = lin.jacobian(q, v, tau, cmd, t)
    m0, h = robot.payload, 1e-6
    out = []
    for value in (m0 + h, m0 - h):
        robot.payload = value
        j = lin.jacobian(q, v, tau, cmd, t)
        out.append((pin.difference(robot.model, jac.q_next, j.q_next), j.v_next, j.latency))
    robot.payload = m0
    nv = robot.nv
    fd_v, fd_lat = (out[0][1] - out[1][1]) / (2 * h), (out[0][2] - out[1][2]) / (2 * h)
    scale = np.max(np.abs(fd_v))
    assert scale > 0
    np.testing.assert_allclose(jac.P[nv:2 * nv, 0], fd_v, rtol=1e-4, atol=1e-5 * scale)
    np.testing.assert_allclose(jac.P[:nv, 0], (out[0][0] - out[1][0]) / (2 * h), atol=1e-3 * sc.dt * scale + 1e-10)
    np.testing.assert_allclose(jac.latency_p[:, 0], fd_lat, atol=1e-5 * max(1.0, np.max(np.abs(fd_lat))))
    again = lin.jacobian(q, v, tau, cmd, t)  # back at m0: the same step as before the differences
    np.testing.assert_array_equal(again.v_next, before.v_next)
    np.testing.assert_allclose(before.v_next, jac.v_next, rtol=0, atol=1e-12 * np.max(np.abs(jac.v_next)))


@pytest.mark.parametrize("mus", [(0.3, 0.2), (0.3, 1e6), (1e6, 1e6)])
def test_analytic_friction_derivative_equals_central_differences_of_the_solve(mus):
    """Two contacts with friction at once (the EE on a roof, link3 on a wall), sliding or sticking: the step's
    derivatives with the friction solve differentiated analytically equal those with its central differences."""
    robot, q, v, surfaces = two_contacts(mus)
    model = robot.model
    sim = fbmm.Simulator(robot, surfaces, None, dt=1e-3, engine="reference")
    refs = [StepParameter(("w",), "mu"), StepParameter(("s",), "mu"), StepParameter(("w", "s"), "stiffness")]
    out = {}
    for mode in ("analytic", "fd"):
        lin = StepLinearisation(sim.setup, friction=mode, engine="python")
        out[mode] = lin.jacobian(q, v, np.zeros(model.nv), np.zeros(lin.nu - model.nv), 0.0, params=refs)
        assert all(c.in_contact for c in lin.surfaces)
    for name in ("A", "P", "latency_z", "latency_p"):
        exact, fd = getattr(out["analytic"], name), getattr(out["fd"], name)
        np.testing.assert_allclose(exact, fd, rtol=0, atol=1e-6 * np.max(np.abs(fd)))  # the differences' error
    sticks = [m > 100.0 for m in mus]  # a cone far wider than the force that stops the slip: no μ sensitivity
    for m, stick in enumerate(sticks):
        assert (np.max(np.abs(out["analytic"].latency_p[:, m])) == 0.0) == stick
    with pytest.raises(ParameterError, match="'friction'"):
        StepLinearisation(sim.setup, friction="exact")


@pytest.fixture(scope="module")
def planar_free():
    """A planar recording without contact (the arm's approach only), noise-free, and its truth."""
    sc = ident_scenario()
    res = fbmm.simulate(sc.robot, sc.q0, sc.v0, 0.8, sc.dt, controller=sc.controller)
    return res


def test_sensitivity_pass_equals_native_and_central_differences():
    sc, res, k = _sliding_state()
    rec = ident.recording_from_result(res, noise=0.0)
    robot = res.robot()
    surfaces = ident._surfaces(robot, rec.surfaces)
    params = ident.resolve_parameters(robot, surfaces, ["k", "wall_stiffness", "mu"])
    prob = ident._Problem(rec, robot, surfaces, params, ident.CHANNELS, 0.05, None)
    seg = prob.segments[-1]
    seg.q_ref, seg.v_ref = res.q[seg.start], res.v[seg.start]
    xi = np.zeros(2 * robot.nv)
    native = prob.simulate(seg, xi)
    vals, ders = prob.sensitivities(seg, xi)
    for c in ident.CHANNELS:
        np.testing.assert_allclose(vals[c], native[c], atol=1e-9 * max(1.0, np.max(np.abs(native[c]))))
        rows = prob._rows(seg)[c]
        np.testing.assert_allclose(native[c][rows], rec.channels[c][seg.start:seg.stop][rows],
                                   atol=1e-6 * max(1.0, np.max(np.abs(native[c]))))
    theta = np.concatenate([prob.start_values, xi])
    for j in (0, 2, 3, 4 + robot.nv):
        h = 1e-6 * max(1.0, abs(theta[j]))
        out = []
        for sign in (1, -1):
            th = theta.copy()
            th[j] += sign * h
            prob.set_params(th[:3])
            out.append(prob.sensitivities(seg, th[3:])[0])
        prob.set_params(theta[:3])
        for c in ident.CHANNELS:
            fd = (out[0][c] - out[1][c]) / (2 * h)
            floor = 1e-9 * max(1.0, np.max(np.abs(vals[c])))  # the rounding of the differences
            np.testing.assert_allclose(ders[c][:, :, j], fd, atol=1e-5 * np.max(np.abs(fd)) + floor)


def _avee_on_the_wall():
    """The spatial robot's first 3 s under SMIC + AVEE (the EE actuator the force sensor reads, commanded), ending
    pressed on the wall and sliding: its result."""
    import sims

    sc = sims.load_scenario("spatial", vibration="avee", duration=3.0)
    return sims.run(sc)


@pytest.mark.parametrize("case", ["planar", "spatial"])
def test_native_channel_pass_equals_the_python_replay_and_step(case):
    """The native channel pass (one call per segment) against the two references it stands for: its plain channels
    against a Simulator replaying the commands through a Python controller, to the bit; its sensitivities against
    the Python step's pass (StepLinearisation step by step), to rounding; with the parameters and without. Planar
    sliding on the roof; spatial sliding on the wall with the AVEE actuator commanded (the sensor reads it one step
    late, as the friction)."""
    if case == "planar":
        res, names, segment = _sliding_state()[1], ["k", "wall_stiffness", "mu"], 0.05
    else:
        res, names, segment = _avee_on_the_wall(), ["K1", "c_t", "wall_stiffness", "mu"], 0.1
    rec = ident.recording_from_result(res, noise=0.0)
    robot = res.robot()
    surfaces = ident._surfaces(robot, rec.surfaces)
    params = ident.resolve_parameters(robot, surfaces, names)
    prob = ident._Problem(rec, robot, surfaces, params, ident.CHANNELS, segment, None)
    assert prob.lin.engine == "native"
    seg = prob.segments[-1]
    seg.q_ref, seg.v_ref = res.q[seg.start], res.v[seg.start]
    if case == "spatial":
        assert np.max(np.abs(rec.active["avee"][seg.start:seg.stop])) > 0.0
        assert prob.lin.sensed
    assert np.all(res.arrays[f"contact.{surfaces[0].name}.in_contact"][seg.start:seg.stop])
    xi = 1e-5 * np.random.default_rng(3).standard_normal(2 * robot.nv)  # off the recorded state
    sim, replay = prob._replay(seg.start, seg.stop, *prob._state(seg, xi))
    reference = ident._channels_of(sim, replay, ident._active_of(replay))
    native = prob.simulate(seg, xi)
    for c in ident.CHANNELS:
        np.testing.assert_array_equal(native[c], reference[c])
    for with_params in (True, False):
        vals, ders = prob.sensitivities(seg, xi, with_params)
        prob.python_sensitivities = True
        vals_py, ders_py = prob.sensitivities(seg, xi, with_params)
        prob.python_sensitivities = False
        for c in ident.CHANNELS:
            scale = max(1.0, np.max(np.abs(vals_py[c])))
            np.testing.assert_allclose(vals[c], vals_py[c], rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(ders[c], ders_py[c], rtol=0, atol=1e-9 * np.max(np.abs(ders_py[c])))
        assert np.any(ders["ee_force"][:, :, :len(names)] != 0.0) == with_params


def test_native_channel_pass_refuses_arrays_of_the_wrong_size():
    """The pass's own arguments checked at the native boundary: a StateError naming the array and its valid size."""
    from fbmm.errors import StateError

    sc, res, k = _sliding_state()
    rec = ident.recording_from_result(res, noise=0.0)
    robot = res.robot()
    surfaces = ident._surfaces(robot, rec.surfaces)
    prob = ident._Problem(rec, robot, surfaces, ident.resolve_parameters(robot, surfaces, ["k"]), ident.CHANNELS,
                          0.05, None)
    eng = prob.lin._native_engine()
    tau, active = prob._commands(0, 10)
    q, v = res.q[0], res.v[0]
    none = np.zeros((0, 0))
    with pytest.raises(StateError, match="tau has"):
        eng.channel_pass(q, v, 0, tau[:, :-1], active, none, [])
    with pytest.raises(StateError, match="active is"):
        eng.channel_pass(q, v, 0, tau, np.zeros((10, active.shape[1] + 1)), none, [])
    with pytest.raises(StateError, match="s0 is"):
        eng.channel_pass(q, v, 0, tau, active, np.zeros((3, 2)), [])
    with pytest.raises(StateError, match="not finite"):
        eng.channel_pass(q, v, 0, np.full_like(tau, np.nan), active, none, [])
    with pytest.raises(StateError):
        eng.channel_pass(q[:-1], v, 0, tau, active, none, [])


def test_payload_sensitivity_pass_against_central_differences():
    """The sensitivity pass in the payload and the suspension (the payload's column on the Python step) against
    central differences of the simulated channels, on the planar robot carrying 0.4 kg and sliding on the roof."""
    sc, res, k = _sliding_state()
    rec = ident.recording_from_result(res, noise=0.0)
    robot = copy.copy(res.robot())
    robot.model = robot.model.copy()
    robot.payload = 0.4
    surfaces = ident._surfaces(robot, rec.surfaces)
    params = ident.resolve_parameters(robot, surfaces, ["payload", "k"])
    prob = ident._Problem(rec, robot, surfaces, params, ident.CHANNELS, 0.05, None)
    assert list(prob.start_values) == [0.4, params[1].value(prob.elements)]
    seg = prob.segments[-1]
    seg.q_ref, seg.v_ref = res.q[seg.start], res.v[seg.start]
    xi = np.zeros(2 * robot.nv)
    vals, ders = prob.sensitivities(seg, xi)
    native = prob.simulate(seg, xi)  # the native replay of the same model
    for c in ident.CHANNELS:
        np.testing.assert_allclose(vals[c], native[c], atol=1e-9 * max(1.0, np.max(np.abs(native[c]))))
    for j in (0, 1):
        p0 = prob.start_values.copy()
        h = 1e-6 * max(1.0, abs(p0[j]))
        out = []
        for sign in (1, -1):
            p = p0.copy()
            p[j] += sign * h
            prob.set_params(p)
            out.append(prob.simulate(seg, xi))
        prob.set_params(p0)
        for c in ident.CHANNELS:
            fd = (out[0][c] - out[1][c]) / (2 * h)
            floor = 1e-9 * max(1.0, np.max(np.abs(vals[c])))
            assert np.max(np.abs(fd)) > 10 * floor  # the payload and k reach every channel
            np.testing.assert_allclose(ders[c][:, :, j], fd, atol=1e-5 * np.max(np.abs(fd)) + floor)
    assert robot.payload == 0.4 and res.robot().payload == 0.0  # the copy's model, not the result's


def test_recovers_a_payload_noise_free():
    """A 0.5 kg payload and the suspension's stiffness from the planar free motion, starting 60 % and 50 % off."""
    sc = sims_identify().excitation("planar", robot_payload=0.5)
    assert sc.robot.payload == 0.5
    res = fbmm.simulate(sc.robot, sc.q0, sc.v0, 0.8, sc.dt, controller=sc.controller)
    rec = ident.recording_from_result(res, noise=0.0, truth={"payload": 0.5, "k": 2000.0})
    assert rec.robot_params["payload"] == 0.5
    fit = ident.identify(rec, ["payload", "k"], start={"payload": 0.8, "k": 3000.0})
    assert fit.converged
    np.testing.assert_allclose(fit.estimate, [0.5, 2000.0], rtol=1e-6)
    assert all(fit.identifiable)


def sims_identify():
    import sims.identify

    return sims.identify


def test_encoders_read_the_drive_and_the_joints():
    """The spatial encoders: the free flyer's x, y and its yaw (Pinocchio's roll-pitch-yaw of the base), the arm's
    joint coordinates; one configuration or many alike; the Jacobian against central differences on the manifold."""
    robot = fbmm.load_robot("spatial")
    model = robot.model
    rng = np.random.default_rng(5)
    qs = np.array([pin.integrate(model, robot.q0, 0.5 * rng.standard_normal(model.nv)) for _ in range(5)])
    enc = ident._encoders(robot)
    many = enc.values(qs)
    names = [robot.q_names[i] for i in robot.actuated]
    for q, row in zip(qs, many, strict=True):
        np.testing.assert_array_equal(enc.values(q), row)
        rot = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        expect = {"x_b": q[0], "y_b": q[1], "yaw_b": pin.rpy.matrixToRpy(rot)[2]}
        for col, name in enumerate(names):
            if name in expect:
                assert row[col] == pytest.approx(expect[name], abs=1e-12)
        h = 1e-6
        num = np.column_stack([(enc.values(pin.integrate(model, q, h * e))
                                - enc.values(pin.integrate(model, q, -h * e))) / (2 * h) for e in np.eye(model.nv)])
        np.testing.assert_allclose(enc.jacobian(q), num, atol=1e-8)
    np.testing.assert_allclose(enc.jacobians(qs), np.array([enc.jacobian(q) for q in qs]), rtol=0, atol=1e-15)
    assert set(names) >= {"x_b", "y_b", "yaw_b"}


def _block_problem(rng):
    """Damped oscillations sharing a frequency and a decay (p), each with its own amplitude and phase (ξ_j)."""
    t = np.linspace(0.0, 3.0, 200)
    truth_p, blocks = np.array([2.0, 0.3]), 6
    truth_x = np.concatenate([truth_p, *[[1.0 + 0.2 * j, 0.3 * j] for j in range(blocks)]])

    def model(x):
        w, d = x[:2]
        return np.concatenate([x[2 + 2 * j] * np.exp(-d * t) * np.sin(w * t + x[3 + 2 * j]) for j in range(blocks)])

    data = model(truth_x) + 0.01 * rng.standard_normal(200 * blocks)

    def fun(x):
        return model(x) - data

    def jac(x):
        w, d = x[:2]
        out = np.zeros((200 * blocks, x.size))
        for j in range(blocks):
            a, ph = x[2 + 2 * j], x[3 + 2 * j]
            e, sn, cs = np.exp(-d * t), np.sin(w * t + ph), np.cos(w * t + ph)
            rows = slice(200 * j, 200 * (j + 1))
            out[rows, 0], out[rows, 1] = a * e * cs * t, -a * t * e * sn
            out[rows, 2 + 2 * j], out[rows, 3 + 2 * j] = e * sn, a * e * cs
        return out

    x0 = truth_x * 1.15 + 0.05
    return fun, jac, x0, blocks


def test_damped_block_step_is_the_dense_damped_least_squares():
    """The block solver's step (each block's own unknowns eliminated by QR) against the dense damped problem
    min ‖A δ + b‖² + λ ‖δ‖² solved whole by scipy."""
    from scipy import linalg

    rng = np.random.default_rng(4)
    n_shared, n_own, n_blocks = 3, 4, 5
    n = n_shared + n_own * n_blocks
    cols = [np.concatenate([np.arange(n_shared), np.arange(n_shared + n_own * j, n_shared + n_own * (j + 1))])
            for j in range(n_blocks)]
    blocks = [rng.standard_normal((7, n_shared + n_own)) for _ in range(n_blocks)]
    rhs = [rng.standard_normal(7) for _ in range(n_blocks)]
    whole = np.zeros((7 * n_blocks, n))
    for j, (blk, idx) in enumerate(zip(blocks, cols, strict=True)):
        whole[7 * j:7 * (j + 1), idx] = blk
    for lam in (1e-6, 0.3, 50.0):
        expect = linalg.lstsq(np.vstack([whole, np.sqrt(lam) * np.eye(n)]),
                              -np.concatenate([*rhs, np.zeros(n)]))[0]
        got = ident._damped_block_step(blocks, rhs, cols, n_shared, n_own, lam, n)
        np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-12)


def test_block_levenberg_marquardt_reaches_minpacks_optimum():
    """The block-arrow Levenberg–Marquardt of the fits against scipy's MINPACK on the same problem (shared
    frequency and decay, per-block amplitude and phase): the same optimum; at an evaluation limit it says so."""
    from scipy import optimize

    fun, jac, x0, blocks = _block_problem(np.random.default_rng(2))
    ref = optimize.least_squares(fun, x0, jac=jac, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12)

    def by_block(z):  # block j: its 200 rows, the shared columns and its own two
        full = jac(z)
        return [full[200 * j:200 * (j + 1)][:, [0, 1, 2 + 2 * j, 3 + 2 * j]] for j in range(blocks)]

    x, cost, ok, msg = ident.block_levenberg_marquardt(fun, by_block, x0, [200] * blocks, 2, 2, 200)
    assert ok, msg
    np.testing.assert_allclose(x, ref.x, rtol=1e-7, atol=1e-9)
    assert cost == pytest.approx(ref.cost, rel=1e-10)
    x2, cost2, ok2, msg2 = ident.block_levenberg_marquardt(fun, by_block, x0, [200] * blocks, 2, 2, 3)
    assert not ok2 and "evaluation limit" in msg2 and cost2 <= 0.5 * float(fun(x0) @ fun(x0))


def _free_problem(res, stiffness_factor: float = 1.0):
    """The planar free recording's problem in k and c on 0.2 s segments (the suspension's k scaled first)."""
    rec = ident.recording_from_result(res, noise=0.0)
    robot = copy.copy(res.robot())  # the result's own robot is the fixture's: the elements are changed on copies
    robot.force_elements = [copy.deepcopy(e) for e in robot.force_elements]
    surfaces = ident._surfaces(robot, rec.surfaces)
    params = ident.resolve_parameters(robot, surfaces, ["k", "c"])
    for el in robot.force_elements:
        if el.name in params[0].ref.elements:
            el.k = stiffness_factor * el.k
    return robot, params, ident._Problem(rec, robot, surfaces, params, ident.CHANNELS, 0.2, None)


def test_carried_start_is_the_state_one_simulation_reaches(planar_free):
    """The second start of a segment's state fit: the segment before, simulated from the true state, reaches the
    recorded state at this one's start (the recording is one continuous run, so it is a reference)."""
    res = planar_free
    robot, _, prob = _free_problem(res)
    first, second = prob.segments[0], prob.segments[1]
    truth = np.concatenate([pin.difference(robot.model, first.q_ref, res.q[first.start]),
                            res.v[first.start] - first.v_ref])
    xi = prob.carried(first, truth, second)
    q, v = prob._state(second, xi)
    np.testing.assert_allclose(q, res.q[second.start], atol=1e-10)
    np.testing.assert_allclose(v, res.v[second.start], atol=1e-9)
    with pytest.raises(ValueError, match="consecutive"):
        prob.carried(first, truth, prob.segments[2])


@pytest.mark.parametrize("factor", [3.0, 4.0])
def test_stiffness_profile_finds_the_scale_of_the_free_motion(planar_free, factor):
    """Stage 1's start: from the suspension's stiffness ``factor`` off, the profile over one common scale of the
    robot's stiffnesses lands within one refinement step (2**(1/4)) of the truth, and sets it into the problem."""
    robot, params, prob = _free_problem(planar_free, factor)
    truth = params[0].value(prob.elements) / factor
    counters = {"steps": 0, "n_fun": 0, "n_jac": 0}
    scale = ident._stiffness_scale(prob, params, [0, 1, 2], 20, None, counters)
    assert abs(np.log2(scale * factor)) <= 0.25 + 1e-12
    assert params[0].value(prob.elements) == pytest.approx(factor * scale * truth)
    assert counters["steps"] > 0 and counters["n_fun"] > 0
    assert ident._stiffness_scale(prob, [params[1]], [0, 1], 20, None, counters) == 1.0  # no stiffness: no profile


def test_a_start_that_fits_the_free_motion_is_not_profiled(planar_free):
    """At the truth the start states fit (cost within UNFITTED_COST of the noise's): one scale evaluated, kept."""
    _, params, prob = _free_problem(planar_free)
    counters = {"steps": 0, "n_fun": 0, "n_jac": 0}
    lines: list[str] = []
    assert ident._stiffness_scale(prob, params, [0, 1, 2], 20, lines.append, counters) == 1.0
    assert "no profile" in lines[0]
    one = counters["n_fun"]
    _, params2, far = _free_problem(planar_free, 3.0)
    counters2 = {"steps": 0, "n_fun": 0, "n_jac": 0}
    ident._stiffness_scale(far, params2, [0, 1, 2], 20, None, counters2)
    assert counters2["n_fun"] > 5 * one  # the profile's eleven scales


def test_a_warm_up_stage_leaves_out_the_segments_no_start_state_fits(planar_free):
    """A segment whose start-state cost is above UNFITTED_COST times its noise cost leaves the stage's problem
    (its state columns go with it); if none is below, the one nearest its limit stays."""
    robot, params, full = _free_problem(planar_free)
    keep = [0, 1, 2]
    prob = ident._Problem.sub(full, params, keep)
    noise = [0.5 * prob.n_rows(seg) for seg in prob.segments]
    x = np.arange(prob.n_x, dtype=float)
    counters = {"steps": 0, "n_fun": 0, "n_jac": 0}
    lines: list[str] = []
    prob.state_costs = {0: 2.0 * noise[0], 1: 1e3 * noise[1], 2: 50.0 * noise[2]}
    sub, x2, kept = ident._drop_unfitted(full, prob, x, keep, params, counters, lines.append)
    n = 2 * robot.nv
    assert kept == [0, 2] and len(sub.segments) == 2 and sub.n_x == x2.size
    np.testing.assert_array_equal(x2, np.concatenate([x[:2], x[2:2 + n], x[2 + 2 * n:2 + 3 * n]]))
    assert "segment(s) 2" in lines[0]
    prob.state_costs = {0: 1e4 * noise[0], 1: 1e3 * noise[1], 2: 1e5 * noise[2]}
    assert ident._drop_unfitted(full, prob, x, keep, params, counters, None)[2] == [1]
    prob.state_costs = {0: noise[0], 1: noise[1], 2: noise[2]}
    same = ident._drop_unfitted(full, prob, x, keep, params, counters, None)
    assert same[0] is prob and same[2] == keep


@pytest.mark.parametrize("dense_max", [ident.DENSE_LM_MAX, 0.0])
def test_recovers_known_parameters_noise_free(planar_free, monkeypatch, dense_max):
    """k and c from the free motion to 1e-6, with the stages on MINPACK (this problem's size) and on the block-arrow
    solver (every stage sent there)."""
    monkeypatch.setattr(ident, "DENSE_LM_MAX", dense_max)
    rec = ident.recording_from_result(planar_free, noise=0.0, truth={"k": 2000.0, "c": 100.0})
    fit = ident.identify(rec, ["k", "c"], start={"k": 3000.0, "c": 50.0})
    assert fit.converged
    np.testing.assert_allclose(fit.estimate, [2000.0, 100.0], rtol=1e-6)
    assert all(fit.identifiable)


def test_the_fitted_model_predicts_another_motion_to_the_noise(free_fits):
    """Fitted on one recording, the model predicts another motion (an approach 0.65 s shorter, another noise
    seed; only the segments' start states fitted) to the noise; with k 30 % off, the base IMU sees it."""
    fit = copy.deepcopy(free_fits[0])
    sc = ident_scenario_with(approach_end=1.2)
    other = fbmm.simulate(sc.robot, sc.q0, sc.v0, 0.8, sc.dt, controller=sc.controller)
    held_out = ident.recording_from_result(other, noise=0.01, seed=1)
    val = ident.validate(held_out, fit, segment=0.4)
    assert set(val.error_over_noise) == {"encoders", "base_acceleration"}  # no contact: the force sensor reads 0
    assert all(ratio < 1.2 for ratio in val.error_over_noise.values())
    fit.estimate = fit.estimate * np.array([1.3, 1.0])
    assert ident.validate(held_out, fit, segment=0.4).error_over_noise["base_acceleration"] > 3.0


def ident_scenario_with(**overrides):
    import sims.identify

    return sims.identify.excitation("planar", **overrides)


@pytest.fixture(scope="module")
def free_fits(planar_free):
    """k and c fitted to the free recording with 1 % noise, seeds 0-2."""
    return [ident.identify(ident.recording_from_result(planar_free, noise=0.01, seed=seed), ["k", "c"],
                           start={"k": 2200.0, "c": 90.0}, segment=0.4) for seed in range(3)]


def test_standard_errors_cover_the_truth(free_fits):
    inside = 0
    for fit in free_fits:
        assert fit.covariance.startswith("hac")
        inside += int(np.all(np.abs(fit.estimate - [2000.0, 100.0]) <= 2 * fit.stderr))
        assert 0.5 < fit.sigma2 < 2.0  # the weights are the noise levels: unit residual variance
        assert fit.fits_noise and "MISFIT" not in fit.table()
    assert inside >= 2


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_newey_west_recovers_the_long_run_variance_of_correlated_scores(rho):
    """AR(1) scores in 4 independent segments: the HAC estimate of var(Σ g) is near T/(1-ρ)² (Bartlett's bias
    is downward, a few tens of per cent at ρ = 0.9), where the iid formula gives T, 100 times less."""
    rng = np.random.default_rng(0)
    ratios, lags = [], []
    for _ in range(10):
        segments = []
        for _ in range(4):
            e = rng.standard_normal(500)
            x = np.zeros(500)
            x[0] = e[0] / np.sqrt(1.0 - rho ** 2)
            for t in range(1, 500):
                x[t] = rho * x[t - 1] + e[t]
            segments.append(x[:, None])
        lag = ident.hac_bandwidth(segments)
        lags.append(lag)
        ratios.append(ident.hac_meat(segments, lag)[0, 0] / (2000 / (1.0 - rho) ** 2))
    assert 0.6 < np.mean(ratios) < 1.2
    assert (np.mean(lags) < 3) == (rho == 0.0)


def test_friction_without_sliding_is_not_identifiable(planar_free):
    rec = ident.recording_from_result(planar_free, noise=0.01)
    rec.surfaces = [{"name": "roof", "point": [0.0, 0.0, 5.0], "normal": [0.0, 0.0, -1.0], "stiffness": 1000.0,
                     "damping": 0.0, "mu": 0.3, "frame": "ee"}]  # never touched
    fit = ident.identify(rec, ["k", "mu"], max_nfev=6)
    assert fit.identifiable == [True, False]
    assert "mu" in fit.notes


def test_a_fit_stopped_early_says_so_and_keeps_its_best(planar_free):
    rec = ident.recording_from_result(planar_free, noise=0.0)
    lines = []
    fit = ident.identify(rec, ["k"], start={"k": 3000.0}, max_nfev=2, state_nfev=1, progress=lines.append)
    assert not fit.converged
    # the last Levenberg-Marquardt run's evaluations (on the whole segments): the estimate is its cheapest point
    last = [ln for ln in lines[lines.index("  whole segments"):] if ln.startswith("evaluation")]
    seen = [(float(ln.split("cost ")[1].split()[0]), float(ln.split("k=")[1].split(")")[0])) for ln in last]
    assert len(seen) >= 2
    assert fit.estimate[0] == pytest.approx(min(seen)[1], rel=1e-5)
    # still far from the truth (k = 2000): the residuals are far above the noise, and the report says so
    assert fit.sigma2 > ident.MISFIT_VARIANCE and not fit.fits_noise
    assert "MISFIT" in fit.table() and fit.to_dict()["fits_noise"] is False


def test_a_fit_on_two_threads_is_the_fit_on_one(planar_free):
    """The segments' passes on two threads (each its own native twin) give the one-thread fit to the bit: the
    same estimate, statistics, steps and evaluations."""
    rec = ident.recording_from_result(planar_free, noise=0.01, seed=3)
    fits = [ident.identify(rec, ["k", "c"], start={"k": 3000.0, "c": 30.0}, segment=0.2, threads=n) for n in (1, 2)]
    np.testing.assert_array_equal(fits[0].estimate, fits[1].estimate)
    np.testing.assert_array_equal(fits[0].stderr, fits[1].stderr)
    assert (fits[0].steps, fits[0].n_fun, fits[0].n_jac) == (fits[1].steps, fits[1].n_fun, fits[1].n_jac)
    assert fits[0].converged and fits[1].converged


def test_bad_input_is_a_named_error(planar_free, tmp_path):
    rec = ident.recording_from_result(planar_free, noise=0.0)
    with pytest.raises(ParameterError, match="'fit'.*valid: .*k, c"):
        ident.identify(rec, ["K9"])
    with pytest.raises(ParameterError, match="'covariance' = 'white'.*hac, iid"):
        ident.identify(rec, ["k"], covariance="white")
    for bad in (0, 1.5, True):
        with pytest.raises(ParameterError, match="'threads'.*integer >= 1"):
            ident.identify(rec, ["k"], threads=bad)
    lacking = ident.Recording(rec.t, rec.dt, {"encoders": rec.channels["encoders"]}, rec.tau, {}, "planar")
    with pytest.raises(ParameterError, match="'channels' = 'ee_force'.*encoders"):
        ident.identify(lacking, ["k"], channels=["encoders", "ee_force"])
    path = ident.save_recording(rec, tmp_path / "rec.csv", planar_free.robot())
    text = path.read_text().splitlines()
    path.write_text("\n".join([text[0].replace("ee_force.z [N]", "ee_force.z"), *text[1:4]]))
    with pytest.raises(ParameterError, match="'recording column' = 'ee_force.z'"):
        ident.load_recording(path)
    path.write_text("\n".join([",".join(text[0].split(",")[:-1]), *[",".join(r.split(",")[:-1]) for r in text[1:4]]]))
    with pytest.raises(ParameterError, match="a column 'tau.theta2'"):
        ident.load_recording(path)


def test_cli_template_and_errors(tmp_path, capsys, planar_free):
    assert main(["identify", "--template", str(tmp_path), "--robot", "spatial"]) == 0
    header = (tmp_path / "recording.csv").read_text().splitlines()[0]
    assert header.startswith("t [s],encoders.x_b [m],") and "base_acceleration.tyre_fl.z [m/s^2]" in header
    assert main(["identify", str(tmp_path / "recording.csv"), "--fit", "K9", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fbmm: error:")
    rec = ident.save_recording(ident.recording_from_result(planar_free, noise=0.0), tmp_path / "rec.csv",
                               planar_free.robot())
    assert main(["identify", str(rec), "--fit", "k", "--held-out", str(tmp_path / "no.csv"),
                 "--out", str(tmp_path / "o")]) == 2  # refused before fitting
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'recording'" in err[0] and "no.csv" in err[0]
    assert main(["identify", str(rec), "--fit", "k", "--threads", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'threads' = 0" in err[0] and "integer >= 1" in err[0]
