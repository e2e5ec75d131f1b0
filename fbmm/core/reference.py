"""The reference engine: the physics of one step in plain Python (docs/design.md §4 and §8).

This is the readable statement of what fbmm simulates and the oracle the native engine is tested against
(``fbmm.Simulator(..., engine="reference")``). It is also where a researcher prototypes a new force element:
any :class:`fbmm.ForceElement` subclass works here unchanged. One step ``k`` of :meth:`ReferenceEngine.process_step`
is eight stages, each a method of the same name (``Engine::process_step`` in ``fbmm/native/src/engine.cpp`` has the
same stages under the same names; docs/design.md §4, "The step"):

1. ``kinematics``: ``forwardKinematics`` + ``updateFramePlacements`` + ``computeJointJacobians`` of
   ``(q_k, v_k)`` (one pass; everything below reads ``data``), then the divergence checks of the state (kinetic
   energy, speeds, penetration of every surface);
2. ``forces``: the passive force elements (suspension, tyres, ...) and the surfaces' normal penalty forces into
   ``τ_p``; an element with memory reads its memory of step k from the State and writes that of step k + 1 aside
   (the State is unchanged until ``integrate``);
3. ``sensors``: the true velocities of the EE and the suspension points feed the accelerometer filter;
4. ``controller``: every ``ctrl_every`` steps the controller gets a :class:`~fbmm.controller.Measurement` (the EE
   force sensor reads the normal forces of step k plus each surface's friction and the force of the actuators
   at its frame, of step k − 1) and returns a :class:`~fbmm.controller.Command`, held until its next call (the
   state's controller is reset at its first call); stages 3 and 4 are skipped for a step already sensed;
5. ``actuation``: the held ``τ`` on the actuated coordinates plus the active actuators (AVCB, AVEE);
6. ``dynamics``: ``a_free = ABA(q, v, τ_p + τ)``; Coulomb friction of all active contacts, solved jointly with
   ``M⁻¹`` (:func:`fbmm.forces.friction.solve_friction`), ``a = a_free + M⁻¹ Σ Jᵢᵀ fᵢ``;
7. ``record``: the sample, when step k is on the record grid;
8. ``integrate``: ``v_{k+1} = v_k + dt·a``, ``q_{k+1} = pin.integrate(q_k, v_{k+1}·dt)``, the elements' memory
   of step k + 1 committed with them; a non-finite state is a divergence.

The operations are those of fbmm 0.1's loop in the same order, so its results are reproduced bit for bit.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.core.state import ReferenceCore, State, _readonly, check_core, initial_memory
from fbmm.errors import ConcurrentUseError, SimulationDiverged
from fbmm.forces.friction import solve_friction
from fbmm.robot import symmetric
from fbmm.sensors import SensorState

if TYPE_CHECKING:
    from fbmm.core.recorder import Recorder
    from fbmm.core.setup import Setup
    from fbmm.forces import PointActuator

__all__ = ["ReferenceEngine"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_CLAIM = threading.Lock()  # makes a state's "being stepped" check-and-set atomic


class ReferenceEngine:
    """Steps :class:`fbmm.State` s of one simulator setup in Python.

    Args:
        setup: the simulator's immutable setup (robot, element copies, sensors, rates, limits).
    """

    name = "reference"

    def __init__(self, setup: Setup) -> None:
        self.setup = setup
        self.data = setup.model.createData()
        # one simulator steps one state at a time (self.data is its workspace); threads take turns
        self._lock = threading.Lock()
        self._owner: int | None = None
        self._point_vel = np.zeros((len(setup.accel_ids), 3))
        # per passive element: its slice of State.element_memory, None without memory (StateLayout.memory)
        slices = setup.layout.memory_slices()
        self._memory = [slices.get(el.name) if el.memory_size > 0 else None for el in setup.passive]
        self._memory_next = np.zeros(setup.layout.n_memory)  # the memory of step k + 1 (stage forces -> integrate)

    @property
    def controller_in_python(self) -> bool:
        """Whether a step calls the state's Python controller object: always, when there is a controller."""
        return self.setup.controller is not None

    def new_core(self, q: np.ndarray, v: np.ndarray) -> ReferenceCore:
        """The core of a fresh state at ``(q, v)``."""
        core = ReferenceCore(self.setup.layout, q, v, self.setup.sensors.seed)
        core.element_memory = initial_memory(self.setup.passive)
        return core

    def core_from_dict(self, d: dict[str, Any]) -> ReferenceCore:
        """A core from engine-neutral numbers (:meth:`fbmm.State.to_dict`)."""
        core = self.new_core(np.asarray(d["q"]), np.asarray(d["v"]))
        core.load_dict(d)
        return core

    def controller_state(self, state: State) -> dict[str, np.ndarray]:
        """The controller's continuous states (its ``state()``; none if it has no such method)."""
        getter = getattr(state.controller, "state", None)
        return dict(getter()) if callable(getter) else {}

    def set_controller_state(self, state: State, values: dict[str, np.ndarray]) -> None:
        """Overwrite the controller's continuous states (its ``set_state``)."""
        state.controller.set_state(values)

    # ------------------------------------------------------------------------------------------------
    def advance(self, state: State, n: int, *, recorder: Recorder | None = None, record_every: int = 1,
                final_record: bool = False, progress: Callable[[float], None] | None = None,
                observer: Callable[[float, np.ndarray], None] | None = None) -> None:
        """Process ``n`` steps of ``state`` in place.

        With ``final_record``, step ``k0 + n`` is also evaluated and recorded without being integrated (the state
        is then left with that step sensed).
        """
        s = self.setup
        check_core(state.core.to_dict(), s.layout, s.model)  # as the native engine's Engine::check_fits
        core = state.core
        me = threading.get_ident()
        if self._owner == me:
            raise ConcurrentUseError("a Simulator was stepped from a callback of its own step (a controller, force "
                                     "element, observer or progress hook); step it after the call returns")
        with _CLAIM:  # one thread at a time per state, whichever simulator steps it
            if getattr(core, "stepped_by", None) is not None:
                raise ConcurrentUseError("this state is being stepped by another thread; a State is stepped by one "
                                         "thread at a time (copy it: state.copy())")
            core.stepped_by = me
        try:
            with self._lock:  # another thread stepping another state of this simulator: take turns
                self._owner = me
                try:
                    self._advance(state, n, recorder, final_record, progress, observer)
                finally:
                    self._owner = None
        finally:
            core.stepped_by = None

    def _advance(self, state: State, n: int, recorder: Recorder | None, final_record: bool,
                 progress: Callable[[float], None] | None, observer: Callable[[float, np.ndarray], None] | None
                 ) -> None:
        total = n + (1 if final_record else 0)
        progress_every = max(1, n // 100)
        k0 = state.core.k
        for i in range(total):
            last = final_record and i == n
            row = recorder.row_for(i) if recorder is not None else None
            # A step that raises half-way (a callback, Ctrl-C) is undone: the state stays at the last completed
            # step, as in the native engine. A divergence leaves the state where it was found.
            undo, info, filled = state.core.copy(), state.info, recorder.filled if recorder is not None else 0
            try:
                self.process_step(state, row, recorder, integrate=not last)
            except SimulationDiverged:
                raise
            except BaseException:
                state.core.load_dict(undo.to_dict())
                state.info = info
                if recorder is not None:
                    recorder.filled = filled
                raise
            if row is not None and recorder is not None and observer is not None:
                observer(state.t if last else (k0 + i) * self.setup.dt, state.core.q if last else recorder.q_row(row))
            if progress is not None and (i % progress_every == 0 or i == total - 1):
                progress(min(1.0, i / n) if n else 1.0)

    def process_step(self, state: State, row: int | None, recorder: Recorder | None, *, integrate: bool) -> None:
        """One step of ``state``, stage by stage; ``row`` is the record row or None.

        The stages are the module docstring's; ``Engine::process_step`` has the same ones under the same names.
        """
        s = self.setup
        core: ReferenceCore = state.core
        k = core.k
        t = k * s.dt
        self._kinematics(state, k, t)
        tau_p = self._forces(core, t)
        if not core.sensed:
            sensor = self._sensors(core)
            if state.controller is not None and k % s.layout.ctrl_every == 0:
                self._controller(state, sensor, t)
        core.sensed = False
        tau_total, applied = self._actuation(core, t, tau_p)
        a = self._dynamics(core, tau_total)
        if row is not None and recorder is not None:
            self._record(state, recorder, row, t, a, applied)
        if not integrate:
            core.sensed = True
            return
        self._integrate(core, a, k, t)

    # -- the stages of a step ---------------------------------------------------------------------------
    def _kinematics(self, state: State, k: int, t: float) -> None:
        """Kinematics of ``(q_k, v_k)`` into ``data`` (one pass: everything below reads it); the state's bounds."""
        model, data, core = self.setup.model, self.data, state.core
        pin.forwardKinematics(model, data, core.q, core.v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)  # from the placements above: one kinematic pass per step
        self._check_state(state, k, t)

    def _forces(self, core: ReferenceCore, t: float) -> np.ndarray:
        """The passive elements' and the surfaces' normal forces, ``τ_p`` (nv,); the elements' next memory, aside."""
        s = self.setup
        tau_p = np.zeros(s.model.nv)
        for el, part in zip(s.elements, self._memory + [None] * len(s.surfaces), strict=True):
            if part is None:
                el.compute(s.model, self.data, core.q, core.v, t, tau_p)
            else:
                el.compute_with_memory(s.model, self.data, core.q, core.v, t, s.dt, tau_p,
                                       _readonly(core.element_memory[part]), self._memory_next[part])
        return tau_p

    def _sensors(self, core: ReferenceCore) -> SensorState:
        """The accelerometers: the true velocities of their points into the filter."""
        s = self.setup
        for i, fid in enumerate(s.accel_ids):
            self._point_vel[i] = pin.getFrameVelocity(s.model, self.data, fid, RF).linear
        sensor = SensorState(core.sensor_prev, core.sensor_has_prev, core.sensor_acc, core.rng)
        s.sensors.update(sensor, self._point_vel, s.dt, s.alpha)
        core.sensor_has_prev = sensor.has_prev
        return sensor

    def _actuation(self, core: ReferenceCore, t: float, tau_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The held command on the actuated coordinates and the active actuators: ``(τ_p + τ, τ applied)``."""
        s = self.setup
        applied = np.where(s.mask > 0.0, core.tau_cmd, 0.0)
        tau_total = tau_p + applied
        offset = 0
        for act in s.actuators.values():
            act.set_command(core.active_cmd[offset:offset + act.size])
            offset += act.size
            act.compute(s.model, self.data, core.q, core.v, t, tau_total)
        return tau_total, applied

    def _dynamics(self, core: ReferenceCore, tau_total: np.ndarray) -> np.ndarray:
        """``a = ABA(q, v, τ)`` plus the friction of every active contact, solved jointly; the latency forces."""
        s = self.setup
        model, data, q, v = s.model, self.data, core.q, core.v
        a = pin.aba(model, data, q, v, tau_total)
        active = [c for c in s.surfaces if c.in_contact and c.mu > 0.0]
        core.friction_prev[:] = 0.0
        if active:
            minv = symmetric(pin.computeMinverse(model, data, q))
            forces = solve_friction(active, v, a, minv, s.dt)
            for c, f in zip(active, forces, strict=True):
                a = a + minv @ (c.jacobian.T @ f)
                core.friction_prev[s.surface_index[c.name]] = f
        core.actuator_force_prev = _sensed_force(s.sensed)
        return a

    def _integrate(self, core: ReferenceCore, a: np.ndarray, k: int, t: float) -> None:
        """Semi-implicit Euler: ``v⁺ = v + dt·a``, ``q⁺ = q ⊕ dt·v⁺``; a non-finite state is a divergence."""
        s = self.setup
        v_next = core.v + s.dt * a
        q_next = pin.integrate(s.model, core.q, v_next * s.dt)
        core.q, core.v, core.k = q_next, v_next, k + 1
        core.element_memory = self._memory_next.copy()
        bad_memory = np.flatnonzero(~np.isfinite(core.element_memory))
        if bad_memory.size and np.all(np.isfinite(v_next)) and np.all(np.isfinite(q_next)):
            name = s.memory_name(int(bad_memory[0]))
            raise SimulationDiverged(f"state became non-finite at t = {t + s.dt:.6g} s (step {k + 1}) in the memory "
                                     f"{name!r}", time=t + s.dt, step=k + 1, coordinate=name)
        if not (np.all(np.isfinite(v_next)) and np.all(np.isfinite(q_next))):
            bad_v = np.flatnonzero(~np.isfinite(v_next))
            name = s.coordinate_name(int(bad_v[0])) if bad_v.size else \
                s.configuration_name(int(np.flatnonzero(~np.isfinite(q_next))[0]))
            raise SimulationDiverged(f"state became non-finite at t = {t + s.dt:.6g} s (step {k + 1}) in coordinate "
                                     f"{name!r}", time=t + s.dt, step=k + 1, coordinate=name)

    def _check_state(self, state: State, k: int, t: float) -> None:
        """Energy and penetration bounds of the state at step k (kinematics of this step in ``data``)."""
        s = self.setup
        if k == 0 and not state.core.sensor_has_prev:
            return  # the initial state was validated by reset()
        kinetic = pin.computeKineticEnergy(s.model, self.data)
        if not kinetic <= s.max_kinetic_energy:
            name = s.coordinate_name(int(np.argmax(np.abs(state.core.v))))
            raise SimulationDiverged(f"kinetic energy {kinetic:.3g} J exceeds max_kinetic_energy = "
                                     f"{s.max_kinetic_energy:g} J at t = {t:.6g} s (step {k}); fastest coordinate "
                                     f"{name!r}", time=t, step=k, coordinate=name)
        # as Engine::check_state: no joint frame's origin, nor the EE, moves faster than max_speed
        speeds = [(f"the origin of joint {s.model.names[j]!r}", s.model.names[j],
                   float(np.linalg.norm(self.data.v[j].linear))) for j in range(1, s.model.njoints)]
        ee_speed = float(np.linalg.norm(pin.getFrameVelocity(s.model, self.data, s.ee_id, pin.LOCAL).linear))
        speeds.append((f"the EE frame {s.robot.ee_frame!r}", s.robot.ee_frame, ee_speed))
        for what, name, speed in speeds:
            if not speed <= s.max_speed:
                raise SimulationDiverged(f"{what} moves at {speed:.3g} m/s, above max_speed = "
                                         f"{s.max_speed:g} m/s, at t = {t:.6g} s (step {k}): the state has left the "
                                         "physics the model holds (an element too stiff for dt?)", time=t, step=k,
                                         coordinate=name)
        for c in s.surfaces:
            depth = c.penetration(self.data.oMf[c.frame_id].translation)
            if depth > s.max_penetration:
                raise SimulationDiverged(f"penetration into {c.name!r} of {depth:.3g} m exceeds max_penetration = "
                                         f"{s.max_penetration:g} m at t = {t:.6g} s (step {k})", time=t, step=k,
                                         coordinate=c.name)

    def _controller(self, state: State, sensor: SensorState, t: float) -> None:
        """Measure, call the state's controller (reset at its first call) and hold its command."""
        s = self.setup
        core = state.core
        q, v = core.q, core.v
        forces = np.zeros((len(s.surfaces), 3))
        contacts = np.zeros(len(s.surfaces), dtype=bool)
        ee_force = np.zeros(3)
        in_contact = False
        for i, c in enumerate(s.surfaces):
            forces[i] = c.values["force"] + core.friction_prev[i]
            contacts[i] = c.in_contact
            if i in s.ee_surfaces:
                ee_force = forces[i] if i == s.ee_surfaces[0] else ee_force + forces[i]
                in_contact = in_contact or c.in_contact
        ee_force = ee_force + core.actuator_force_prev
        meas = s.sensors.measure(sensor, t, q, v, ee_force, in_contact, s.model, forces, contacts)
        ctrl = state.controller
        if not core.ctrl_ready:
            ctrl.reset(s.robot, meas)
            core.ctrl_ready = True
        command = ctrl(t, meas)
        tau, active = s.check_command(ctrl, command)
        core.tau_cmd = tau
        core.active_cmd = active
        state.info = command.info

    def _record(self, state: State, rec: Recorder, row: int, t: float, a: np.ndarray, applied: np.ndarray) -> None:
        """The sample of step k, when it is on the record grid."""
        s = self.setup
        data = self.data
        core = state.core
        rec.put(row, "t", t)
        rec.put(row, "q", core.q)
        rec.put(row, "v", core.v)
        rec.put(row, "a", a)
        rec.put(row, "tau", applied)
        rec.put(row, "ee_position", data.oMf[s.ee_id].translation)
        rec.put(row, "ee_velocity", pin.getFrameVelocity(s.model, data, s.ee_id, RF).linear)
        if s.surfaces:
            rec.put(row, "ee_force_sensor", s.surfaces[0].values["force"] + _sensed_force(s.sensed))
        for c in s.surfaces:
            for ch, val in c.values.items():
                rec.put(row, f"contact.{c.name}.{ch}", val[0] if val.shape == (1,) else val)
            rec.put(row, f"contact.{c.name}.in_contact", c.in_contact)
        for el in s.passive:
            for ch, val in el.values.items():
                rec.put(row, f"force.{el.name}.{ch}", val)
        for name, act in s.actuators.items():
            rec.put(row, f"active.{name}", act.values["force"])
        rec.put_info(row, state.info, s.controller_name)


def _sensed_force(actuators: list[PointActuator]) -> np.ndarray:
    """The world force of the actuators the EE force sensor reads (``Setup.sensed``), now [N]."""
    f = np.zeros(3)
    for act in actuators:
        f = f + act.world_force()
    return f
