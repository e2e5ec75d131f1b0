"""The explicit state of a run (docs/design.md §8): everything a step reads that an earlier step wrote.

A :class:`State` is the closed loop *between* two steps: before step ``k`` is processed. It holds

* ``k`` (the step index; ``t = k·dt``), ``q``, ``v``;
* the held command (zero-order hold between controller calls): ``tau_cmd`` and the active-actuator commands;
* the sensors' state: the previous accelerometer-point velocities, the filtered accelerations and the
  noise generator (:class:`fbmm.noise.NoiseGenerator`);
* the one-step-latency forces the EE force sensor reads at step ``k``: each surface's friction and the AVEE
  force applied over step ``k − 1``;
* ``sensed``: whether step ``k``'s sensor update and controller call are already done (a state that
  :meth:`fbmm.Simulator.run` left at its last recorded sample): the next step does not repeat them;
* the controller: this state's own instance (``copy.deepcopy`` of the simulator's, the robot shared) and
  the held ``info`` signals it last returned; ``controller_ready`` says whether it has been reset.

The numbers live in an engine *core* (:class:`ReferenceCore` for the Python engine, the native engine's
``fbmm._engine.State``), both with the same fields, so a state can move between engines through
:meth:`State.to_dict`. :meth:`State.copy` and pickling give snapshots from which stepping continues
bit-identically. A pickled state carries its controller pickled with the robot left out; the simulator that
steps it next supplies its robot (:meth:`fbmm.Simulator.attach`, called by ``step``/``run``).
"""

from __future__ import annotations

import copy
import io
import operator
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError, SimulationError, StateError
from fbmm.noise import NoiseGenerator
from fbmm.robot import Robot
from fbmm.validation import check_array

__all__ = ["State", "StateLayout", "ReferenceCore", "check_core"]

#: How far from 1 a quaternion's norm may be in a state's ``q`` (as :meth:`fbmm.Simulator.reset` requires).
QUATERNION_TOLERANCE = 1e-6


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
    """

    nq: int
    nv: int
    n_points: int
    n_surfaces: int
    actuators: tuple[tuple[str, int], ...]
    dt: float
    ctrl_every: int

    @property
    def n_active(self) -> int:
        """Total number of active-actuator command values."""
        return sum(size for _, size in self.actuators)


class ReferenceCore:
    """The numbers of a :class:`State` for the reference (Python) engine; the native core has the same fields."""

    def __init__(self, layout: StateLayout, q: np.ndarray, v: np.ndarray, seed: int) -> None:
        self.k = 0
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.tau_cmd = np.zeros(layout.nv)
        self.active_cmd = np.zeros(layout.n_active)
        self.ctrl_ready = False
        self.sensor_prev = np.zeros((layout.n_points, 3))
        self.sensor_has_prev = False
        self.sensor_acc = np.zeros((layout.n_points, 3))
        self.rng = NoiseGenerator(seed)
        self.friction_prev = np.zeros((layout.n_surfaces, 3))
        self.avee_prev = np.zeros(3)
        self.sensed = False
        # a native controller kernel's run state and held signals (empty: the controller runs in Python)
        self.ctrl = np.zeros(0)
        self.ctrl_info = np.zeros(0)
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
        return {"k": int(self.k), "q": self.q.copy(), "v": self.v.copy(), "tau_cmd": self.tau_cmd.copy(),
                "active_cmd": self.active_cmd.copy(), "ctrl_ready": bool(self.ctrl_ready),
                "sensor_prev": self.sensor_prev.copy(), "sensor_has_prev": bool(self.sensor_has_prev),
                "sensor_acc": self.sensor_acc.copy(), "rng": tuple(self.rng.get_state()),
                "friction_prev": self.friction_prev.copy(), "avee_prev": self.avee_prev.copy(),
                "sensed": bool(self.sensed), "ctrl": self.ctrl.copy(), "ctrl_info": self.ctrl_info.copy()}

    def load_dict(self, d: dict[str, Any]) -> None:
        """Overwrite every field from :meth:`to_dict` output."""
        self.k = int(d["k"])
        for name in ("q", "v", "tau_cmd", "active_cmd", "sensor_prev", "sensor_acc", "friction_prev", "avee_prev"):
            setattr(self, name, np.array(d[name], dtype=float))
        self.ctrl = np.array(d.get("ctrl", ()), dtype=float)
        self.ctrl_info = np.array(d.get("ctrl_info", ()), dtype=float)
        self.ctrl_ready = bool(d["ctrl_ready"])
        self.sensor_has_prev = bool(d["sensor_has_prev"])
        self.sensed = bool(d.get("sensed", False))
        self.rng.set_state(tuple(d["rng"]))  # type: ignore[arg-type]

    def copy(self) -> ReferenceCore:
        """An independent copy."""
        out = copy.copy(self)
        out.stepped_by = None
        out.load_dict(self.to_dict())
        out.rng = NoiseGenerator(0)
        out.rng.set_state(self.rng.get_state())
        return out


_ARRAYS = ("q", "v", "tau_cmd", "active_cmd", "sensor_prev", "sensor_acc", "friction_prev", "avee_prev", "ctrl",
           "ctrl_info")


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
    if isinstance(k, bool | np.bool_) or not isinstance(k, int | np.integer) or k < 0:
        raise StateError(f"state.k = {k!r} is invalid; valid: an integer step index >= 0")
    shapes = {"q": (layout.nq,), "v": (layout.nv,), "tau_cmd": (layout.nv,), "active_cmd": (layout.n_active,),
              "sensor_prev": (layout.n_points, 3), "sensor_acc": (layout.n_points, 3),
              "friction_prev": (layout.n_surfaces, 3), "avee_prev": (3,), "ctrl": (None,), "ctrl_info": (None,)}
    for name, shape in shapes.items():
        if name not in d:
            continue  # ctrl, ctrl_info: optional (empty)
        arr = _real_array(name, d[name])
        if arr.ndim != len(shape) or any(n is not None and m != n for m, n in zip(arr.shape, shape, strict=True)):
            want = "(n,)" if shape == (None,) else str(shape)
            raise StateError(f"state.{name} has shape {arr.shape}; this simulator's states have shape {want}")
        if not np.isfinite(arr).all():
            raise StateError(f"state.{name} is not finite")
    for name in ("ctrl_ready", "sensor_has_prev", "sensed"):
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


_REQUIRED = ("k", "q", "v", "tau_cmd", "active_cmd", "ctrl_ready", "sensor_prev", "sensor_has_prev", "sensor_acc",
             "rng", "friction_prev", "avee_prev")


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
    def sensor_prev(self) -> np.ndarray:
        """True accelerometer-point velocities of the previous step [m/s], (n_points, 3), read-only view."""
        return _readonly(self._core.sensor_prev)

    @sensor_prev.setter
    def sensor_prev(self, value: Any) -> None:
        self._core.sensor_prev = _checked("sensor_prev", value, (self.layout.n_points, 3))

    @property
    def sensor_acc(self) -> np.ndarray:
        """Filtered accelerations [m/s²], (n_points, 3), read-only view."""
        return _readonly(self._core.sensor_acc)

    @sensor_acc.setter
    def sensor_acc(self, value: Any) -> None:
        self._core.sensor_acc = _checked("sensor_acc", value, (self.layout.n_points, 3))

    @property
    def friction_prev(self) -> np.ndarray:
        """Each surface's friction force applied over the previous step [N], (n_surfaces, 3), read-only view."""
        return _readonly(self._core.friction_prev)

    @friction_prev.setter
    def friction_prev(self, value: Any) -> None:
        self._core.friction_prev = _checked("friction_prev", value, (self.layout.n_surfaces, 3))

    @property
    def avee_prev(self) -> np.ndarray:
        """The AVEE force applied over the previous step [N], (3,), read-only view."""
        return _readonly(self._core.avee_prev)

    @avee_prev.setter
    def avee_prev(self, value: Any) -> None:
        self._core.avee_prev = _checked("avee_prev", value, (3,))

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

        Keys: ``k``, ``q``, ``v``, ``tau_cmd``, ``active_cmd``, ``ctrl_ready``, ``sensed``, the sensor states
        ``sensor_prev``, ``sensor_has_prev``, ``sensor_acc``, the noise generator ``rng`` and the latency forces
        ``friction_prev``, ``avee_prev``.
        """
        return self._core.to_dict()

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
        self._core = _PendingCore(d["core"])
        self._attached = None

    def __repr__(self) -> str:
        return f"State(k={self.k}, t={self.t:g} s, engine={self.engine!r})"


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
