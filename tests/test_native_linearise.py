"""The native engine's step linearisation (fbmm/native/src/linearise.cpp) against its Python twin.

``StepLinearisation`` has two implementations of the same derivatives; the Python one is held against central
differences of the engine's step in tests/test_linearise.py, tests/test_identify.py and tests/test_ocp.py (which
now run the native one by default, so the native one meets the same differences there). Here the two are held
equal to rounding on the cases that exercise every part: suspension and tyres, the surfaces' penalty and their
friction sliding and sticking, one contact and two coupled, joint and point actuators (the AVCB and the sensed,
gated AVEE) with a command, the accelerometer blocks, and every parameter the elements have.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from contact_cases import two_contacts

import fbmm
from fbmm.errors import ParameterError, SimulationError, StateError
from fbmm.step_jacobian import StepLinearisation, StepParameter
from sims.scenario import load_scenario, simulator

BLOCKS = ("A", "B", "P", "latency_z", "latency_u", "latency_p", "latency")


def assert_same(native, python, rel: float = 1e-9) -> None:
    np.testing.assert_allclose(native.q_next, python.q_next, rtol=0, atol=1e-14)
    np.testing.assert_allclose(native.v_next, python.v_next, rtol=0, atol=1e-12 * max(1.0, np.abs(python.v_next).max()))
    assert native.friction_fd == python.friction_fd
    for name in BLOCKS:
        a, b = getattr(native, name), getattr(python, name)
        if b is None:
            assert a is None, name
            continue
        scale = max(1e-300, float(np.max(np.abs(b)))) if b.size else 1.0
        np.testing.assert_allclose(a, b, rtol=0, atol=rel * scale, err_msg=name)


def all_parameters(lin: StepLinearisation) -> list[StepParameter]:
    return [StepParameter((el.name,), attr) for el in [*lin.passive, *lin.surfaces] for attr in el.PARAMETERS]


def pair(setup) -> tuple[StepLinearisation, StepLinearisation]:
    native, python = StepLinearisation(setup), StepLinearisation(setup, engine="python")
    assert native.engine == "native" and python.engine == "python"
    return native, python


@pytest.fixture(scope="module", params=[("planar", "avcb"), ("planar", "avee"), ("spatial", "avcb"),
                                        ("spatial", "avee")])
def in_contact(request):
    """A scenario run into its contact phase: the simulator, the state and its held command."""
    name, vibration = request.param
    sc = load_scenario(name, vibration=vibration, mu=0.3)  # the planar roof is frictionless by default
    sim = simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, int(round(2.6 / sc.dt)))
    d = state.to_dict()
    return sim, state.q.copy(), state.v.copy(), np.asarray(d["tau_cmd"], float), np.asarray(d["active_cmd"], float)


def test_the_two_linearisations_agree_in_contact_with_actuators_and_every_parameter(in_contact):
    sim, q, v, tau, active = in_contact
    native, python = pair(sim.setup)
    rng = np.random.default_rng(3)
    commands = [active, active + rng.normal(0.0, 5.0, active.size)]  # the run's and one with every actuator on
    for cmd in commands:
        for has_prev in (True, False):
            params = all_parameters(python)
            a = native.jacobian(q, v, tau, cmd, 2.6, has_prev=has_prev, params=params)
            b = python.jacobian(q, v, tau, cmd, 2.6, has_prev=has_prev, params=params)
            assert_same(a, b)
    assert b.friction_fd, "the state is meant to have an active contact with friction"


def test_the_native_step_is_the_engine_step_to_the_bit(in_contact):
    sim, q, v, tau, active = in_contact
    native, _ = pair(sim.setup)
    bare = fbmm.Simulator(sim.setup.robot, sim.setup.surfaces, None, dt=sim.setup.dt,
                          actuators=[a for n, a in sim.setup.actuators.items() if n not in sim.setup.robot.actuators])
    state = bare.reset(q, v)
    state.core.tau_cmd, state.core.active_cmd = tau, active
    bare.step(state, 3)
    qn, vn, *_ = native.node(q, v, tau, active, 0.0, 3)
    np.testing.assert_array_equal(qn, state.q)
    np.testing.assert_array_equal(vn, state.v)


def test_a_node_chains_the_same_derivatives_on_both(in_contact):
    sim, q, v, tau, active = in_contact
    native, python = pair(sim.setup)
    a, b = native.node(q, v, tau, active, 0.0, 5), python.node(q, v, tau, active, 0.0, 5)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-13)
    for x, y in zip(a[2:4], b[2:4], strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * np.abs(y).max())
    assert a[4] == b[4]


@pytest.mark.parametrize("mus", [(0.3, 0.2), (0.3, 1e6), (1e6, 1e6)])
def test_two_coupled_contacts_sliding_or_sticking(mus):
    """The EE on a roof and link3 on a wall at once: the joint solve's coupled derivative, and μ of each."""
    robot, q, v, surfaces = two_contacts(mus)
    model = robot.model
    rng = np.random.default_rng(5)
    sim = fbmm.Simulator(robot, surfaces, None, dt=1e-3)
    native, python = pair(sim.setup)
    params = [StepParameter(("w",), "mu"), StepParameter(("s",), "mu"), StepParameter(("w", "s"), "stiffness"),
              StepParameter(("w", "s"), "damping"), *all_parameters(python)]
    tau = rng.normal(0.0, 20.0, model.nv)
    a = native.jacobian(q, v, tau, np.zeros(native.nu - model.nv), 0.0, params=params)
    b = python.jacobian(q, v, tau, np.zeros(native.nu - model.nv), 0.0, params=params)
    assert all(c.in_contact for c in python.surfaces)
    assert_same(a, b)


def test_a_changed_parameter_rebuilds_the_native_twin():
    sc = load_scenario("planar")
    sim = simulator(sc)
    native, python = pair(sim.setup)
    q, v = sc.q0, np.full(sc.robot.nv, 0.1)
    tau, cmd = np.zeros(sc.robot.nv), np.zeros(native.nu - sc.robot.nv)
    before = native.jacobian(q, v, tau, cmd, 0.0).A.copy()
    for lin in (native, python):
        for el in lin.passive:
            for attr in el.PARAMETERS:
                setattr(el, attr, 1.5 * getattr(el, attr))
    after = native.jacobian(q, v, tau, cmd, 0.0)
    assert np.abs(after.A - before).max() > 0.0
    assert_same(after, python.jacobian(q, v, tau, cmd, 0.0))


class Pull(fbmm.ForceElement):
    """A Python element (no native twin): a spring pulling the first coordinate to zero."""

    PARAMETERS = ("k",)

    def __init__(self) -> None:
        super().__init__("pull")
        self.k = 10.0

    def compute(self, model, data, q, v, t, tau):
        tau[0] -= self.k * q[0]


def test_a_setup_without_a_native_derivative_takes_the_python_path():
    robot = fbmm.load_robot("planar")
    robot.force_elements = [*robot.force_elements, Pull()]
    robot.bind_elements() if hasattr(robot, "bind_elements") else None
    sim = fbmm.Simulator(robot, None, None, dt=1e-3)
    assert StepLinearisation(sim.setup).engine == "python"
    with pytest.raises(SimulationError, match="'pull'"):
        StepLinearisation(sim.setup, engine="native")
    assert StepLinearisation(sim.setup, friction="fd").engine == "python"
    with pytest.raises(ParameterError, match="'engine'"):
        StepLinearisation(sim.setup, engine="c++")


def test_bad_arrays_are_state_errors_and_unknown_parameters_named():
    """Wrong sizes and a quaternion off the unit sphere are StateErrors (the native boundary's checks)."""
    sc = load_scenario("spatial")
    sim = simulator(sc)
    lin = StepLinearisation(sim.setup)
    nv, n_act = sc.robot.nv, lin.nu - sc.robot.nv
    with pytest.raises(StateError, match="v has"):
        lin.jacobian(sc.q0, np.zeros(nv + 1), np.zeros(nv), np.zeros(n_act), 0.0)
    # a state that is not finite steps to NaN, as the Python path's arithmetic does (a fit's trial point far off)
    nan = lin.jacobian(sc.q0, np.full(nv, np.nan), np.zeros(nv), np.zeros(n_act), 0.0)
    assert np.all(np.isnan(nan.A)) and np.all(np.isnan(nan.v_next))
    with pytest.raises(SimulationError, match="not finite"):
        lin.node(sc.q0, np.full(nv, np.nan), np.zeros(nv), np.zeros(n_act), 0.0, 2)
    bad_q = sc.q0.copy()
    bad_q[3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(StateError, match="quaternion"):
        lin.jacobian(bad_q, np.zeros(nv), np.zeros(nv), np.zeros(n_act), 0.0)
    with pytest.raises(ParameterError, match="'params'"):
        lin.jacobian(sc.q0, np.zeros(nv), np.zeros(nv), np.zeros(n_act), 0.0, params=[StepParameter(("x",), "K1")])
    with pytest.raises(ValueError, match="no native derivative in 'K9'"):
        lin.jacobian(sc.q0, np.zeros(nv), np.zeros(nv), np.zeros(n_act), 0.0,
                     params=[StepParameter((lin.passive[0].name,), "K9")])


def test_two_threads_share_one_linearisation():
    """The native twin's workspace is one per engine: two threads take turns on it, and get what one alone gets."""
    sc = load_scenario("spatial")
    lin = StepLinearisation(simulator(sc).setup)
    nv, n_act = sc.robot.nv, lin.nu - sc.robot.nv
    rng = np.random.default_rng(1)
    points = [(sc.q0, rng.normal(0.0, 0.1, nv)) for _ in range(2)]
    alone = [lin.node(q, v, np.zeros(nv), np.zeros(n_act), 0.0, 20) for q, v in points]
    out: list = [None, None]

    def work(i: int) -> None:
        for _ in range(20):
            out[i] = lin.node(*points[i], np.zeros(nv), np.zeros(n_act), 0.0, 20)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for got, ref in zip(out, alone, strict=True):
        for x, y in zip(got[:4], ref[:4], strict=True):
            np.testing.assert_array_equal(x, y)
