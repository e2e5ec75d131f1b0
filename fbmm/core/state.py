"""The explicit state of a run (docs/design.md §8): everything a step reads that an earlier step wrote.

A :class:`State` is the closed loop *between* two steps: before step ``k`` is processed. It holds

* ``k`` (the step index; ``t = k·dt``), ``q``, ``v``;
* the held command (zero-order hold between controller calls): ``tau_cmd`` and the active-actuator commands;
* the sensors' state: the previous accelerometer-point velocities, the filtered accelerations and the
  noise generator (:class:`fbmm.noise.NoiseGenerator`);
* the one-step-latency forces the EE force sensor reads at step ``k``: each surface's friction and the force of
  the actuators at the sensor's frame (the AVEE) applied over step ``k − 1``;
* the memory of the force elements that keep one (``element_memory``: a Maxwell damper's extension, flat in
  element order, :attr:`StateLayout.memory`);
* ``sensed``: whether step ``k``'s sensor update and controller call are already done (a state that
  :meth:`fbmm.Simulator.run` left at its last recorded sample): the next step does not repeat them;
* the controller: this state's own instance (``copy.deepcopy`` of the simulator's, the robot shared) and
  the held ``info`` signals it last returned; ``controller_ready`` says whether it has been reset.

The fields are declared once, in :data:`STATE_FIELDS`: the engine cores, :meth:`State.to_dict`, the pickled form and
the checks of a restored state (:func:`check_core`) all follow from it, and the C++ ``fbmm::State``
(``FBMM_STATE_FIELDS`` in ``engine.hpp``) is held to it by ``tests/test_state_schema.py``. The numbers live in an
engine *core* (:class:`ReferenceCore` for the Python engine, the native engine's ``fbmm._engine.State``), so a state
can move between engines through :meth:`State.to_dict`. :meth:`State.copy` and pickling give snapshots from which
stepping continues bit-identically. A pickled state carries its controller pickled with the robot left out; the
simulator that steps it next supplies its robot (:meth:`fbmm.Simulator.attach`, called by ``step``/``run``).
"""

from __future__ import annotations

import copy
import io
import operator
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError, SimulationError, StateError
from fbmm.noise import NoiseGenerator
from fbmm.robot import QUATERNION_TOLERANCE, Robot  # one tolerance for every configuration fbmm is given
from fbmm.validation import check_array

__all__ = ["State", "StateLayout", "ReferenceCore", "check_core", "Field", "STATE_FIELDS", "memory_layout",
           "initial_memory"]

#: The largest step index a state may hold: t = k·dt stays exact, and k never overflows (the C++ kMaxStepIndex).
MAX_STEP_INDEX = 2**53



@dataclass(frozen=True)
class StateLayout:
    """What a state's arrays look like for one simulator setup (checked when a state is stepped).

    Attributes:
        nq, nv: Configuration and velocity sizes.
        n_points: Accelerometer points (EE first).
        n_surfaces: Contact surfaces.
        actuators: Active actuators ``(name, size)`` in command order.
        dt: Integration step [s].
        ctrl_every: Controller period in steps.
        memory: The force elements with memory ``(name, memory names)`` in element order: each one's slice of
            ``State.element_memory`` follows the one before (:meth:`memory_slices`). Empty for a layout pickled
            before elements had memory.
    """

    nq: int
    nv: int
    n_points: int
    n_surfaces: int
    actuators: tuple[tuple[str, int], ...]
    dt: float
    ctrl_every: int
    memory: tuple[tuple[str, tuple[str, ...]], ...] = ()

    @property
    def n_active(self) -> int:
        """Total number of active-actuator command values."""
        return sum(size for _, size in self.actuators)

    @property
    def n_memory(self) -> int:
        """The size of ``State.element_memory``: every element's memory, in element order."""
        return sum(len(names) for _, names in self.memory)

    def memory_slices(self) -> dict[str, slice]:
        """Each element with memory's slice of ``State.element_memory``, by element name."""
        out, offset = {}, 0
        for name, names in self.memory:
            out[name] = slice(offset, offset + len(names))
            offset += len(names)
        return out


@dataclass(frozen=True)
class Field:
    """One field of a State (:data:`STATE_FIELDS`).

    Attributes:
        name: Its name (in :meth:`State.to_dict`, the cores, the pickle).
        kind: ``index`` (the step index), ``flag``, ``vector``/``points`` (a float array whose shape is fixed when
            the state is made: :attr:`shape`), ``vector3``, ``dynamic`` (a float vector a native controller kernel
            sizes at its reset) or ``generator`` (the noise generator's state, ``NoiseGenerator.get_state()``).
        doc: What it holds.
        shape: Its shape for a layout (the array kinds; ``dynamic``: None).
        optional: May be absent from a state's numbers (then empty or False): fields added after 0.1.
        public: Read and assigned by name on a :class:`State` (the arrays not written by every step).
    """

    name: str
    kind: str
    doc: str
    shape: Callable[[StateLayout], tuple[int, ...]] | None = None
    optional: bool = False
    public: bool = False

    @property
    def is_array(self) -> bool:
        """A float array (``vector``, ``points``, ``vector3`` or ``dynamic``)."""
        return self.kind in ("vector", "points", "vector3", "dynamic")


#: The fields of a State, declared once, in the order of the C++ ``FBMM_STATE_FIELDS`` (engine.hpp).
STATE_FIELDS: tuple[Field, ...] = (
    Field("k", "index", "step index (t = k·dt)"),
    Field("q", "vector", "configuration (nq,)", lambda lay: (lay.nq,)),
    Field("v", "vector", "generalised velocity (nv,)", lambda lay: (lay.nv,)),
    Field("tau_cmd", "vector", "held generalised-force command [N, N·m] (nv,)", lambda lay: (lay.nv,)),
    Field("active_cmd", "vector", "held active-actuator commands [N], flat in actuator order",
          lambda lay: (lay.n_active,)),
    Field("ctrl_ready", "flag", "whether the controller has been reset"),
    Field("sensed", "flag", "whether step k's sensor update and controller call are done", optional=True),
    Field("sensor_prev", "points", "true accelerometer-point velocities of the previous step [m/s], (n_points, 3)",
          lambda lay: (lay.n_points, 3), public=True),
    Field("sensor_acc", "points", "filtered accelerations [m/s²], (n_points, 3)", lambda lay: (lay.n_points, 3),
          public=True),
    Field("sensor_has_prev", "flag", "whether sensor_prev holds a previous step"),
    Field("rng", "generator", "the noise generator (s0, s1, s2, s3, has_spare, spare)"),
    Field("friction_prev", "points", "each surface's friction force applied over the previous step [N], "
          "(n_surfaces, 3)", lambda lay: (lay.n_surfaces, 3), public=True),
    Field("actuator_force_prev", "vector3", "the world force of the actuators at the EE force sensor's frame (the "
          "AVEE) applied over the previous step [N], (3,)", lambda lay: (3,), public=True),
    Field("ctrl", "dynamic", "a native controller kernel's run state", optional=True),
    Field("ctrl_info", "dynamic", "a native controller kernel's held logged signals", optional=True),
    Field("element_memory", "vector", "the memory of the force elements that keep one (a damper's extension, ...), "
          "flat in element order (StateLayout.memory)", lambda lay: (lay.n_memory,), optional=True, public=True),
)
_BY_NAME = {f.name: f for f in STATE_FIELDS}
_ARRAYS = tuple(f.name for f in STATE_FIELDS if f.is_array)
_REQUIRED = tuple(f.name for f in STATE_FIELDS if not f.optional)
#: Fields renamed since an earlier release: a pickled state's old name is read as the new one.
RENAMED = {"avee_prev": "actuator_force_prev"}


def memory_layout(elements: Sequence[Any]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """:attr:`StateLayout.memory` of these elements: ``(name, memory names)`` of each one with memory."""
    out = []
    for el in elements:
        names = tuple(str(n) for n in el.memory_names())
        if names:
            initial = np.asarray(el.initial_memory(), dtype=float)
            if initial.shape != (len(names),) or not np.isfinite(initial).all():
                raise ParameterError(f"{el.name}.initial_memory()", initial, f"{len(names)} finite numbers, one per "
                                     f"name of its memory {list(names)}")
            out.append((el.name, names))
    return tuple(out)


def initial_memory(elements: Sequence[Any]) -> np.ndarray:
    """``State.element_memory`` of a fresh state: each element's :meth:`~fbmm.ForceElement.initial_memory`."""
    parts = [np.asarray(el.initial_memory(), dtype=float) for el in elements if el.memory_size > 0]
    return np.concatenate(parts) if parts else np.zeros(0)


def upgrade(d: dict[str, Any]) -> dict[str, Any]:
    """A state's numbers with fields of earlier releases under their current names (:data:`RENAMED`)."""
    if not isinstance(d, dict) or not any(old in d for old in RENAMED):
        return d
    return {RENAMED.get(key, key): value for key, value in d.items()}


def numbers_of(core: Any) -> dict[str, Any]:
    """Every field of an engine core, engine-neutral copies (:meth:`State.to_dict`)."""
    out: dict[str, Any] = {}
    for f in STATE_FIELDS:
        value = getattr(core, f.name)
        if f.kind == "index":
            out[f.name] = int(value)
        elif f.kind == "flag":
            out[f.name] = bool(value)
        elif f.kind == "generator":
            out[f.name] = tuple(value.get_state() if isinstance(value, NoiseGenerator) else value)
        else:
            out[f.name] = np.array(value, dtype=float)
    return out


def load_numbers(core: Any, d: dict[str, Any]) -> None:
    """Overwrite every field of an engine core from :func:`numbers_of` output (optional fields may be absent)."""
    for f in STATE_FIELDS:
        if f.optional and f.name not in d:
            value: Any = False if f.kind == "flag" else np.zeros(0)
        else:
            value = d[f.name]
        if f.kind == "index":
            setattr(core, f.name, int(value))
        elif f.kind == "flag":
            setattr(core, f.name, bool(value))
        elif f.kind == "generator":
            s0, s1, s2, s3, has_spare, spare = value
            words = (int(s0), int(s1), int(s2), int(s3), bool(has_spare), float(spare))
            current = getattr(core, f.name)
            if isinstance(current, NoiseGenerator):
                current.set_state(words)
            else:
                setattr(core, f.name, words)
        else:
            setattr(core, f.name, np.array(value, dtype=float))


class ReferenceCore:
    """The numbers of a :class:`State` for the reference (Python) engine: one attribute per :data:`STATE_FIELDS`."""

    # STATE_FIELDS's names, annotated for type checkers (tests/test_state_schema.py holds them equal to it)
    k: int
    q: np.ndarray
    v: np.ndarray
    tau_cmd: np.ndarray
    active_cmd: np.ndarray
    ctrl_ready: bool
    sensed: bool
    sensor_prev: np.ndarray
    sensor_acc: np.ndarray
    sensor_has_prev: bool
    rng: NoiseGenerator
    friction_prev: np.ndarray
    actuator_force_prev: np.ndarray
    ctrl: np.ndarray
    ctrl_info: np.ndarray
    element_memory: np.ndarray

    def __init__(self, layout: StateLayout, q: np.ndarray, v: np.ndarray, seed: int) -> None:
        for f in STATE_FIELDS:
            if f.kind == "index":
                setattr(self, f.name, 0)
            elif f.kind == "flag":
                setattr(self, f.name, False)
            elif f.kind == "generator":
                setattr(self, f.name, NoiseGenerator(seed))
            else:
                setattr(self, f.name, np.zeros(f.shape(layout) if f.shape is not None else 0))
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.stepped_by: int | None = None  # the thread stepping this state (not a number of the state)

    @property
    def q_view(self) -> np.ndarray:
        """``q`` read-only (the reference engine replaces ``q`` at every step: a view of the current array)."""
        return _readonly(self.q)

    @property
    def v_view(self) -> np.ndarray:
        """``v`` read-only (as :attr:`q_view`)."""
        return _readonly(self.v)

    def to_dict(self) -> dict[str, Any]:
        """Engine-neutral copy of every field (plain numbers and arrays)."""
        return numbers_of(self)

    def load_dict(self, d: dict[str, Any]) -> None:
        """Overwrite every field from :meth:`to_dict` output."""
        load_numbers(self, d)

    def copy(self) -> ReferenceCore:
        """An independent copy."""
        out = copy.copy(self)
        out.stepped_by = None
        out.rng = NoiseGenerator(0)
        out.load_dict(self.to_dict())
        return out


def check_core(d: dict[str, Any], layout: StateLayout, model: pin.Model | None = None) -> None:
    """Check a state's numbers (:meth:`State.to_dict` form) against ``layout``: every key, type, shape and value.

    This is what a State restored from bytes (a pickle, a dict) must pass before an engine reads it; the native
    engine checks the sizes again in C++ each time it is given a state (``Engine::check_fits``), so a write
    through ``state.core`` cannot reach its memory either.

    Raises:
        StateError: a missing key, a value of the wrong type, dtype or shape, a non-finite number, a negative
            step index, a non-unit quaternion (with ``model``), or a noise generator with all-zero words.
    """
    if not isinstance(d, dict):
        raise StateError(f"a state's numbers are a dict (State.to_dict), not {type(d).__name__}")
    missing = [key for key in _REQUIRED if key not in d]
    if missing:
        raise StateError(f"the state's numbers lack {missing}; valid: the keys of State.to_dict()")
    k = d["k"]
    if isinstance(k, bool | np.bool_) or not isinstance(k, int | np.integer) or not 0 <= k <= MAX_STEP_INDEX:
        raise StateError(f"state.k = {k!r} is invalid; valid: an integer step index in [0, 2**53]")
    shapes = {f.name: f.shape(layout) if f.shape is not None else (None,) for f in STATE_FIELDS if f.is_array}
    for name, shape in shapes.items():
        if name not in d:
            continue  # ctrl, ctrl_info: optional (empty)
        arr = _real_array(name, d[name])
        if arr.ndim != len(shape) or any(n is not None and m != n for m, n in zip(arr.shape, shape, strict=True)):
            want = "(n,)" if shape == (None,) else str(shape)
            raise StateError(f"state.{name} has shape {arr.shape}; this simulator's states have shape {want}")
        if not np.isfinite(arr).all():
            raise StateError(f"state.{name} is not finite")
    for name in (f.name for f in STATE_FIELDS if f.kind == "flag"):
        if name in d and not isinstance(d[name], bool | np.bool_):
            raise StateError(f"state.{name} = {d[name]!r} is invalid; valid: True or False")
    rng = d["rng"]
    ok = isinstance(rng, tuple | list) and len(rng) == 6 and all(
        not isinstance(w, bool | np.bool_) and isinstance(w, int | np.integer) and 0 <= w < 2**64 for w in rng[:4]) \
        and isinstance(rng[4], bool | np.bool_) and isinstance(rng[5], float | int | np.floating) \
        and np.isfinite(rng[5])
    if not ok:
        raise StateError("state.rng is invalid; valid: (s0, s1, s2, s3, has_spare, spare), four integers in "
                         "[0, 2**64), a bool and a finite float (NoiseGenerator.get_state())")
    if not any(rng[:4]):
        raise StateError("state.rng has all four generator words zero (xoshiro256++ would return zeros forever); "
                         "valid: a state from Simulator.reset or State.to_dict")
    if model is not None and not pin.isNormalized(model, np.asarray(d["q"], dtype=float), QUATERNION_TOLERANCE):
        raise StateError(f"state.q holds a quaternion that is not of unit norm (within {QUATERNION_TOLERANCE:g}); "
                         "valid: unit quaternions, as Simulator.reset requires")


def _real_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float array, refusing what a float conversion would truncate or reinterpret."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise StateError(f"state.{name} is not an array of numbers") from None
    if arr.dtype.kind not in "fiu":
        raise StateError(f"state.{name} has dtype {arr.dtype}; valid: real numbers (float64)")
    return arr.astype(float, copy=False)


class State:
    """A run's complete state before step ``k`` (see the module docstring). Made by :meth:`fbmm.Simulator.reset`.

    ``t`` [s], ``q`` (nq,) and ``v`` (nv,) read as a float and arrays; ``q`` and ``v`` may also be assigned
    (a copy is taken; the shape, finiteness and, for ``q``, unit quaternions are checked: a non-unit quaternion is
    refused, as :meth:`fbmm.Simulator.reset` refuses it). Everything else is readable by name (:meth:`to_dict`).
    A State has no other attributes (assigning one, e.g. ``state.tau_cmd = ...``, is an ``AttributeError``).

    Threads: a State is stepped by one thread at a time; a second thread stepping it meanwhile gets a
    :class:`fbmm.errors.ConcurrentUseError` (use :meth:`copy` for another thread).
    """

    if TYPE_CHECKING:  # the public fields of STATE_FIELDS, properties made from it below (_public_field)
        sensor_prev = sensor_acc = friction_prev = actuator_force_prev = element_memory = property(
            lambda self: np.zeros(0), lambda self, value: None)

    __slots__ = ("_core", "_robot", "layout", "_controller", "_controller_blob", "info", "engine", "_attached",
                 "__weakref__")

    def __init__(self, core: Any, layout: StateLayout, controller: Any = None, info: dict[str, Any] | None = None,
                 engine: str = "reference", robot: Any = None) -> None:
        self._core = core
        self._robot = robot
        self.layout = layout
        self._controller = controller
        self._controller_blob: bytes | None = None
        self.info: dict[str, Any] = dict(info or {})
        self.engine = engine
        self._attached: Any = None  # the Simulator that last attached this state (its fast path: Simulator.step)

    # -- the fields -------------------------------------------------------------------------------------
    @property
    def k(self) -> int:
        """Step index."""
        return int(self._core.k)

    @property
    def t(self) -> float:
        """Time [s] (``k·dt``)."""
        return self._core.k * self.layout.dt

    def _set_q(self, value: Any) -> None:
        q = _checked("q", value, (self.layout.nq,))
        if self._robot is not None and not pin.isNormalized(self._robot.model, q, QUATERNION_TOLERANCE):
            raise ParameterError("state.q", value, f"a configuration whose quaternions have unit norm (within "
                                 f"{QUATERNION_TOLERANCE:g}), as Simulator.reset requires (normalise it first)")
        self._core.q = q

    def _set_v(self, value: Any) -> None:
        self._core.v = _checked("v", value, (self.layout.nv,))

    # The getters are operator.attrgetter (no Python frame: a Python loop reads them at every step).
    q = property(operator.attrgetter("_core.q_view"), _set_q, doc="""Configuration (nq,), a read-only view of the
        state's own memory.

        With the native engine the view is made once and follows the state as it is stepped (as MuJoCo's
        ``MjData.qpos`` does): copy it (``state.q.copy()``) to keep a value. Assigning ``state.q = ...`` copies
        (the shape, finiteness and unit quaternions checked).""")
    v = property(operator.attrgetter("_core.v_view"), _set_v, doc="""Generalised velocity (nv,), a read-only view
        of the state's own memory (as :attr:`q`).""")

    @property
    def sensed(self) -> bool:
        """Whether step ``k``'s sensor update and controller call are already done (after :meth:`Simulator.run`)."""
        return bool(self._core.sensed)

    @property
    def controller(self) -> Any:
        """The controller instance of this state (None: a passive run).

        When the native engine runs the controller as a native kernel (the built-in controllers, by default), this
        is the state's copy of the Python object and is not stepped: its ``state()`` and filters keep their values
        from before the run. The run's controller states are ``sim.controller_state(state)``
        (:meth:`Simulator.controller_state`), which reads them wherever they live.
        """
        if self._controller_blob is not None:
            raise SimulationError("this state was unpickled: its controller is restored when a Simulator steps it "
                                  "(or call sim.attach(state))")
        return self._controller

    @property
    def controller_ready(self) -> bool:
        """Whether the controller has been reset (its first call happened)."""
        return bool(self._core.ctrl_ready)

    @property
    def core(self) -> Any:
        """The engine's core object (advanced use: the engines read and write it)."""
        return self._core

    def to_dict(self) -> dict[str, Any]:
        """Every number of the state, engine-neutral copies.

        One key per field of :data:`STATE_FIELDS`: ``k``, ``q``, ``v``, ``tau_cmd``, ``active_cmd``,
        ``ctrl_ready``, ``sensed``, the sensor states ``sensor_prev``, ``sensor_acc``, ``sensor_has_prev``, the
        noise generator ``rng``, the latency forces ``friction_prev``, ``actuator_force_prev``, a native
        kernel's ``ctrl``, ``ctrl_info``, and the force elements' ``element_memory``.
        """
        return self._core.to_dict()

    def memory(self) -> dict[str, dict[str, float]]:
        """The memory of each force element that keeps one, by element name and memory name (copies)."""
        flat = np.asarray(self._core.element_memory)
        out = {}
        for (name, names), part in zip(self.layout.memory, self.layout.memory_slices().values(), strict=True):
            out[name] = {key: float(x) for key, x in zip(names, flat[part], strict=True)}
        return out

    def active_command(self) -> dict[str, np.ndarray]:
        """The held active-actuator commands by name [N]."""
        out, i = {}, 0
        flat = np.asarray(self._core.active_cmd)
        for name, size in self.layout.actuators:
            out[name] = flat[i:i + size].copy()
            i += size
        return out

    # -- snapshots ----------------------------------------------------------------------------------------
    def copy(self) -> State:
        """An independent snapshot: stepping it continues exactly like stepping this state."""
        out = State(self._core.copy(), self.layout, None, copy.deepcopy(self.info), self.engine, self._robot)
        if self._controller_blob is not None:
            out._controller_blob = self._controller_blob
        elif self._controller is not None:
            out._controller = _copy_controller(self._controller, self._robot)
        return out

    def __copy__(self) -> State:
        return self.copy()

    def __deepcopy__(self, memo: dict[int, Any]) -> State:
        return self.copy()

    def __getstate__(self) -> dict[str, Any]:
        blob = self._controller_blob
        if blob is None and self._controller is not None:
            blob = _dump_controller(self._controller, self._robot)
        return {"core": self._core.to_dict(), "layout": self.layout, "controller": blob, "info": self.info,
                "engine": self.engine}

    def __setstate__(self, d: dict[str, Any]) -> None:
        if not isinstance(d, dict) or not {"core", "layout", "controller", "info", "engine"} <= set(d) \
                or not isinstance(d["layout"], StateLayout) or not isinstance(d["core"], dict):
            raise StateError("not a pickled fbmm.State (its keys are core, layout, controller, info, engine)")
        self.layout = d["layout"]
        self.engine = d["engine"]
        self.info = d["info"]
        self._controller = None
        self._robot = None
        self._controller_blob = d["controller"]
        self._core = _PendingCore(upgrade(d["core"]))
        self._attached = None

    def __repr__(self) -> str:
        return f"State(k={self.k}, t={self.t:g} s, engine={self.engine!r})"


def _public_field(f: Field) -> property:
    """A :class:`State` property of a public array field: a read-only view, assigned by copying (shape checked)."""
    def get(state: State) -> np.ndarray:
        return _readonly(getattr(state._core, f.name))

    def put(state: State, value: Any) -> None:
        assert f.shape is not None
        setattr(state._core, f.name, _checked(f.name, value, f.shape(state.layout)))

    return property(get, put, doc=f"{f.doc[0].upper()}{f.doc[1:]}; a read-only view (assigning copies).")


for _field in STATE_FIELDS:
    if _field.public:
        setattr(State, _field.name, _public_field(_field))
del _field


class _PendingCore:
    """An unpickled core's numbers, turned into an engine core by :meth:`fbmm.Simulator.attach`."""

    def __init__(self, d: dict[str, Any]) -> None:
        # the numbers are checked against a layout when a simulator attaches the state (check_core)
        self.d = d
        self.k = d.get("k")
        self.ctrl_ready = d.get("ctrl_ready", False)
        self.sensed = d.get("sensed", False)
        for name in _ARRAYS:
            setattr(self, name, d.get(name, np.zeros(0)))

    def to_dict(self) -> dict[str, Any]:
        out = dict(self.d)
        for name in _ARRAYS:
            if name in self.d or name in ("ctrl", "ctrl_info"):
                out[name] = getattr(self, name)
        out["k"] = self.k
        out["sensed"] = self.sensed
        return out

    @property
    def q_view(self) -> np.ndarray:
        return _readonly(np.asarray(getattr(self, "q")))  # noqa: B009 - set from _ARRAYS

    @property
    def v_view(self) -> np.ndarray:
        return _readonly(np.asarray(getattr(self, "v")))  # noqa: B009 - set from _ARRAYS

    def copy(self) -> _PendingCore:
        return _PendingCore(copy.deepcopy(self.to_dict()))


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = np.asarray(arr).view()
    view.flags.writeable = False
    return view


def _checked(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    valid = f"finite real numbers of shape {shape}"
    if np.asarray(value).dtype.kind not in "fiu":  # complex, strings, objects: no truncation or parsing
        raise ParameterError(f"state.{name}", value, valid)
    return check_array(f"state.{name}", value, valid, shape=shape)


def _robot_of(controller: Any) -> Any:
    """The robot a (reset) controller refers to, found by type among its attributes (None if none)."""
    seen: set[int] = set()
    stack = [controller]
    while stack:
        x = stack.pop()
        if id(x) in seen or isinstance(x, np.ndarray | str | bytes | int | float):
            continue
        seen.add(id(x))
        if isinstance(x, Robot):
            return x
        if isinstance(x, dict):
            stack.extend(x.values())
        elif isinstance(x, list | tuple):
            stack.extend(x)
        elif hasattr(x, "__dict__") and not isinstance(x, type):
            stack.extend(vars(x).values())
    return None


def _copy_controller(controller: Any, robot: Any = None) -> Any:
    """A deep copy of ``controller`` that shares the robot (the model is immutable during a run)."""
    robot = robot if robot is not None else _robot_of(controller)
    memo = {} if robot is None else {id(robot): robot}
    return copy.deepcopy(controller, memo)


def _dump_controller(controller: Any, robot: Any = None) -> bytes:
    """Pickle ``controller`` with its robot left out (a persistent reference)."""
    robot = robot if robot is not None else _robot_of(controller)
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.persistent_id = lambda obj: "fbmm.robot" if (robot is not None and obj is robot) else None  # type: ignore[method-assign]
    pickler.dump(controller)
    return buf.getvalue()


def _load_controller(blob: bytes, robot: Any) -> Any:
    """Inverse of :func:`_dump_controller`, with ``robot`` put back."""
    unpickler = pickle.Unpickler(io.BytesIO(blob))

    def persistent_load(pid: Any) -> Any:
        if pid != "fbmm.robot":
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")
        return robot

    unpickler.persistent_load = persistent_load  # type: ignore[method-assign]
    return unpickler.load()
