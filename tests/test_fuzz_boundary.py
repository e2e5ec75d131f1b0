"""Fuzzing the boundary into C++ (issue 28): a State restored from edited pickle numbers, and the public helpers'
array arguments, either give finite, correctly shaped output or raise an :class:`fbmm.FbmmError` — never another
exception, never a crash.

Every example runs in a forked child of the test process, so that a crash (a segfault, a sanitizer's report
under ``make sanitize``) is that example's failure, with its signal or exit status, instead of the end of the
session. The child inherits the simulators built once here; the parent only reads what the child reports.

``KNOWN`` lists the foreign exceptions still raised where an FbmmError is due (issue 28, being fixed): each is
tolerated by name and message in its test only, so that the rest of the test keeps guarding the boundary; a crash
is never tolerated. Delete an entry when its fix lands.
"""

from __future__ import annotations

import copy
import os
import pickle
import signal
import traceback
import warnings
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from hypothesis_profiles import examples

import fbmm
import sims
from fbmm.core.state import State

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="each example runs in a forked child (POSIX)")

BOUNDARY = settings(max_examples=examples(30), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# Found by these tests on the working tree of issue 28 (once the State's arrays were checked): what a test still
# gets instead of an FbmmError, as (exception type, a substring of its message).
KNOWN: dict[str, tuple[tuple[type[BaseException], str], ...]] = {}  # every finding of issue 28 is fixed


# -- the harness --------------------------------------------------------------------------------------------------
def in_child(fn: Callable[[], None], known: tuple[tuple[type[BaseException], str], ...] = ()) -> tuple[str, str]:
    """Run ``fn`` in a forked child: ``("ok", "")``, ``("fbmm", message)``, ``("known", message)`` (an exception
    of ``known``: its type and a substring of its message), ``("error", traceback)`` or ``("crash", how the child
    ended)``. Warnings are recorded, not raised (a user's default filters)."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report and leave without running the parent's cleanup
        try:
            os.close(read_end)
            try:
                with warnings.catch_warnings(record=True):
                    warnings.simplefilter("always")
                    fn()
                outcome = ("ok", "")
            except fbmm.FbmmError as exc:
                outcome = ("fbmm", f"{type(exc).__name__}: {exc}")
            except BaseException as exc:  # noqa: B036 - everything else is what this test is looking for
                message = f"{type(exc).__name__}: {exc}"
                tolerated = any(isinstance(exc, kind) and text in str(exc) for kind, text in known)
                outcome = ("known", message) if tolerated else ("error", traceback.format_exc())
            data = pickle.dumps(outcome)
            while data:
                data = data[os.write(write_end, data):]
        finally:
            os._exit(0)
    os.close(write_end)
    chunks = []
    with os.fdopen(read_end, "rb") as pipe:
        while chunk := pipe.read():
            chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return "crash", f"the child was killed by {signal.Signals(os.WTERMSIG(status)).name}"
    if os.WEXITSTATUS(status) != 0 or not chunks:
        return "crash", f"the child exited with status {os.WEXITSTATUS(status)} (a sanitizer's report?)"
    return pickle.loads(b"".join(chunks))


def check(fn: Callable[[], None], known: str | None = None) -> None:
    """``fn`` succeeds (its own checks included) or raises an FbmmError (or one of ``KNOWN[known]``), in a child
    process."""
    outcome, detail = in_child(fn, KNOWN.get(known or "", ()))
    assert outcome in ("ok", "fbmm", "known"), f"{outcome}: {detail}"


def finite(name: str, value: Any, shape: tuple[int, ...]) -> None:
    arr = np.asarray(value)
    assert arr.shape == shape, f"{name}: shape {arr.shape}, expected {shape}"
    assert arr.dtype == np.float64 and np.all(np.isfinite(arr)), f"{name}: not finite float64: {arr!r}"


# -- the setups, built once ---------------------------------------------------------------------------------------
SETUPS = {
    # a controller period of two steps (the held command is read between calls) and sensor noise (the generator)
    "planar": dict(name="planar", vibration="avee", overrides=dict(control_period=0.002, noise_q=1e-4,
                                                                   noise_force=0.01, noise_accel=0.01)),
    "spatial": dict(name="spatial", vibration="avee", overrides={}),
    # the built-in controllers run in Python inside the native engine: no kernel state in the core
    "planar-python": dict(name="planar", vibration="avee", overrides={}, native_controller=False),
}


@cache
def setup(key: str) -> tuple[Any, fbmm.Simulator, State]:
    """(scenario, simulator, a state 20 steps in) of ``SETUPS[key]``."""
    spec = SETUPS[key]
    scenario = sims.load_scenario(spec["name"], spec["vibration"], **spec["overrides"])
    kwargs = {} if "native_controller" not in spec else {"native_controller": spec["native_controller"]}
    sim = sims.simulator(scenario, **kwargs)
    state = sim.reset(scenario.q0, scenario.v0)
    sim.step(state, 20)
    return scenario, sim, state


def check_stepped(sim: fbmm.Simulator, state: State, n: int, run: bool) -> None:
    """Step (or run) ``state`` and check that what it ends at is finite and of the simulator's shapes."""
    layout = sim.setup.layout
    sim.attach(state)
    k0 = state.k
    if run:
        result = sim.run(state, n * sim.dt)
        assert result.meta["status"] == "ok"
        for name in ("q", "v", "tau", "ee_position"):
            arr = result.arrays[name]
            assert np.all(np.isfinite(arr)), name
        assert result.arrays["q"].shape == (n + 1, layout.nq)
    else:
        sim.step(state, n)
    assert state.k == k0 + n
    finite("q", state.q, (layout.nq,))
    finite("v", state.v, (layout.nv,))
    for name, shape in (("tau_cmd", (layout.nv,)), ("active_cmd", (layout.n_active,)),
                        ("sensor_prev", (layout.n_points, 3)), ("sensor_acc", (layout.n_points, 3)),
                        ("friction_prev", (layout.n_surfaces, 3)), ("actuator_force_prev", (3,))):
        finite(name, state.to_dict()[name], shape)


# -- odd values ---------------------------------------------------------------------------------------------------
ODD_FLOATS = st.one_of(
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 5e-324, 2.2250738585072014e-308, 1e-300, 1e300, 1.7976931348623157e308,
                     -1.7976931348623157e308, float("nan"), float("inf"), float("-inf")]),
    st.floats(width=64),
)
DTYPES = [np.float64, np.float32, np.int64, np.int8, np.uint64, np.bool_, np.complex128]
NOT_ARRAYS = st.sampled_from([None, "abc", b"\x00\x01", [1.0, [2.0, 3.0]], {"a": 1.0}, 3.0, object(), (), [[]]])


def odd_shapes(good: tuple[int, ...]) -> st.SearchStrategy[tuple[int, ...]]:
    """Shapes near ``good``: itself, empty, one dimension off by one, flattened, an extra axis, far too many rows."""
    options = [good, good, (0,), (0,) + good[1:], (), good + (1,), (int(np.prod(good)),), (100,) + good[1:],
               (1,) + good]
    for axis, size in enumerate(good):
        for d in (-1, 1):
            if size + d >= 0:
                options.append(good[:axis] + (size + d,) + good[axis + 1:])
    if len(good) == 2:
        options.append(good[::-1])
    return st.sampled_from(options)


@st.composite
def near(draw: st.DrawFn, good: Any) -> Any:
    """A value in place of the array ``good``: good's values with odd entries, another shape or dtype, or no array."""
    good = np.asarray(good, dtype=float)
    kind = draw(st.sampled_from(["entries", "entries", "shape", "dtype", "random", "not an array"]))
    if kind == "not an array":
        return draw(NOT_ARRAYS)
    if kind == "random":
        dtype = draw(st.sampled_from(DTYPES))
        return draw(hnp.arrays(dtype, draw(odd_shapes(good.shape)),
                               elements=ODD_FLOATS if dtype in (np.float64,) else None))
    out = good.copy()
    if kind == "shape":
        shape = draw(odd_shapes(good.shape))
        flat = np.resize(out.ravel(), int(np.prod(shape))) if out.size else np.zeros(int(np.prod(shape)))
        out = flat.reshape(shape)
    if out.size and kind in ("entries", "shape"):
        for _ in range(draw(st.integers(1, 3))):
            out.flat[draw(st.integers(0, out.size - 1))] = draw(ODD_FLOATS)
    if kind == "dtype":
        dtype = draw(st.sampled_from(DTYPES))
        with np.errstate(invalid="ignore", over="ignore"):
            out = out.astype(dtype)
        if draw(st.booleans()):
            out = np.asfortranarray(out) if out.ndim == 2 else out[::-1]
    return out


def scalar_field(name: str, good: Any) -> st.SearchStrategy[Any]:
    """Odd values of a core's scalar field: the step index, a flag, the noise generator's words."""
    odd = st.one_of(st.sampled_from([None, "1", float("nan"), float("inf"), 1.5, -1, 2, np.int8(3)]), NOT_ARRAYS)
    if name == "k":
        return st.one_of(st.integers(-(2**70), 2**70), st.sampled_from([-100, -1, 0, 2**31, 2**63 - 1, 2**63]), odd)
    if name == "rng":
        word = st.one_of(st.integers(-(2**65), 2**65), st.sampled_from([0, 2**64 - 1, 2**64, -1]), ODD_FLOATS)
        spare = st.one_of(st.booleans(), st.integers(-1, 2))
        return st.one_of(
            st.tuples(word, word, word, word, spare, ODD_FLOATS),
            st.lists(word, max_size=8).map(tuple),
            st.just((0, 0, 0, 0, False, 0.0)),  # the generator's one forbidden state
            odd,
        )
    return st.one_of(st.sampled_from([True, False, 0, 1, np.bool_(True), np.float64(1.0)]), odd)


SCALARS = ("k", "ctrl_ready", "sensed", "sensor_has_prev", "rng")
ARRAYS = ("q", "v", "tau_cmd", "active_cmd", "sensor_prev", "sensor_acc", "friction_prev", "actuator_force_prev",
          "ctrl", "ctrl_info")


def field_value(field: str, core: dict[str, Any]) -> st.SearchStrategy[Any]:
    return scalar_field(field, core[field]) if field in SCALARS else near(core[field])


def restored(d: dict[str, Any]) -> State:
    """A State from a pickle's dict, as pickle.loads makes it."""
    state = State.__new__(State)
    state.__setstate__(d)
    return state


# -- a State restored from edited numbers -------------------------------------------------------------------------
@pytest.mark.parametrize("field", SCALARS + ARRAYS + ("missing",))
@BOUNDARY
@given(setup_key=st.sampled_from(sorted(SETUPS)), data=st.data(), n=st.sampled_from([1, 2, 3]), run=st.booleans())
def test_restored_state_with_one_edited_field_steps_or_raises_fbmm_error(field, setup_key, data, n, run):
    _, sim, state = setup(setup_key)
    d = copy.deepcopy(state.__getstate__())
    if field == "missing":
        del d["core"][data.draw(st.sampled_from(sorted(d["core"])), label="deleted")]
    else:
        d["core"][field] = data.draw(field_value(field, d["core"]), label=field)
    check(lambda: check_stepped(sim, restored(d), n, run))


@BOUNDARY
@given(setup_key=st.sampled_from(sorted(SETUPS)), data=st.data(), n=st.sampled_from([1, 2, 5]))
def test_restored_state_with_several_edited_fields_steps_or_raises_fbmm_error(setup_key, data, n):
    _, sim, state = setup(setup_key)
    d = copy.deepcopy(state.__getstate__())
    for field in data.draw(st.lists(st.sampled_from(SCALARS + ARRAYS), min_size=2, max_size=4, unique=True)):
        d["core"][field] = data.draw(field_value(field, d["core"]), label=field)
    check(lambda: check_stepped(sim, restored(d), n, run=False))


@BOUNDARY
@given(setup_key=st.sampled_from(sorted(SETUPS)), data=st.data())
def test_restored_state_with_edited_layout_or_controller_steps_or_raises_fbmm_error(setup_key, data):
    _, sim, state = setup(setup_key)
    d = copy.deepcopy(state.__getstate__())
    key = data.draw(st.sampled_from(["layout", "controller", "info", "engine"]))
    if key == "layout":
        layout = d["layout"]
        change = data.draw(st.sampled_from(["nq", "nv", "n_points", "n_surfaces", "ctrl_every", "dt", "actuators"]))
        value = data.draw(st.sampled_from([0, -1, 1, 2, 10**6, 1e-3, 0.5, (("avee", 1),), ()]))
        object.__setattr__(layout, change, value)  # a frozen dataclass, as a pickle could bring it
    elif key == "controller":
        blob = d["controller"] or b""
        d["controller"] = data.draw(st.sampled_from([None, b"", blob[: len(blob) // 2], pickle.dumps(object()),
                                                     pickle.dumps(3.0)]))
    else:
        d[key] = data.draw(st.sampled_from([None, "native", "reference", "other", {}, 3]))
    check(lambda: check_stepped(sim, restored(d), 2, run=False), known="controller blob")


# -- the State's setters ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("field", ["q", "v", "sensor_prev", "sensor_acc", "friction_prev", "actuator_force_prev"])
@BOUNDARY
@given(setup_key=st.sampled_from(sorted(SETUPS)), data=st.data())
def test_state_setter_steps_or_raises_fbmm_error(field, setup_key, data):
    _, sim, state = setup(setup_key)
    value = data.draw(near(getattr(state, field)), label=field)

    def go() -> None:
        s = state.copy()
        setattr(s, field, value)
        check_stepped(sim, s, 2, run=False)

    check(go)


# -- public helpers with array arguments --------------------------------------------------------------------------
def rows_of(good_row: np.ndarray, rows: int) -> np.ndarray:
    return np.tile(np.asarray(good_row, dtype=float), (rows, 1))


@BOUNDARY
@given(setup_key=st.sampled_from(["planar", "spatial"]), data=st.data())
def test_reset_steps_or_raises_fbmm_error(setup_key, data):
    scenario, sim, _ = setup(setup_key)
    q0 = data.draw(st.one_of(st.none(), near(scenario.q0)), label="q0")
    v0 = data.draw(st.one_of(st.none(), near(scenario.v0)), label="v0")
    check(lambda: check_stepped(sim, sim.reset(q0, v0), 2, run=False))


@BOUNDARY
@given(setup_key=st.sampled_from(["planar", "spatial"]), rows=st.integers(1, 3), data=st.data())
def test_static_equilibria_returns_finite_rows_or_raises_fbmm_error(setup_key, rows, data):
    robot = setup(setup_key)[0].robot
    qs = data.draw(near(rows_of(robot.q0, rows)), label="qs")
    forces = data.draw(st.one_of(st.none(), near(np.zeros((rows, 3))), near(np.zeros((1, 3)))), label="ee_forces")

    def go() -> None:
        out = robot.static_equilibria(qs, forces)
        given_rows = np.atleast_2d(np.asarray(qs))
        assert given_rows.ndim == 2 and given_rows.shape[1] == robot.nq, f"accepted qs of shape {given_rows.shape}"
        finite("static_equilibria", out, (given_rows.shape[0], robot.nq))

    check(go, known="static_equilibria")


@BOUNDARY
@given(setup_key=st.sampled_from(["planar", "spatial"]), rows=st.integers(1, 3), data=st.data())
def test_frame_positions_returns_finite_rows_or_raises_fbmm_error(setup_key, rows, data):
    robot = setup(setup_key)[0].robot
    nframes = robot.model.nframes
    qs = data.draw(near(rows_of(robot.q0, rows)), label="qs")
    frame = st.one_of(st.sampled_from([0, 1, nframes - 1, nframes, -1, 2**40, robot.ee_frame, "no such frame"]),
                      st.sampled_from([np.int64(1), 1.5, None, True]))
    frames = data.draw(st.lists(frame, max_size=4), label="frames")

    def go() -> None:
        out = robot.frame_positions(qs, frames)
        finite("frame_positions", out, (np.atleast_2d(np.asarray(qs)).shape[0], len(frames), 3))

    check(go, known="frame_positions")


@settings(BOUNDARY, max_examples=examples(20))  # a Python solver per example (static_equilibrium): fewer
@given(setup_key=st.sampled_from(["planar", "spatial"]), data=st.data())
def test_robot_queries_return_finite_or_raise_fbmm_error(setup_key, data):
    robot = setup(setup_key)[0].robot
    query = data.draw(st.sampled_from(["ee_position", "passive_force", "element_values", "potential_energy",
                                       "static_equilibrium"]), label="query")
    q = data.draw(near(robot.q0), label="q")
    v = data.draw(near(np.zeros(robot.nv)), label="v")
    ee_force = data.draw(st.one_of(st.none(), near(np.zeros(3))), label="ee_force")

    def go() -> None:
        if query == "ee_position":
            finite(query, robot.ee_position(q), (3,))
        elif query == "passive_force":
            finite(query, robot.passive_force(q, v), (robot.nv,))
        elif query == "element_values":
            for channels in robot.element_values(q, v).values():
                for name, value in channels.items():
                    assert np.all(np.isfinite(value)), f"{name}: not finite: {value!r}"
        elif query == "potential_energy":
            energy = robot.potential_energy(q)
            assert np.isfinite(energy), f"potential energy not finite: {energy!r}"
        else:
            finite(query, robot.static_equilibrium(q, ee_force=ee_force), (robot.nq,))

    check(go, known="robot queries")


@BOUNDARY
@given(setup_key=st.sampled_from(sorted(SETUPS)), data=st.data())
def test_set_controller_state_steps_or_raises_fbmm_error(setup_key, data):
    _, sim, state = setup(setup_key)
    values = sim.controller_state(state)
    name = data.draw(st.sampled_from(sorted(values) + ["no such state"]), label="name")
    value = data.draw(near(values.get(name, np.zeros(2))), label="value")

    def go() -> None:
        s = state.copy()
        sim.set_controller_state(s, {name: value})
        check_stepped(sim, s, 2, run=False)

    check(go, known="set_controller_state")


def test_the_harness_reports_a_crash_and_a_foreign_exception():
    assert in_child(lambda: os.kill(os.getpid(), signal.SIGKILL)) == ("crash", "the child was killed by SIGKILL")
    assert in_child(lambda: os._exit(3))[0] == "crash"
    outcome, detail = in_child(lambda: int("x"))
    assert outcome == "error" and "ValueError" in detail
    assert in_child(lambda: (_ for _ in ()).throw(fbmm.ParameterError("x", 1, "y")))[0] == "fbmm"
    assert in_child(lambda: None) == ("ok", "")
