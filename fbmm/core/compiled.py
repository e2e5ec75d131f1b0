"""The native engine seen from Python: builds the C++ counterparts of a simulator's setup and steps states.

``fbmm.Simulator(..., engine="native")`` uses this. Every built-in element becomes its C++ twin (the Python
classes stay the configuration and validation): :class:`~fbmm.forces.LinearSuspension`,
:class:`~fbmm.forces.Tyre`, :class:`~fbmm.forces.PlaneContact`, :class:`~fbmm.forces.JointActuator`,
:class:`~fbmm.forces.PointActuator`. Anything else follows the documented extension protocols and is called back
from the C++ loop at its rate — only that part runs at Python speed:

* a :class:`~fbmm.forces.ForceElement` of another type (or a subclass of a built-in one) is called every step
  with kinematics computed on its own ``pinocchio.Data``; its ``values`` are recorded as in the reference engine;
  one with memory is given the memory of the step from the State and returns the next one
  (:meth:`~fbmm.forces.ForceElement.memory_callback`), which the engine commits with ``q`` and ``v``;
* a controller written in Python is called at every controller tick with the native engine's measurement.

The model crosses to C++ as Pinocchio's own serialization (``Model.saveToString()``) and is checked at setup:
nq, nv, joints, frames and their placements, and body masses must equal the Python model's.
"""

from __future__ import annotations

import operator
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.controller import Measurement, NativeController
from fbmm.core.extension import engine as native_module
from fbmm.core.state import STATE_FIELDS, State, load_numbers, numbers_of
from fbmm.errors import ModelError, ParameterError, SimulationDiverged, SimulationError
from fbmm.forces import JointActuator, PlaneContact, PointActuator

if TYPE_CHECKING:
    from fbmm.core.recorder import Recorder
    from fbmm.core.setup import Setup

__all__ = ["NativeEngine", "NativeCore"]



class NativeCore:
    """A :class:`fbmm.State`'s numbers held by the native engine (the fields of :class:`fbmm.core.state.ReferenceCore`).

    Its arrays are the native state's memory: reading ``q``, ``v``, ``tau_cmd``, ``active_cmd``, the sensor
    histories, ``friction_prev`` or ``actuator_force_prev`` gives a read-only view that follows the state as it is
    stepped (copy it to keep a value); assigning one copies into that memory (its size is fixed when the state is
    made: another size is a :class:`~fbmm.errors.StateError`). ``ctrl`` and ``ctrl_info`` (a native kernel's run
    state) are copies both ways. ``q_view``/``v_view`` are the views :attr:`fbmm.State.q`/``v`` return, made once.
    """

    __slots__ = ("_s", "q_view", "v_view")

    def __init__(self, s: Any) -> None:
        self._s = s
        self.q_view = s.q
        self.v_view = s.v

    def to_dict(self) -> dict[str, Any]:
        """Engine-neutral copy of every field (see :meth:`fbmm.State.to_dict`)."""
        return numbers_of(self)

    def load_dict(self, d: dict[str, Any]) -> None:
        """Overwrite every field from :meth:`to_dict` output."""
        load_numbers(self, d)

    def copy(self) -> NativeCore:
        """An independent copy (the C++ state's copy constructor)."""
        return NativeCore(self._s.copy())


def _native_field(name: str) -> property:
    def put(core: NativeCore, value: Any) -> None:
        setattr(core._s, name, value)

    # the getter is operator.attrgetter: read at C speed, no Python frame (state.t reads k at every call)
    return property(operator.attrgetter(f"_s.{name}"), put, doc=f"The native state's ``{name}``.")


for _field in STATE_FIELDS:
    setattr(NativeCore, _field.name, _native_field(_field.name))
del _field


class NativeEngine:
    """Steps :class:`fbmm.State` s of one simulator setup in C++ (see the module docstring).

    Raises:
        ImportError: the extension is not built, or was built against another pin.
        ModelError: the native model differs from the Python one.
        SimulationError: a surface or actuator type the native engine cannot run.
    """

    name = "native"

    def __init__(self, setup: Setup) -> None:
        self.setup = setup
        mod = native_module()
        model = setup.model
        eng = mod.Engine(model.saveToString(), setup.dt, setup.layout.ctrl_every)
        _check_model(eng.model_summary(), model)
        self._py_elements: list[Any] = []  # (element, data) of Python elements, recorded by the hook
        self._native_passive: list[Any] = []  # native passive elements, in order
        for el in setup.passive:
            twin = el.to_native(model.nv)
            if twin is not None:
                if twin.memory_size != el.memory_size:
                    raise SimulationError(f"the native twin of force element {el.name!r} keeps {twin.memory_size} "
                                          f"number(s) of memory, its Python class {el.memory_size}: they must agree")
                eng.add_element(twin)
                self._native_passive.append(el)
            else:
                self._add_python_element(eng, el)
        for srf in setup.surfaces:
            if type(srf) is not PlaneContact:
                raise SimulationError(f"surface {srf.name!r} is a {type(srf).__name__}, a PlaneContact subclass the "
                                      "native engine runs as a plain PlaneContact; use engine='reference' for it")
            eng.add_contact(srf.name, srf.frame_id, srf.point, srf.normal, srf.tangents, srf.stiffness, srf.damping,
                            srf.mu, srf.slip_velocity)
        index = {s.name: i for i, s in enumerate(setup.surfaces)}
        for name, act in setup.actuators.items():
            if type(act) is JointActuator:
                eng.add_joint_actuator(name, [int(i) for i in act.iv])
            elif type(act) is PointActuator:
                gate = index[act.gate.name] if act.gate is not None else -1
                eng.add_point_actuator(name, list(act.frame_ids), act.direction, gate,
                                       any(act is a for a in setup.sensed))
            else:
                raise SimulationError(f"actuator {name!r} is a {type(act).__name__}; the native engine runs "
                                      "JointActuator and PointActuator (use engine='reference')")
        noise = setup.sensors.noise
        eng.set_sensors(list(setup.accel_ids), setup.alpha, noise.q, noise.v, noise.force, noise.accel)
        eng.set_ee(setup.ee_id, list(setup.ee_surfaces))
        eng.set_mask(setup.mask)
        eng.set_limits(setup.max_penetration, setup.max_kinetic_energy, setup.max_speed)
        self._eng = eng
        # the built-in controller as a native kernel (None: it runs in Python); Simulator(native_controller=) is
        # the switch that asks for one
        self.controller_kernel: NativeController | None = None
        self._python_parts: list[int] | None = None  # parts of a Composite run in Python (None: the whole)
        if setup.controller is not None:
            builder = getattr(setup.controller, "native_kernel", None)
            native = builder(KernelSpec(self)) if callable(builder) and setup.native_controller else None
            if native is not None:
                self.controller_kernel = native
                eng.set_controller(native.kernel)
            else:
                eng.set_python_controller(self._weak(self._control))

    def _weak(self, method: Callable[..., Any]) -> Callable[..., Any]:
        # A weak reference: the C++ engine holding a bound method of its own owner would be a reference cycle
        # through C++ that Python's garbage collector cannot see.
        ref = weakref.WeakMethod(method)
        return lambda *args: ref()(*args)  # type: ignore[misc]

    # -- states ---------------------------------------------------------------------------------------
    def new_core(self, q: np.ndarray, v: np.ndarray) -> NativeCore:
        """The core of a fresh state at ``(q, v)``."""
        return NativeCore(self._eng.new_state(np.asarray(q, dtype=float), np.asarray(v, dtype=float),
                                              self.setup.sensors.seed))

    def core_from_dict(self, d: dict[str, Any]) -> NativeCore:
        """A core from engine-neutral numbers (:meth:`fbmm.State.to_dict`)."""
        core = self.new_core(np.asarray(d["q"]), np.asarray(d["v"]))
        core.load_dict(d)
        return core

    @property
    def fast_step(self) -> Callable[[Any, int, Any], Any] | None:
        """:meth:`fbmm.Simulator.step`'s fast path: the native ``Engine.step``, or None when the loop calls Python.

        None when a Python force element or a controller part in Python is in the loop.
        """
        return None if self._py_elements or self.controller_in_python else self._eng.step

    @property
    def controller_in_python(self) -> bool:
        """Whether a step calls the state's Python controller object.

        True with no native kernel, or for a Composite's Python parts; False when a native kernel runs the whole
        controller and the Python copy is never touched.
        """
        return self.setup.controller is not None and (self.controller_kernel is None or self._python_parts is not None)

    # -- stepping -------------------------------------------------------------------------------------
    def advance(self, state: State, n: int, *, recorder: Recorder | None = None, record_every: int = 1,
                final_record: bool = False, progress: Callable[[float], None] | None = None,
                observer: Callable[[float, np.ndarray], None] | None = None) -> None:
        """Process ``n`` steps of ``state`` in place (as :meth:`fbmm.core.reference.ReferenceEngine.advance`)."""
        native_rec = self._bind(recorder, n if final_record else n - 1, record_every) if recorder is not None \
            else None
        hook = None
        if recorder is not None and (self._py_elements or self.controller_in_python):
            def hook(row: int) -> None:
                self._record_python(state, recorder, row)

        obs = None if observer is None else (lambda t, q: observer(t, np.asarray(q)))
        try:
            status = self._eng.advance(state.core._s, n, native_rec, final_record, progress, obs, hook, state)
        finally:
            if recorder is not None and native_rec is not None:
                recorder.filled = int(native_rec.filled)
        if status[0] != 0:
            raise divergence_error(self.setup, state, status)

    def _bind(self, recorder: Recorder, n: int, every: int) -> Any:
        s = self.setup
        arrays = recorder.arrays
        rec = self._eng_module().Recorder(n, every, recorder.n_rows, len(self._native_passive), len(s.surfaces),
                                          len(s.actuators))
        for name in ("t", "q", "v", "a", "tau", "ee_position", "ee_velocity"):
            rec.bind(name, arrays[name], arrays[name])
        if s.surfaces:
            rec.bind("ee_force_sensor", arrays["ee_force_sensor"], arrays["ee_force_sensor"])
        for i, el in enumerate(self._native_passive):
            for ch in el.values:
                arr = arrays[f"force.{el.name}.{ch}"]
                rec.bind_element(i, arr, arr)
        for i, c in enumerate(s.surfaces):
            for ch in c.values:
                arr = arrays[f"contact.{c.name}.{ch}"]
                rec.bind_contact(i, arr, arr)
            arr = arrays[f"contact.{c.name}.in_contact"]
            rec.bind_contact_in(i, arr, arr)
        for i, name in enumerate(s.actuators):
            arr = arrays[f"active.{name}"]
            rec.bind_actuator(i, arr, arr)
        if self.controller_kernel is not None:
            for name, shape in self.controller_kernel.info:
                key = f"info.{name}"
                if key not in arrays:
                    arrays[key] = np.zeros((recorder.n_rows, *shape))
                rec.bind_info(arrays[key], arrays[key])
        return rec

    def _eng_module(self) -> Any:
        return native_module()

    def _record_python(self, state: State, recorder: Recorder, row: int) -> None:
        for el, _ in self._py_elements:
            for ch, val in el.values.items():
                recorder.put(row, f"force.{el.name}.{ch}", val)
        recorder.put_info(row, state.info, self.setup.controller_name)

    # -- Python callbacks (the slow path) ---------------------------------------------------------------
    def _add_python_element(self, eng: Any, el: Any) -> None:
        data = self.setup.model.createData()
        self._py_elements.append((el, data))
        if el.memory_size > 0:
            eng.add_python_element(el.name, el.memory_callback(self.setup.model, data, self.setup.dt),
                                   np.asarray(el.initial_memory(), dtype=float))
        else:
            eng.add_python_element(el.name, el.callback(self.setup.model, data))

    def controller_state(self, state: State) -> dict[str, np.ndarray]:
        """The controller's continuous states (see :class:`fbmm.controller.StatefulController`)."""
        if self.controller_kernel is None:
            return _python_state(state.controller)
        ctrl = np.asarray(state.core.ctrl)
        out = {key: ctrl[offset:offset + size].copy() for key, offset, size in self.controller_kernel.states}
        if self._python_parts is not None:
            out.update(_python_state(state.controller, self._python_parts))
        return out

    def set_controller_state(self, state: State, values: dict[str, np.ndarray]) -> None:
        """Overwrite the continuous states (keys of :meth:`controller_state`)."""
        if self.controller_kernel is None:
            state.controller.set_state(values)
            return
        ctrl = np.array(state.core.ctrl)
        native_keys = set()
        for key, offset, size in self.controller_kernel.states:
            if key in values:
                value = np.asarray(values[key])
                if value.dtype.kind not in "biuf" or value.size != size or not np.isfinite(value).all():
                    raise ParameterError(f"values[{key!r}]", values[key], f"{size} finite real number(s), the size of "
                                         f"the controller state {key!r}")
                ctrl[offset:offset + size] = value.astype(float).reshape(size)
                native_keys.add(key)
        state.core.ctrl = ctrl
        rest = {k: v for k, v in values.items() if k not in native_keys}
        if rest:
            state.controller.set_state(rest)

    def python_parts_kernel(self, indices: list[int], taken: list[str]) -> Any:
        """A kernel that runs parts ``indices`` of the state's Composite in Python (a mixed composite's slow part).

        Args:
            indices: The parts (of ``state.controller.parts``) to call.
            taken: The signal names the native parts log; a Python part's key among them (or logged by an earlier
                Python part) is recorded as ``<index>.<key>``.
        """
        self._python_parts = list(indices)
        self._taken = set(taken)
        return native_module().python_kernel(self._weak(self._control_parts))

    def _measurement(self, t: float, q: np.ndarray, v: np.ndarray, ee_force: np.ndarray, in_contact: bool,
                     accel: np.ndarray, surface_forces: np.ndarray, surface_contacts: list[bool]) -> Measurement:
        return Measurement(t=t, q=q, v=v, ee_force=ee_force, in_contact=bool(in_contact), ee_acceleration=accel[0],
                           base_acceleration=accel[1:], surface_forces=surface_forces,
                           surface_contacts=np.array(surface_contacts, dtype=bool))

    def _control_parts(self, state: State, first: bool, *args: Any) -> tuple[Any, Any]:
        assert self._python_parts is not None
        s = self.setup
        meas = self._measurement(*args)
        tau = np.zeros(s.model.nv)
        active = np.zeros(s.layout.n_active)
        info: dict[str, Any] = {}
        for i in self._python_parts:
            part = state.controller.parts[i]
            if first:
                part.reset(s.robot, meas)
            command = part(meas.t, meas)
            t_i, a_i = s.check_command(part, command)
            tau += t_i
            active += a_i
            for key, val in command.info.items():
                info[f"{i}.{key}" if key in self._taken or key in info else key] = val
        state.info = info
        return tau, active

    def _control(self, state: State, first: bool, t: float, q: np.ndarray, v: np.ndarray, ee_force: np.ndarray,
                 in_contact: bool, accel: np.ndarray, surface_forces: np.ndarray,
                 surface_contacts: list[bool]) -> tuple[Any, Any]:
        # `state` is the fbmm.State being stepped (the engine hands it to the callback: the engine itself keeps no
        # per-call state, so two threads stepping two states of one simulator each see their own)
        s = self.setup
        meas = self._measurement(t, q, v, ee_force, in_contact, accel, surface_forces, surface_contacts)
        ctrl = state.controller
        if first:
            ctrl.reset(s.robot, meas)
        command = ctrl(t, meas)
        tau, active = s.check_command(ctrl, command)
        state.info = command.info
        return tau, active


class KernelSpec:
    """What a controller needs to build its native kernel (given to ``controller.native_kernel(spec)``).

    Attributes:
        robot: The robot.
        module: The engine module ``fbmm._engine``.
        actuators: ``name -> (offset, size)`` of the active-actuator commands.
        n_active: Their total size.
    """

    def __init__(self, engine: NativeEngine) -> None:
        s = engine.setup
        self._engine = engine
        self.robot = s.robot
        self.module = native_module()
        self.actuators: dict[str, tuple[int, int]] = {}
        offset = 0
        for name, act in s.actuators.items():
            self.actuators[name] = (offset, act.size)
            offset += act.size
        self.n_active = offset

    def robot_fields(self) -> dict[str, Any]:
        """The robot as a native kernel reads it: sizes, index sets (v and q), frames, the passive elements' twins."""
        robot = self.robot
        model = robot.model

        def iq_of(iv: int) -> int:
            return int(model.joints[model.getJointId(robot.q_names[iv])].idx_q)

        fixed = robot.root != "free_flyer"
        passive = [el.native_element(model) for el in robot.force_elements]
        return {"nq": model.nq, "nv": model.nv, "free_flyer": not fixed,
                "flexible": [int(i) for i in robot.flexible], "base": [int(i) for i in robot.base],
                "arm": [int(i) for i in robot.arm], "arm_iq": [iq_of(int(i)) for i in robot.arm],
                "flex_iq": [iq_of(int(i)) for i in robot.flexible] if fixed else [],
                "base_iq": [iq_of(int(i)) for i in robot.base] if fixed else [],
                "ee_frame": int(robot.ee_frame_id),
                "suspension_frames": [int(robot.frame_id(f)) for f in robot.suspension_frames], "passive": passive}

    def native_elements_only(self) -> bool:
        """Whether every passive element of the robot has a native twin.

        A kernel runs either way (an element without one is called back, :meth:`ForceElement.native_element`);
        this says whether its model of the robot calls Python.
        """
        return all(el.to_native(self.robot.nv) is not None for el in self.robot.force_elements)

    def python_parts(self, indices: list[int], taken: list[str]) -> Any:
        """A kernel running parts ``indices`` of the state's Composite in Python.

        See :meth:`NativeEngine.python_parts_kernel`.
        """
        return self._engine.python_parts_kernel(indices, taken)


def _python_state(controller: Any, parts: list[int] | None = None) -> dict[str, np.ndarray]:
    if parts is None:
        getter = getattr(controller, "state", None)
        return dict(getter()) if callable(getter) else {}
    out: dict[str, np.ndarray] = {}
    for i in parts:
        part = controller.parts[i]
        getter = getattr(part, "state", None)
        if callable(getter):
            out.update({f"{type(part).__name__}[{i}].{k}": v for k, v in getter().items()})
    return out


def _check_model(summary: dict[str, Any], model: pin.Model) -> None:
    """The native model must be the Python one (the archive round-trips doubles exactly)."""
    problems = []
    native = (summary["nq"], summary["nv"], summary["njoints"], summary["nframes"])
    python = (model.nq, model.nv, model.njoints, model.nframes)
    if native != python:
        problems.append(f"sizes (nq, nv, njoints, nframes) {native} vs {python}")
    if list(summary["frame_names"]) != [f.name for f in model.frames]:
        problems.append("frame names")
    masses = np.array([i.mass for i in model.inertias])
    if not np.array_equal(np.asarray(summary["body_masses"]), masses):
        problems.append("body masses")
    placements = np.array([f.placement.homogeneous for f in model.frames]).reshape(-1)
    if not np.array_equal(np.asarray(summary["frame_placements"]).reshape(-1), placements):
        problems.append("frame placements")
    if problems:
        raise ModelError("the native engine's model differs from the Python model: " + "; ".join(problems))


def divergence_error(setup: Setup, state: State | None, status: tuple[int, int, float, int, float]
                     ) -> SimulationDiverged:
    """The reference engine's divergence errors, from the native status (``state`` is not read)."""
    code, step, time, index, value = status
    if code == 1:
        name = setup.coordinate_name(index)
        return SimulationDiverged(f"state became non-finite at t = {time:.6g} s (step {step}) in coordinate {name!r}",
                                  time=time, step=step, coordinate=name)
    if code == 2:
        name = setup.configuration_name(index)
        return SimulationDiverged(f"state became non-finite at t = {time:.6g} s (step {step}) in coordinate {name!r}",
                                  time=time, step=step, coordinate=name)
    if code == 3:
        name = setup.coordinate_name(index)
        return SimulationDiverged(f"kinetic energy {value:.3g} J exceeds max_kinetic_energy = "
                                  f"{setup.max_kinetic_energy:g} J at t = {time:.6g} s (step {step}); fastest "
                                  f"coordinate {name!r}", time=time, step=step, coordinate=name)
    if code == 7:
        name = setup.memory_name(index)
        return SimulationDiverged(f"state became non-finite at t = {time:.6g} s (step {step}) in the memory {name!r}",
                                  time=time, step=step, coordinate=name)
    if code == 5:
        name = setup.robot.ee_frame if index < 0 else setup.model.names[index]
        what = f"the EE frame {name!r}" if index < 0 else f"the origin of joint {name!r}"
        return SimulationDiverged(f"{what} moves at {value:.3g} m/s, above max_speed = "
                                  f"{setup.max_speed:g} m/s, at t = {time:.6g} s (step {step}): the state has left the "
                                  "physics the model holds (an element too stiff for dt?)", time=time, step=step,
                                  coordinate=name)
    srf = setup.surfaces[index]
    return SimulationDiverged(f"penetration into {srf.name!r} of {value:.3g} m exceeds max_penetration = "
                              f"{setup.max_penetration:g} m at t = {time:.6g} s (step {step})", time=time, step=step,
                              coordinate=srf.name)
