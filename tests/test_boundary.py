"""The boundary between Python and the engines: what a State or an argument may hold, threads, interrupts, callbacks.

Each test here stood for a finding of issue #28 that crashed the process (SIGSEGV), read out of bounds, raced
silently or lost a run; after the fix each is a named fbmm error or a run that continues exactly. The physics is
not under test: the references are an uninterrupted run of the same simulator (bit for bit) and the sequential run.
"""

from __future__ import annotations

import os
import pickle
import signal
import threading
import time
import warnings
from typing import Any

import numpy as np
import pytest

import fbmm
import sims
from fbmm.errors import ConcurrentUseError, ParameterError, StateError

ENGINES = ("native", "reference")


@pytest.fixture(scope="module")
def planar() -> sims.Scenario:
    return sims.load_scenario("planar", "avee")


@pytest.fixture(scope="module")
def planar_native(planar: sims.Scenario) -> fbmm.Simulator:
    return sims.simulator(planar)


def _restored(state: fbmm.State, edit: dict[str, Any]) -> fbmm.State:
    """``state`` through its pickled dict with the core's fields replaced by ``edit``."""
    d = pickle.loads(pickle.dumps(state)).__getstate__()
    d["core"].update(edit)
    out = fbmm.State.__new__(fbmm.State)
    out.__setstate__(d)
    return out


# -- 1. the State's arrays --------------------------------------------------------------------------------------
EDITS = {
    "friction_prev empty": {"friction_prev": np.zeros((0, 3))},
    "sensor_prev empty": {"sensor_prev": np.zeros((0, 3))},
    "sensor_acc of 100 rows": {"sensor_acc": np.zeros((100, 3))},
    "active_cmd empty": {"active_cmd": np.zeros(0)},
    "tau_cmd too long": {"tau_cmd": np.zeros(40)},
    "q too short": {"q": np.zeros(2)},
    "v NaN": {"v": np.full(4, np.nan)},
    "q complex": {"q": np.zeros(4, dtype=complex)},
    "q of strings": {"q": np.array(["0"] * 4)},
    "k negative": {"k": -100},
    "k a float": {"k": 3.5},
    "rng all zero": {"rng": (0, 0, 0, 0, False, 0.0)},
    "rng short": {"rng": (1, 2)},
    "ctrl_ready a string": {"ctrl_ready": "yes"},
    "actuator_force_prev of 2": {"actuator_force_prev": np.zeros(2)},
    "ctrl None after the controller started": {"ctrl": None},  # the fuzz test's find under make sanitize
    "k at the end of int64": {"k": 2**63 - 1},
}


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("edit", sorted(EDITS))
def test_an_edited_pickle_is_a_state_error(planar: sims.Scenario, engine: str, edit: str) -> None:
    sim = sims.simulator(planar, engine=engine) if engine != "native" else sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    sim.step(state, 3)
    bad = _restored(state, EDITS[edit])
    with pytest.raises(StateError):
        sim.step(bad, 1)


def test_a_missing_field_and_a_foreign_pickle_are_state_errors(planar_native: fbmm.Simulator,
                                                                planar: sims.Scenario) -> None:
    state = planar_native.reset(planar.q0, planar.v0)
    d = state.__getstate__()
    del d["core"]["friction_prev"]
    s = fbmm.State.__new__(fbmm.State)
    s.__setstate__(d)
    with pytest.raises(StateError, match="friction_prev"):
        planar_native.step(s, 1)
    with pytest.raises(StateError, match="not a pickled fbmm.State"):
        fbmm.State.__new__(fbmm.State).__setstate__({"core": 1})


@pytest.mark.parametrize(("field", "value", "match"), [
    ("friction_prev", np.zeros((0, 3)), "friction_prev has shape"),
    ("sensor_acc", np.zeros((100, 3)), "sensor_acc has shape"),
    ("sensor_prev", np.zeros((0, 3)), "sensor_prev has shape"),
    ("active_cmd", np.zeros(0), "active_cmd = an array of 0 values"),
    ("ctrl", np.zeros(3), "ctrl .* has 3 values"),
    ("ctrl_info", np.zeros(1), "ctrl_info .* has 1 values"),
    ("k", -100, r"state.k = -100 is invalid; valid: a step index in \[0, 2\*\*53\]"),
    ("k", 2**63 - 1, r"state.k = 9223372036854775807 is invalid"),
])
def test_writes_through_state_core_are_checked_by_the_native_engine(planar: sims.Scenario, field: str, value: Any,
                                                                   match: str) -> None:
    sim = sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    sim.step(state, 2)  # the native controller has started: ctrl and ctrl_info have their sizes
    with pytest.raises(StateError, match=match):
        setattr(state.core, field, value)  # a fixed-size array refuses another size here,
        sim.step(state, 1)  # the resizable ones (a kernel's run state) and k when the state is stepped


def test_an_empty_command_with_a_control_period_of_two_steps(planar: sims.Scenario) -> None:
    sc = sims.load_scenario("planar", "avee", control_period=2e-3)
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 1)  # the next step holds the command: it is read, not computed
    with pytest.raises(StateError, match="active_cmd"):
        state.core.active_cmd = np.zeros(0)
        sim.step(state, 1)


def test_a_sound_restored_state_continues_exactly(planar_native: fbmm.Simulator, planar: sims.Scenario) -> None:
    state = planar_native.reset(planar.q0, planar.v0)
    planar_native.step(state, 50)
    twin = _restored(state, {})
    planar_native.step(state, 50)
    planar_native.step(twin, 50)
    assert np.array_equal(state.q, twin.q) and np.array_equal(state.v, twin.v)


# -- 2. helpers with array arguments ----------------------------------------------------------------------------
def test_static_equilibria_checks_its_rows() -> None:
    robot = fbmm.load_robot("spatial")
    with pytest.raises(ParameterError, match=r"ee_forces.*shape \(2000, 3\).*got shape \(0, 3\)"):
        robot.static_equilibria(np.tile(robot.q0, (2000, 1)), np.zeros((0, 3)))
    with pytest.raises(ParameterError, match="ee_forces"):
        robot.static_equilibria(np.tile(robot.q0, (2, 1)), np.zeros((1, 3)))
    with pytest.raises(ParameterError, match="qs"):
        robot.static_equilibria(np.zeros((2, 3)))
    # the native solver checks again, for a caller that reaches it directly
    solver = robot._native_equilibrium()
    if solver is not None:
        with pytest.raises(StateError, match="ee_forces has 0 rows for 2000"):
            solver.solve_many(np.tile(robot.q0, (2000, 1)), np.zeros((0, 3)))


def test_a_force_element_that_adds_a_channel_during_the_run_is_named() -> None:
    class Late(fbmm.ForceElement):
        def compute(self, model: Any, data: Any, q: Any, v: Any, t: float, tau: np.ndarray) -> None:
            self.values = {"f": np.array([1.0])}

    for engine in ENGINES:
        robot = fbmm.load_robot("planar")
        robot.force_elements.append(Late("late"))
        with pytest.raises(fbmm.SimulationError, match=r"force element 'late' reported values\['f'\]"):
            fbmm.simulate(robot, duration=0.01, engine=engine)


# -- 3. threads and re-entrance ---------------------------------------------------------------------------------
def _run_pair(sim: fbmm.Simulator, states: list[fbmm.State], n: int, threaded: bool) -> None:
    if not threaded:
        for s in states:
            sim.step(s, n)
        return
    errors: list[BaseException] = []

    def work(s: fbmm.State) -> None:
        try:
            for _ in range(n // 50):
                sim.step(s, 50)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s,)) for s in states]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors


@pytest.mark.parametrize("native_controller", [True, False], ids=["native kernel", "Python controller"])
def test_one_simulator_shared_by_two_threads_equals_the_sequential_run(planar: sims.Scenario,
                                                                      native_controller: bool) -> None:
    sim = sims.simulator(planar, native_controller=native_controller)
    ref = [sim.reset(planar.q0, planar.v0) for _ in range(2)]
    _run_pair(sim, ref, 1000, threaded=False)
    for _ in range(3):
        got = [sim.reset(planar.q0, planar.v0) for _ in range(2)]
        _run_pair(sim, got, 1000, threaded=True)
        for r, g in zip(ref, got, strict=True):
            assert g.k == r.k and np.array_equal(g.q, r.q) and np.array_equal(g.v, r.v)


class _Gate(fbmm.Controller):
    """Zero torques; its first call waits (inside the step) until ``release`` is set."""

    def __init__(self) -> None:
        self.inside = threading.Event()
        self.release = threading.Event()

    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        pass

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        if not self.inside.is_set():
            self.inside.set()
            self.release.wait(10)
        return fbmm.Command(tau=np.zeros(len(measurement.v)))

    def __deepcopy__(self, memo: dict[int, Any]) -> _Gate:
        return self  # one gate shared by the test and the state


@pytest.mark.parametrize("engine", ENGINES)
def test_one_state_stepped_by_two_threads_is_refused(engine: str) -> None:
    gate = _Gate()
    sim = fbmm.Simulator(fbmm.load_robot("planar"), controller=gate, engine=engine)
    state = sim.reset()
    worker = threading.Thread(target=sim.step, args=(state, 5))
    worker.start()
    assert gate.inside.wait(10)
    try:
        with pytest.raises(ConcurrentUseError, match="another thread"):
            sim.step(state, 1)
        other = sim.reset()  # another state of the same simulator takes its turn once the first step is done
    finally:
        gate.release.set()
        worker.join()
    sim.step(other, 5)
    assert state.k == 5 and other.k == 5


class _Reentrant(fbmm.Controller):
    """Steps its own simulator from inside its call."""

    def __init__(self) -> None:
        self.sim: fbmm.Simulator | None = None
        self.other: fbmm.State | None = None

    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        pass

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        assert self.sim is not None and self.other is not None
        self.sim.step(self.other, 1)
        return fbmm.Command(tau=np.zeros(4))


@pytest.mark.parametrize("engine", ENGINES)
def test_stepping_from_a_callback_is_a_named_error(engine: str) -> None:
    robot = fbmm.load_robot("planar")
    ctrl = _Reentrant()
    sim = fbmm.Simulator(robot, controller=ctrl, engine=engine)
    other = sim.reset()
    state = sim.reset()
    state.controller.sim = sim
    state.controller.other = other
    with pytest.raises(ConcurrentUseError, match="callback of its own step"):
        sim.step(state, 1)
    assert state.k == 0


# -- 4. Ctrl-C --------------------------------------------------------------------------------------------------
@pytest.mark.skipif(os.name != "posix", reason="SIGINT from a thread needs POSIX signals")
@pytest.mark.parametrize("recorded", [False, True], ids=["step", "run"])
@pytest.mark.usefixtures("default_sigint")
def test_ctrl_c_stops_a_long_native_step_at_a_consistent_state(planar: sims.Scenario, recorded: bool) -> None:
    sim = sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    sent: list[float] = []

    def interrupt() -> None:
        time.sleep(0.3)
        sent.append(time.perf_counter())
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt).start()
    with pytest.raises(KeyboardInterrupt) as info:
        if recorded:
            sim.run(state, 5000.0, record_every=1000)
        else:
            sim.step(state, 5_000_000)
    latency = time.perf_counter() - sent[0]
    assert latency < 1.0, latency  # answered within ~10 ms of wall time; generous on a loaded machine
    k = state.k
    assert 0 < k < 5_000_000
    if recorded:
        partial = info.value.partial_result  # type: ignore[attr-defined]
        assert partial.meta["status"] == "interrupted" and 0 < len(partial.t)
        assert partial.t[-1] <= state.t
    # the state is a completed step: continuing equals an uninterrupted run to the same step
    sim.step(state, 100)
    fresh = sim.reset(planar.q0, planar.v0)
    sim.step(fresh, k + 100)
    assert np.array_equal(state.q, fresh.q) and np.array_equal(state.v, fresh.v)


# -- 5. exceptions in callbacks ---------------------------------------------------------------------------------
class _Flaky(fbmm.Controller):
    """A PD hold that raises at its ``fail_at``-th call, once, before changing anything."""

    def __init__(self, fail_at: int) -> None:
        self.fail_at = fail_at
        self.calls = 0
        self.failed = False

    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        self.q_ref = np.array(measurement.q)

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        if self.calls == self.fail_at and not self.failed:
            self.failed = True
            raise RuntimeError("sensor dropped out")
        self.calls += 1
        tau = -50.0 * (measurement.q - self.q_ref) - 5.0 * measurement.v
        return fbmm.Command(tau=tau, info={"calls": float(self.calls)})


@pytest.mark.parametrize("engine", ENGINES)
def test_a_callback_that_raises_leaves_the_last_completed_step(engine: str) -> None:
    robot = fbmm.load_robot("planar")
    q0 = robot.static_equilibrium(robot.q0)
    sensors = fbmm.Sensors(noise=fbmm.SensorNoise(q=1e-4, v=1e-3), seed=3)  # the generator must be rewound too
    sim = fbmm.Simulator(robot, controller=_Flaky(fail_at=10**9), sensors=sensors, engine=engine)
    ref = sim.reset(q0)
    sim.step(ref, 60)
    flaky = fbmm.Simulator(robot, controller=_Flaky(fail_at=25), sensors=sensors, engine=engine)
    state = flaky.reset(q0)
    with pytest.raises(RuntimeError, match="sensor dropped out") as info:
        flaky.run(state, 0.06, final_sample=False)
    assert state.k == 25
    partial = info.value.partial_result  # type: ignore[attr-defined]
    assert partial.meta["status"] == "failed" and len(partial.t) == 25
    flaky.step(state, 35)  # the retry: the controller's 26th call succeeds
    assert np.array_equal(state.q, ref.q) and np.array_equal(state.v, ref.v)
    assert state.to_dict()["rng"] == ref.to_dict()["rng"]
    assert np.array_equal(state.to_dict()["sensor_acc"], ref.to_dict()["sensor_acc"])


# -- 6. coercions and physical bounds ---------------------------------------------------------------------------
def test_no_silent_coercion() -> None:
    robot = fbmm.load_robot("planar")
    sim = fbmm.Simulator(robot)
    with pytest.raises(ParameterError, match="v0"):
        sim.reset(v0=np.zeros((2, 2)))
    with pytest.raises(ParameterError, match="q0"):
        sim.reset(q0=robot.q0.astype(complex))
    with pytest.raises(ParameterError, match="duration"):
        fbmm.simulate(robot, duration="1")  # type: ignore[arg-type]
    state = sim.reset()
    with pytest.raises(AttributeError):
        state.tau_cmd = np.ones(4)  # type: ignore[attr-defined]
    with pytest.raises(ParameterError, match="state.v"):
        state.v = np.zeros(4, dtype=complex)


def test_state_q_refuses_a_non_unit_quaternion_as_reset_does() -> None:
    robot = fbmm.load_robot("spatial")
    sim = fbmm.Simulator(robot)
    state = sim.reset()
    q = robot.q0.copy()
    q[3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(ParameterError, match="q0"):
        sim.reset(q)
    with pytest.raises(ParameterError, match="unit norm"):
        state.q = q
    d = state.__getstate__()
    d["core"]["q"] = np.zeros(robot.nq)  # a zero quaternion
    s = fbmm.State.__new__(fbmm.State)
    s.__setstate__(d)
    with pytest.raises(StateError, match="quaternion"):
        sim.step(s, 1)
    state.core.q = q  # a write through the native core: the size fits, the quaternion is checked at the step
    with pytest.raises(StateError, match="quaternion"):
        sim.step(state, 1)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_wall_far_too_stiff_for_dt_ends_diverged_not_ok(engine: str) -> None:
    sc = sims.load_scenario("planar", "avee", wall_stiffness=1e9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fbmm.StabilityWarning)
        sim = sims.simulator(sc, engine=engine) if engine != "native" else sims.simulator(sc)
        state = sim.reset(sc.q0, sc.v0)
        with pytest.raises(fbmm.SimulationDiverged, match="max_speed") as info:
            sim.run(state, 2.5)
    assert info.value.result.meta["status"] == "diverged"


# -- 12. errors that name what is wrong -------------------------------------------------------------------------
class _Logger(fbmm.Controller):
    def __init__(self, signal_value: Any) -> None:
        self.signal_value = signal_value
        self.calls = 0

    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        pass

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        self.calls += 1
        value = self.signal_value(self.calls) if callable(self.signal_value) else self.signal_value
        return fbmm.Command(tau=np.zeros(4), info={"probe": value})


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("value", [object(), lambda i: np.zeros(1 + (i > 3))], ids=["object", "changing shape"])
def test_a_bad_logged_signal_is_named(engine: str, value: Any) -> None:
    robot = fbmm.load_robot("planar")
    with pytest.raises(fbmm.ControllerError, match=r"Command.info\['probe'\]"):
        fbmm.simulate(robot, duration=0.01, controller=_Logger(value), engine=engine)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_complex_torque_is_refused_not_truncated(engine: str) -> None:
    robot = fbmm.load_robot("planar")
    with pytest.raises(fbmm.ControllerError, match="Command.tau"):
        fbmm.simulate(robot, duration=0.01, controller=_Complex(),
                      engine=engine)


class _Complex(fbmm.Controller):
    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        pass

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        return fbmm.Command(tau=np.zeros(4, dtype=complex) + 1j)


# -- the State's arrays are views of native memory (issue 29) ---------------------------------------------------
def test_state_arrays_are_read_only_views_that_follow_the_native_state(planar: sims.Scenario) -> None:
    sim = sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    q, v = state.q, state.v
    assert state.q is q and not q.flags.writeable and not v.flags.writeable  # made once, read-only
    before = q.copy()
    sim.step(state, 10)
    assert not np.array_equal(q, before)  # the view follows the state as it is stepped (copy to keep a value)
    assert np.array_equal(q, state.to_dict()["q"]) and np.array_equal(v, state.to_dict()["v"])
    with pytest.raises(ValueError):
        q[0] = 1.0
    state.q = before  # a write copies into the same memory: the view shows it
    assert np.array_equal(q, before)
    with pytest.raises(StateError, match="its size is fixed"):
        state.core.v = np.zeros(7)
    snap = state.copy()
    assert snap.q is not q and np.array_equal(snap.q, q)
    sim.step(state, 1)
    assert not np.array_equal(snap.q, q)  # a copy has its own memory


def test_a_view_outlives_its_state_safely(planar: sims.Scenario) -> None:
    sim = sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    sim.step(state, 5)
    q = state.q
    expected = q.copy()
    del state  # the view keeps the native state alive
    import gc

    gc.collect()
    assert np.array_equal(q, expected)


@pytest.mark.parametrize("engine", ENGINES)
def test_the_fast_path_equals_the_checked_path(planar: sims.Scenario, engine: str) -> None:
    sim = sims.simulator(planar, engine=engine) if engine != "native" else sims.simulator(planar)
    a = sim.reset(planar.q0, planar.v0)
    b = sim.reset(planar.q0, planar.v0)
    for _ in range(300):
        sim.step(a, 1)
    sim.step(b, 300)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v) and a.k == b.k == 300
    with pytest.raises(ParameterError, match="'n'"):
        sim.step(a, -1)
    with pytest.raises(ParameterError, match="'n'"):
        sim.step(a, 1.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("edit", ["quaternion", "nan"])
def test_a_kernel_run_state_that_cannot_be_its_own_is_a_state_error(edit: str) -> None:
    """The fuzz test's find under make sanitize: a spatial SMIC kernel's equilibrium configuration (q_eq, in
    state.ctrl) with a non-unit quaternion reached Pinocchio's rotation code (an assertion in a checked build,
    garbage in a release one); a NaN anywhere in state.ctrl likewise."""
    sc = sims.load_scenario("spatial", task_feedback="slow")
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 3)
    kernel = sim._engine.controller_kernel
    assert kernel is not None
    (offset, size), = [(o, n) for _, name, o, n in kernel.slots if name == "q_eq"]
    d = state.__getstate__()
    ctrl = np.array(d["core"]["ctrl"])
    if edit == "quaternion":
        ctrl[offset + 3:offset + 7] *= 1.5  # the free flyer's quaternion, x y z w after the position
    else:
        ctrl[offset] = np.nan
    d["core"]["ctrl"] = ctrl
    bad = fbmm.State.__new__(fbmm.State)
    bad.__setstate__(d)
    with pytest.raises(StateError, match="q_eq|not finite"):
        sim.step(bad, 1)


@pytest.mark.parametrize("query", ["ee_position", "potential_energy", "static_equilibrium"])
def test_a_robot_query_refuses_a_configuration_whose_quaternion_is_not_unit(query: str) -> None:
    """CI's draw of the fuzz test: 1e300 in every entry of the spatial q gave ee_position NaN, status ok."""
    robot = fbmm.load_robot("spatial")
    with pytest.raises(fbmm.ParameterError, match="quaternions have unit norm") as info:
        getattr(robot, query)(np.full(robot.nq, 1e300))
    assert info.value.name == "q"
