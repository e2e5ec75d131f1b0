"""The simulator: a steppable closed loop with an explicit state (docs/design.md §4 and §8).

``sim = Simulator(robot, surfaces, controller, sensors, dt, control_period)`` holds the setup of a run and
nothing that changes during one; ``state = sim.reset(q0, v0)`` makes a :class:`fbmm.State`;
``sim.step(state, n)`` advances it ``n`` steps in place; ``sim.run(state, duration)`` advances it and records
a :class:`fbmm.Result`. :func:`simulate` is ``reset`` + ``run`` (the 0.1 call, unchanged).

Two engines step states with the same physics: ``"reference"`` (:mod:`fbmm.core.reference`, plain Python, the
readable specification and the oracle) and ``"native"`` (the C++ core on Pinocchio). The step itself is
described in :mod:`fbmm.core.reference`.
"""

from __future__ import annotations

import copy
import inspect
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.controller import Controller
from fbmm.core.compiled import NativeEngine, divergence_error
from fbmm.core.recorder import Recorder, record_rows
from fbmm.core.reference import ReferenceEngine
from fbmm.core.setup import Setup, describe_controller, short_repr
from fbmm.core.state import (
    State,
    StateLayout,
    _copy_controller,
    _load_controller,
    _PendingCore,
    check_core,
    memory_layout,
)
from fbmm.errors import (
    ConcurrentUseError,
    ControllerError,
    ParameterError,
    SimulationDiverged,
    SimulationError,
    StateError,
)
from fbmm.forces import Actuator, PlaneContact, PointActuator
from fbmm.result import Result
from fbmm.robot import Robot, symmetric
from fbmm.sensors import Sensors
from fbmm.validation import DT_MAX, check_control_period, check_dt, check_positive
from fbmm.version import __version__

__all__ = ["Simulator", "Setup", "simulate", "stability_estimate", "StabilityWarning", "ENGINES",
           "MAX_STEPS", "MAX_RECORDS", "MAX_SPEED"]

#: Largest number of integration steps of one run, and of recorded samples (memory bound, ~1 GB of logs).
MAX_STEPS = 100_000_000
MAX_RECORDS = 2_000_000
#: Default divergence bound on the speed of a joint frame's origin or the EE [m/s] (``max_speed``).
MAX_SPEED = 50.0
#: The engines a :class:`Simulator` can step with.
ENGINES = ("native", "reference")

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class StabilityWarning(UserWarning):
    """``dt`` is above the explicit-stability estimate of a stiff element (:func:`stability_estimate`)."""


def _run_actuators(robot: Robot, own: list[PlaneContact], given: Any, controller: Any) -> dict[str, Actuator]:
    """The run's active actuators by name, bound to the robot.

    Copies of the robot's, of ``given`` and of those the controller declares (``controller.actuators(robot,
    surfaces)``, :class:`~fbmm.controller.ActuatedController`); an actuator gated on a surface is gated on the
    simulator's copy of the surface of that name.
    """
    if given is None:
        given = ()
    if isinstance(given, Actuator) or not isinstance(given, Sequence) or isinstance(given, str) \
            or not all(isinstance(a, Actuator) for a in given):
        raise _bad("actuators", given, "a sequence of fbmm.Actuator (e.g. fbmm.PointActuator)")
    out: dict[str, Actuator] = {name: copy.deepcopy(act) for name, act in robot.actuators.items()}
    declared = getattr(controller, "actuators", None)
    extra = list(given)
    if callable(declared):
        wanted = declared(robot, list(own))
        if not isinstance(wanted, Sequence) or not all(isinstance(a, Actuator) for a in wanted):
            raise ControllerError(describe_controller(controller), f"declared actuators {short_repr(wanted)}",
                                  "a sequence of fbmm.Actuator from actuators(robot, surfaces)")
        given_names = {a.name for a in extra}
        extra += [a for a in wanted if a.name not in given_names]  # one given by name takes precedence
    by_name = {srf.name: srf for srf in own}
    for act in extra:
        if act.name in out:
            raise ParameterError("actuators", act.name, f"actuators with names other than the robot's {sorted(out)} "
                                 "and each other's")
        gate = getattr(act, "gate", None)
        memo: dict[int, Any] = {}
        if gate is not None:
            if gate.name not in by_name:
                raise ParameterError("actuators", act.name, f"an actuator gated on one of this run's surfaces "
                                     f"{sorted(by_name)} (it is gated on {gate.name!r})")
            memo[id(gate)] = by_name[gate.name]  # the copy is gated on the simulator's own surface
        mine = copy.deepcopy(act, memo)
        mine.bind(robot)
        out[mine.name] = mine
    return out


def _sensed(robot: Robot, actuators: dict[str, Actuator]) -> list[PointActuator]:
    """The actuators whose force the EE force sensor reads.

    A :class:`~fbmm.forces.PointActuator` at the EE frame alone, gated on a surface, acts between the sensor and the
    surface, where the contact's force acts.
    """
    return [act for act in actuators.values() if isinstance(act, PointActuator) and act.gate is not None
            and list(act.frames) == [robot.ee_frame]]


def _bad(name: str, value: Any, valid: str) -> ParameterError:
    """A :class:`ParameterError` for an argument of the wrong type, quoting it by :func:`short_repr`."""
    return ParameterError(name, value, valid, f"parameter {name!r} = {short_repr(value)} is invalid; valid: {valid}")


def _check_controller(controller: Any) -> None:
    """The protocol: ``reset(robot, measurement)`` and a call ``(t, measurement) -> Command``."""
    missing = [what for what, ok in (("reset(robot, measurement)", callable(getattr(controller, "reset", None))),
                                     ("__call__(t, measurement)", callable(controller))) if not ok]
    if missing:
        hint = " (a plain function: wrap it in a class with a reset method)" if inspect.isfunction(controller) else ""
        raise ControllerError(describe_controller(controller), f"lacks {' and '.join(missing)}{hint}",
                              "an object with reset(robot, measurement) and __call__(t, measurement) -> fbmm.Command "
                              "(fbmm.Controller)")


class Simulator:
    """The setup of closed-loop runs of ``robot``; states are made by :meth:`reset` and stepped by :meth:`step`.

    Args:
        robot: The robot (its force elements and actuators are applied; the simulator uses its own copies).
        surfaces: Contact surfaces (:class:`~fbmm.forces.PlaneContact`, any number; copied).
        controller: An object following :class:`~fbmm.controller.Controller`, or None (passive robot). It is
            a template: every state steps its own copy.
        sensors: The sensor configuration (default: noise-free, 50 Hz accelerometer filter).
        dt: Integration step [s], in [1e-06, 0.1] (:data:`fbmm.validation.DT_MIN`, ``DT_MAX``).
        control_period: Controller period [s], a whole multiple of ``dt`` (default ``dt``).
        engine: ``"native"`` (the C++ core, :mod:`fbmm.core.compiled`; Python force elements and controllers are
            called back from it) or ``"reference"`` (plain Python, :mod:`fbmm.core.reference`: the readable
            specification and the oracle). Both give the same results to rounding.
        actuators: Active actuators of this run beside the robot's (copied; distinct names). One gated on a
            surface acts on the simulator's copy of the surface of that name. The controller may declare more
            (``controller.actuators(robot, surfaces)``, e.g. :class:`controllers.AVEE` its actuator at the EE);
            one given here takes precedence over a declared one of its name. The EE force sensor reads a
            :class:`~fbmm.forces.PointActuator` at the EE frame gated on a surface (it acts where the contact does).
        max_penetration: A penetration deeper than this [m] is a divergence.
        max_kinetic_energy: A kinetic energy above this [J] is a divergence (the default is ~60× the energy of
            the 35 kg spatial robot moving at 10 m/s).
        max_speed: A joint frame's origin or the EE moving faster than this [m/s] is a divergence: no point of a
            mobile manipulator moves at 50 m/s (180 km/h), but an element far too stiff for ``dt`` can throw one
            there with its kinetic energy still below ``max_kinetic_energy``.
        meta: Extra metadata for every result (the scenario, ...).
        native_controller: With the native engine, run a built-in controller's native kernel (``False``: call
            it back in Python, e.g. to compare the two).

    Raises:
        ParameterError: a bad argument (named).
    """

    def __init__(self, robot: Robot, surfaces: PlaneContact | Sequence[PlaneContact] | None = (),
                 controller: Controller | None = None, sensors: Sensors | None = None, dt: float = 1e-3,
                 control_period: float | None = None, *, engine: str = "native",
                 actuators: Sequence[Actuator] = (), max_penetration: float = 0.1,
                 max_kinetic_energy: float = 1e5, max_speed: float = MAX_SPEED,
                 meta: dict[str, Any] | None = None, native_controller: bool = True) -> None:
        if not isinstance(robot, Robot):
            raise ParameterError("robot", robot, "a fbmm.Robot (fbmm.load_robot or fbmm.mount)")
        if engine not in ENGINES:
            raise ParameterError("engine", engine, f"one of {list(ENGINES)}")
        dt = check_dt(dt)
        ctrl_every = 1 if control_period is None else check_control_period(control_period, dt, MAX_STEPS)
        max_penetration = check_positive("max_penetration", max_penetration, "m")
        max_kinetic_energy = check_positive("max_kinetic_energy", max_kinetic_energy, "J")
        max_speed = check_positive("max_speed", max_speed, "m/s")
        if controller is not None:
            _check_controller(controller)
        given = _surfaces(surfaces)
        names = [srf.name for srf in given]
        if len(set(names)) != len(names):
            raise ParameterError("surface", names, "surfaces with distinct names (each names its result channels)")
        own = [copy.deepcopy(srf) for srf in given]
        for srf in own:
            srf.bind(robot)
        passive = [copy.deepcopy(el) for el in robot.force_elements]
        run_actuators = _run_actuators(robot, own, actuators, controller)
        accel_ids = [robot.ee_frame_id] + [robot.frame_id(f) for f in robot.suspension_frames]
        mask = np.zeros(robot.nv)
        mask[robot.actuated] = 1.0
        sensors = sensors or Sensors()
        if not isinstance(sensors, Sensors):
            raise ParameterError("sensors", sensors, "a fbmm.Sensors")
        layout = StateLayout(robot.nq, robot.nv, len(accel_ids), len(own),
                             tuple((name, act.size) for name, act in run_actuators.items()), dt, ctrl_every,
                             memory_layout(passive))
        self.setup = Setup(robot=robot, model=robot.model, passive=passive, surfaces=own, actuators=run_actuators,
                           sensed=_sensed(robot, run_actuators), sensors=sensors,
                           alpha=sensors.filter_gain(dt), accel_ids=accel_ids,
                           ee_id=robot.ee_frame_id,
                           ee_surfaces=[i for i, srf in enumerate(own) if srf.frame_id == robot.ee_frame_id],
                           surface_index={srf.name: i for i, srf in enumerate(own)}, mask=mask, dt=dt, layout=layout,
                           max_penetration=max_penetration, max_kinetic_energy=max_kinetic_energy,
                           max_speed=max_speed, controller=controller, controller_name=describe_controller(controller),
                           elements=[*passive, *own], native_controller=bool(native_controller))
        self.engine_name = engine
        self._engine = self._make_engine(engine)
        self._fast_step = getattr(self._engine, "fast_step", None)
        self.meta = dict(meta or {})

    def _make_engine(self, engine: str) -> Any:
        if engine == "native":
            return NativeEngine(self.setup)
        return ReferenceEngine(self.setup)

    # -- properties ---------------------------------------------------------------------------------------
    @property
    def robot(self) -> Robot:
        """The robot."""
        return self.setup.robot

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return self.setup.dt

    @property
    def control_period(self) -> float:
        """Controller period [s]."""
        return self.setup.layout.ctrl_every * self.setup.dt

    @property
    def surfaces(self) -> list[PlaneContact]:
        """The simulator's surfaces (its own copies)."""
        return list(self.setup.surfaces)

    @property
    def controller(self) -> Any:
        """The template controller (None: passive)."""
        return self.setup.controller

    @property
    def controller_in_python(self) -> bool:
        """Whether stepping a state calls its Python controller object (and so changes it).

        True with the reference engine, or a controller (or some part of a Composite) without a native kernel;
        False with no controller or when a native kernel runs all of it, so that the Python copy a state carries
        is never touched (a linearisation then shares one copy among its perturbed states).
        """
        return bool(self._engine.controller_in_python)

    # -- states -------------------------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None, v0: np.ndarray | None = None) -> State:
        """A new state at ``(q0, v0)`` (default ``robot.q0``, ``robot.v0``) at t = 0, with its own controller copy.

        Raises:
            ParameterError: a bad ``q0`` / ``v0`` (named).
        """
        return self._reset(q0, v0, copy_controller=True)

    def _reset(self, q0: Any, v0: Any, *, copy_controller: bool) -> State:
        q, v = _check_state(self.robot, q0, v0)
        _warn_if_unstable(self.robot, q, self.setup.surfaces, self.dt)
        ctrl = self.setup.controller
        if ctrl is not None and copy_controller:
            ctrl = _copy_controller(ctrl, self.robot)
        return State(self._engine.new_core(q, v), self.setup.layout, ctrl, None, self.engine_name, self.robot)

    def attach(self, state: State) -> State:
        """Make ``state`` steppable by this simulator (an unpickled state gets its robot and engine core back).

        Raises:
            SimulationError: the state belongs to a different setup (sizes, surfaces, actuators, rates).
        """
        if not isinstance(state, State):
            raise ParameterError("state", state, "a fbmm.State (from Simulator.reset)")
        if state.layout != self.setup.layout:
            raise SimulationError(f"the state does not fit this simulator: state layout {state.layout}, simulator "
                                  f"layout {self.setup.layout}")
        native_here = getattr(self._engine, "controller_kernel", None) is not None
        moved = isinstance(state.core, _PendingCore) or state.engine != self.engine_name
        numbers = state.core.to_dict() if moved else None
        if numbers is not None:
            check_core(numbers, self.setup.layout, self.setup.model)  # before anything reads the numbers
        if state.core.ctrl_ready and (np.size(state.core.ctrl) > 0) != native_here:
            raise SimulationError(
                f"this state's controller has started {'in its native kernel' if not native_here else 'in Python'}; "
                f"it cannot continue {'in Python' if not native_here else 'in a native kernel'} (keep the engine and "
                "native_controller setting it started with, or start from a state before its first controller call)")
        if numbers is not None:
            state._core = self._engine.core_from_dict(numbers)
            state.engine = self.engine_name
        if state._controller_blob is not None:
            try:
                state._controller = _load_controller(state._controller_blob, self.robot)
            except Exception as exc:  # noqa: BLE001 - whatever a damaged pickle raises, said as the state's error
                raise StateError(f"this state's pickled controller cannot be restored ({type(exc).__name__}: {exc}); "
                                 "valid: a State pickled by fbmm (State.__getstate__)") from exc
            state._controller_blob = None
            if state._controller is not None:
                _check_controller(state._controller)
        if state._robot is None:
            state._robot = self.robot
        if (state._controller is None) != (self.setup.controller is None):
            raise SimulationError("the state and the simulator disagree on having a controller")
        state._attached = self
        return state

    def step(self, state: State, n: int = 1) -> State:
        """Advance ``state`` by ``n`` steps in place (and return it).

        Whatever else stops the steps — an exception from a Python controller or force element, Ctrl-C
        (``KeyboardInterrupt``, answered within about 10 ms of wall time) — leaves ``state`` at the last step
        completed: stepping it again continues exactly as an uninterrupted run would.

        Raises:
            SimulationDiverged: the state became non-finite, the kinetic energy, a speed or a penetration exceeded
                its bound (the state is left where the divergence was found).
            SimulationError: the controller returned a bad command (named).
            StateError: the state's numbers do not fit this simulator (an edited pickle, a write through
                ``state.core``).
            ConcurrentUseError: the state is being stepped by another thread, or this is a step from a callback
                of a step of this simulator.
        """
        fast = self._fast_step
        if fast is not None and type(n) is int and 0 <= n <= MAX_STEPS and state._attached is self:
            # The fast path (a state this simulator attached; nothing in the loop calls Python, so no numpy
            # floating-point check can fire): one native call, whose own checks guard the state's memory.
            status = fast(state._core._s, n, state)
            if status is not None:
                raise divergence_error(self.setup, state, status)
            return state
        n = _count("n", n)
        self.attach(state)
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            try:
                self._engine.advance(state, n)
            except FloatingPointError as exc:
                raise SimulationDiverged(f"floating-point {exc} at t = {state.t:.6g} s (step {state.k})",
                                         time=state.t, step=state.k) from exc
        return state

    def run(self, state: State, duration: float, record_every: int = 1,
            progress: Callable[[float], None] | None = None,
            observer: Callable[[float, np.ndarray], None] | None = None, *,
            meta: dict[str, Any] | None = None, final_sample: bool = True) -> Result:
        """Advance ``state`` by ``duration`` seconds, recording the samples from its current step to the last.

        The result's time axis starts at ``state.t``. The state ends at the last recorded sample with that
        sample's sensor reading and controller call made, so a following ``step``/``run`` continues exactly
        (that sample is recorded again by a following ``run``). With ``final_sample=False`` the run records only
        the steps it takes (``t`` up to ``state.t + duration − dt``) and ends at an ordinary (not sensed) state,
        so consecutive runs tile time without a repeated sample.

        Args:
            state: The state (advanced in place).
            duration: Simulated time [s], at least ``dt``.
            record_every: Keep every n-th sample (the last one always).
            progress: Called with the fraction done (0..1) about 100 times.
            observer: Called with ``(t, q)`` at every recorded sample (live views).
            meta: Metadata added to the result's.
            final_sample: Also evaluate and record the state the run ends in (see above).

        Raises:
            ParameterError: a bad argument (named).
            SimulationDiverged: see :meth:`step`; ``.result`` holds the samples up to the last good step.
            StateError, ConcurrentUseError: see :meth:`step` (nothing is run).

        Any other exception that stops the run (a Python callback's, ``KeyboardInterrupt`` from Ctrl-C) leaves the
        state at the last completed step, as :meth:`step` does, and carries the samples recorded up to it as
        ``exc.partial_result`` (a :class:`~fbmm.result.Result` whose ``meta["status"]`` is ``"interrupted"`` or
        ``"failed"``); a divergence carries it as ``exc.result`` (and ``exc.partial_result``).
        """
        duration = check_positive("duration", duration, "s")
        if duration < self.dt * (1 - 1e-9):
            raise ParameterError("duration", duration, f"at least one step dt = {self.dt:g} s")
        if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer) or record_every < 1:
            raise ParameterError("record_every", record_every, "an integer >= 1")
        n_steps = int(round(duration / self.dt))
        if n_steps > MAX_STEPS:
            raise ParameterError("duration", duration, f"at most {MAX_STEPS:.0e} steps: duration <= "
                                 f"{MAX_STEPS * self.dt:g} s at dt = {self.dt:g} s")
        if n_steps // record_every > MAX_RECORDS:
            raise ParameterError("record_every", record_every, f"an integer >= {n_steps // MAX_RECORDS + 1} "
                                 f"(at most {MAX_RECORDS:.0e} recorded samples)")
        self.attach(state)
        last = n_steps if final_sample else n_steps - 1  # relative index of the last recorded step
        recorder = Recorder(self.channels(), record_rows(last, int(record_every)), self.aliases())
        base_meta = self.result_meta(duration, int(record_every), meta)
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            try:
                self._engine.advance(state, n_steps, recorder=recorder, record_every=int(record_every),
                                     final_record=bool(final_sample), progress=progress, observer=observer)
            except SimulationDiverged as exc:
                exc.result = exc.partial_result = Result(recorder.view(), {**base_meta, "status": "diverged"},
                                                         robot=self.robot)
                raise
            except FloatingPointError as exc:
                partial = Result(recorder.view(), {**base_meta, "status": "diverged"}, robot=self.robot)
                raise SimulationDiverged(f"floating-point {exc} at t = {state.t:.6g} s (step {state.k})",
                                         time=state.t, step=state.k, result=partial) from exc
            except (StateError, ConcurrentUseError):
                raise  # refused before the first step: nothing was computed
            except BaseException as exc:
                # A callback raised, or Ctrl-C: the state is at the last completed step, and what was recorded up
                # to it is kept on the exception (whatever its type).
                status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
                try:
                    setattr(exc, "partial_result",  # noqa: B010 - an attribute of an exception of any type
                            Result(recorder.view(), {**base_meta, "status": status}, robot=self.robot))
                except AttributeError:  # an exception type with __slots__: nothing can be attached
                    pass
                raise
        return Result(recorder.view(recorder.n_rows), {**base_meta, "status": "ok"}, robot=self.robot)

    def controller_state(self, state: State) -> dict[str, np.ndarray]:
        """The continuous states of ``state``'s controller, by name (``StatefulController.state()``'s keys).

        With the native engine running a native kernel they live in the state's core, not in the Python object;
        this reads them wherever they are (a linearisation perturbs them through :meth:`set_controller_state`).
        """
        self.attach(state)
        return self._engine.controller_state(state)

    def set_controller_state(self, state: State, values: dict[str, np.ndarray]) -> None:
        """Overwrite the continuous states of ``state``'s controller (keys of :meth:`controller_state`)."""
        self.attach(state)
        self._engine.set_controller_state(state, values)

    # -- what a result holds ------------------------------------------------------------------------------
    def channels(self) -> dict[str, tuple[tuple[int, ...], Any]]:
        """The recorded channels and their per-sample shapes and dtypes (see :mod:`fbmm.core.recorder`)."""
        s = self.setup
        nq, nv = s.model.nq, s.model.nv
        ch: dict[str, tuple[tuple[int, ...], Any]] = {
            "t": ((), float), "q": ((nq,), float), "v": ((nv,), float), "a": ((nv,), float), "tau": ((nv,), float),
            "ee_position": ((3,), float), "ee_velocity": ((3,), float)}
        ch["ee_force_sensor"] = ((3,), float)
        if not s.surfaces:  # the 0.1 channels, zero in a run without surfaces
            ch.update({"contact_normal_force": ((), float), "contact_friction": ((3,), float),
                       "contact_force": ((3,), float)})
        for c in s.surfaces:
            for name, val in c.values.items():
                ch[f"contact.{c.name}.{name}"] = ((() if val.shape == (1,) else val.shape), float)
            ch[f"contact.{c.name}.in_contact"] = ((), bool)
        for el in s.passive:
            for name, val in el.values.items():
                ch[f"force.{el.name}.{name}"] = (val.shape, float)
        for name, act in s.actuators.items():
            ch[f"active.{name}"] = ((act.size,), float)
        return ch

    def aliases(self) -> dict[str, str]:
        """Alias channel names (the 0.1 names) → channels."""
        s = self.setup
        out: dict[str, str] = {}
        for c in s.surfaces:
            for name in c.values:
                out[f"force.{c.name}.{name}"] = f"contact.{c.name}.{name}"
        if s.surfaces:
            first = s.surfaces[0].name
            out.update({"contact_normal_force": f"contact.{first}.normal_force",
                        "contact_friction": f"contact.{first}.friction", "contact_force": f"contact.{first}.force"})
        return out

    def added_actuators(self) -> list[dict[str, Any]]:
        """The run's point actuators that the robot does not carry (given, or declared by the controller).

        As a result records them (``meta["added_actuators"]``): ``name``, ``frames``, ``direction`` and ``gate``
        (a surface's name or None), from which ``fbmm.PointActuator(frames, direction, gate=surface, name=name)``
        rebuilds each.
        """
        return [{"name": name, "frames": list(act.frames), "direction": act.direction.tolist(),
                 "gate": None if act.gate is None else act.gate.name}
                for name, act in self.setup.actuators.items()
                if name not in self.robot.actuators and isinstance(act, PointActuator)]

    def result_meta(self, duration: float, record_every: int, meta: dict[str, Any] | None = None) -> dict[str, Any]:
        """The metadata every result of this simulator carries."""
        s = self.setup
        robot = s.robot
        return {
            "fbmm_version": __version__, "engine": self.engine_name, "robot": robot.name, "robot_params": robot.params,
            "urdf": robot.urdf, "root": robot.root, "q_names": robot.q_names, "ee_frame": robot.ee_frame,
            "dt": s.dt, "duration": duration, "control_period": self.control_period, "record_every": record_every,
            "arm_coordinates": [robot.q_names[i] for i in robot.arm],
            "controller": s.controller_name if s.controller is not None else None,
            "surfaces": [{"name": c.name, "point": c.point.tolist(), "normal": c.normal.tolist(),
                          "stiffness": c.stiffness, "damping": c.damping, "mu": c.mu, "frame": c.frame}
                         for c in s.surfaces],
            "actuators": sorted(s.actuators), "added_actuators": self.added_actuators(),
            "sensors": s.sensors.to_dict(), "aliases": self.aliases(),
            **self.meta, **(meta or {})}

    def __repr__(self) -> str:
        return (f"Simulator({self.robot!r}, surfaces={[c.name for c in self.setup.surfaces]}, "
                f"controller={self.setup.controller_name}, dt={self.dt:g}, control_period={self.control_period:g}, "
                f"engine={self.engine_name!r})")


def _count(name: str, n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0 or n > MAX_STEPS:
        raise ParameterError(name, n, f"an integer number of steps in [0, {MAX_STEPS:.0e}]")
    return int(n)


def _surfaces(surfaces: Any) -> list[PlaneContact]:
    """``surfaces`` as a list of :class:`PlaneContact` (one, a sequence of them, or None), or a named error."""
    valid = "a fbmm.PlaneContact, a sequence of them, or None"
    if surfaces is None:
        return []
    if isinstance(surfaces, PlaneContact):
        return [surfaces]
    if isinstance(surfaces, Mapping | str | bytes) or not isinstance(surfaces, Sequence | tuple | list):
        raise _bad("surface", surfaces, valid)
    for srf in surfaces:
        if not isinstance(srf, PlaneContact):
            raise _bad("surface", surfaces, f"{valid} (item {short_repr(srf)} is not a PlaneContact)")
    return list(surfaces)


def _state_vector(name: str, value: Any, default: np.ndarray, size: int) -> np.ndarray:
    """``q0``/``v0`` as a float vector (None: ``default``); a non-numeric value is a named error."""
    if value is None:
        return default.copy()
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "fiu":  # complex, strings, objects: no silent truncation or parsing
            raise TypeError
    except (TypeError, ValueError):
        hint = " (a controller goes in controller=...: simulate(robot, q0, v0, duration, dt, controller))" \
            if callable(value) or hasattr(value, "reset") else ""
        raise _bad(name, value, f"a vector of {size} numbers{hint}") from None
    if arr.ndim != 1:
        raise _bad(name, value, f"a vector of {size} numbers (got an array of shape {arr.shape})")
    return np.array(arr, dtype=float)


def _check_state(robot: Robot, q0: Any, v0: Any) -> tuple[np.ndarray, np.ndarray]:
    model = robot.model
    q = _state_vector("q0", q0, robot.q0, model.nq)
    v = _state_vector("v0", v0, robot.v0, model.nv)
    if q.shape != (model.nq,):
        raise ParameterError("q0", q0, f"a vector of nq = {model.nq} numbers")
    if v.shape != (model.nv,):
        raise ParameterError("v0", v0, f"a vector of nv = {model.nv} numbers")
    if not np.all(np.isfinite(q)):
        raise ParameterError("q0", q0, "finite numbers")
    if not np.all(np.isfinite(v)):
        raise ParameterError("v0", v0, "finite numbers")
    if robot.root == "free_flyer":
        nrm = float(np.linalg.norm(q[3:7]))
        if abs(nrm - 1.0) > 1e-6:
            raise ParameterError("q0", q0, "a unit quaternion in q0[3:7] (free-flyer base)")
    return q, v


def simulate(robot: Robot, q0: np.ndarray | None = None, v0: np.ndarray | None = None, duration: float = 1.0,
             dt: float = 1e-3, controller: Controller | None = None,
             surface: PlaneContact | Sequence[PlaneContact] | None = None, *,
             sensors: Sensors | None = None, control_period: float | None = None, record_every: int = 1,
             actuators: Sequence[Actuator] = (), progress: Callable[[float], None] | None = None,
             meta: dict[str, Any] | None = None, max_penetration: float = 0.1, max_kinetic_energy: float = 1e5,
             observer: Callable[[float, np.ndarray], None] | None = None, engine: str = "native",
             max_speed: float = MAX_SPEED) -> Result:
    """Simulate ``robot`` from ``(q0, v0)`` for ``duration`` seconds: ``Simulator(...)``, ``reset``, ``run``.

    Unlike :meth:`Simulator.reset`, the controller object passed here is the one stepped (as in fbmm 0.1), so
    a controller that keeps what it saw can be inspected afterwards.

    Args:
        robot: The robot (its force elements and actuators are applied).
        q0, v0: Initial state (default: ``robot.q0``, ``robot.v0``).
        duration: Simulated time [s], > 0.
        dt: Integration step [s], in [1e-06, 0.1] (:data:`fbmm.validation.DT_MIN`, ``DT_MAX``).
        controller: An object following :class:`~fbmm.controller.Controller` (None: passive robot).
        surface: One or more :class:`~fbmm.forces.PlaneContact`.
        sensors: The sensor suite (default: noise-free, 50 Hz accelerometer filter).
        control_period: Controller period [s], a multiple of ``dt`` (default ``dt``).
        record_every: Keep every n-th sample (the last one always).
        actuators: Active actuators beside the robot's and the controller's (see :class:`Simulator`).
        progress: Called with the fraction done (0..1) about 100 times per run.
        meta: Extra metadata stored in the result (the scenario, ...).
        max_penetration: A penetration deeper than this [m] is reported as divergence.
        max_kinetic_energy: A kinetic energy above this [J] is reported as divergence.
        observer: Called with ``(t, q)`` at every recorded sample (live views).
        engine: ``"native"`` or ``"reference"`` (see :class:`Simulator`).
        max_speed: A joint frame's origin or the EE faster than this [m/s] is reported as divergence.

    Returns:
        the :class:`~fbmm.result.Result`.

    Raises:
        ParameterError: a bad argument (named).
        SimulationDiverged: non-finite state or runaway penetration; ``.result`` holds the samples so far.
    """
    duration = check_positive("duration", duration, "s")
    # dt and control_period have their ranges checked once, by Simulator; here only what relates them to the run.
    if isinstance(dt, float | int) and not isinstance(dt, bool) and dt > duration and dt <= DT_MAX:
        raise ParameterError("dt", dt, f"a step no longer than duration = {duration:g} s")
    if isinstance(control_period, float | int) and not isinstance(control_period, bool) and \
            duration < control_period < math.inf:
        raise ParameterError("control_period", control_period, f"a period <= duration = {duration:g} s")
    sim = Simulator(robot, surface, controller, sensors, dt, control_period, engine=engine,
                    actuators=actuators, max_penetration=max_penetration, max_kinetic_energy=max_kinetic_energy,
                    max_speed=max_speed, meta=meta)
    state = sim._reset(q0, v0, copy_controller=False)
    return sim.run(state, duration, record_every, progress, observer)


def stability_estimate(robot: Robot, q: np.ndarray, surfaces: Sequence[PlaneContact] = ()) -> dict[str, float]:
    """Largest stable step [s] of symplectic Euler for each stiff element: ``2/ω`` with ``ω = sqrt(k/m_eff)``.

    Each element says along which directions it is stiff (:meth:`~fbmm.forces.ForceElement.stiff_directions`:
    a suspension its joint with ``k``, a tyre the point's vertical with ``K2``, its small-compression stiffness);
    ``m_eff = 1/(dᵀ M⁻¹ d)`` along each, at ``q``. A surface adds its normal with the wall stiffness. An element
    with several directions is named ``name[i]``.
    """
    model = robot.model
    data = model.createData()
    minv = symmetric(pin.computeMinverse(model, data, q))
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    out: dict[str, float] = {}

    def limit(k: float, inv_mass: float) -> float:
        return 2.0 / np.sqrt(k * inv_mass) if inv_mass > 0 else np.inf

    for el in robot.force_elements:
        directions = el.stiff_directions(model, data, q)
        for i, (d, k) in enumerate(directions):
            name = el.name if len(directions) == 1 else f"{el.name}[{i}]"
            out[name] = limit(k, float(d @ minv @ d))
    for srf in surfaces:
        ((jn, k),) = srf.stiff_directions(model, data, q)
        out[srf.name] = limit(k, float(jn @ minv @ jn))
    return out


def _warn_if_unstable(robot: Robot, q: np.ndarray, surfaces: Sequence[PlaneContact], dt: float) -> None:
    limits = stability_estimate(robot, q, surfaces)
    if not limits:
        return
    name = min(limits, key=lambda k: limits[k])
    if dt > limits[name]:
        warnings.warn(f"dt = {dt:g} s is above the stability estimate {limits[name]:.3g} s of the stiffest "
                      f"element {name!r}; the run is likely to diverge", StabilityWarning, stacklevel=4)
