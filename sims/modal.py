"""Closed-loop modal analysis of the scenarios: an exact one-step map that drives ``fbmm.simulate`` itself.

Why drive the simulator rather than re-implement its step: a copy of the step (kinematics, passive forces,
sensors, controller, actuators, ABA, implicit friction, symplectic update — in that order) would have to be
kept in sync by hand with ``fbmm/simulator.py``, and any drift would silently linearise a different system.
Here every step *is* a call of :func:`fbmm.simulate`, so the map is the simulator's by construction. What a
call cannot be given as arguments — the closed-loop state that lives outside ``(q, v)`` — is restored and
read back through objects the simulator accepts:

* the controller's internal states (SMIC ``Z``, ``∫s``, last ``Ż`` and ``s``, its clock ``_t_last``, ...):
  a snapshot (deep copy) of the controller, wrapped in :class:`_Resume`, whose ``reset`` keeps the
  snapshot instead of re-initialising it and which shifts the simulator's local time ``k·dt`` to the
  absolute step ``(k0 + k)·dt`` (bitwise the time of one long run);
* the accelerometers' finite-difference and low-pass states and the noise generator: a
  :class:`~fbmm.sensors.Sensors` subclass whose ``reset`` restores them;
* the one-step force-sensor latency of the simulator (the EE force sensor at step k reads the friction and
  AVEE forces of step k−1): the same Sensors subclass adds the restored latency terms to the first reading,
  in the simulator's own summation order; at the end they are read back from a
  :class:`~fbmm.forces.PlaneContact` subclass that records its friction and contact state per step and from
  the AVEE command the wrapper saw.

A run of ``n`` steps ends with the simulator's last loop iteration, which evaluates sensors and controller at
step n before stopping; the wrappers take their snapshots just *before* that evaluation, so the end snapshot
is the state at step n exactly. ``tests/test_analysis.py`` checks that chaining runs from snapshots
reproduces one long run bitwise.

The state vector of :class:`ClosedLoopStepMap`: configuration in tangent coordinates about the operating
point (``pin.difference``/``pin.integrate``), velocities, the controller states, the accelerometer states
(on the task axes) and the force-sensor latency (task axes). One step is one control period.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy import optimize

import fbmm
from controllers import AVCB, AVEE, SMIC, SMICGains, VibrationGains
from fbmm.analysis import DampedSinusoid, Mode, find_mode, fit_damped_sinusoid, format_modes, linearise, modes
from fbmm.errors import ParameterError, SimulationError
from fbmm.forces import PlaneContact
from fbmm.result import Result
from fbmm.robot import Robot
from fbmm.sensors import Sensors
from fbmm.trajectory import ForceProfile, Trajectory

__all__ = ["Snapshot", "ClosedLoop", "ClosedLoopStepMap", "ModalAnalysis", "LocusPoint", "analyse",
           "scenario_modes", "modes_at", "base_mode", "root_locus", "smallest_gain_scale", "smallest_scale",
           "stability_limit", "plot_root_locus",
           "validate_base_mode", "GAIN_NAMES", "PAPER_GAINS"]

#: The gains scaled by :func:`root_locus`, per vibration controller.
GAIN_NAMES = {"avcb": ("K_bI", "K_bD", "K_bP"), "avee": ("K_eI", "K_eD", "K_eP")}
#: The paper's values of those gains.
PAPER_GAINS = {"avcb": (8.0, 80.0, 8.0), "avee": (0.6, 7.0, 1.0)}

#: Largest one-step drift ``|Φ(x0) − x0|_∞`` (vehicle travel excluded) of an operating point taken as settled.
SETTLED_RESIDUAL = 1e-4

#: Controller classes and the attributes that hold their internal (dynamic) states.
STATE_ATTRIBUTES: dict[type, tuple[str, ...]] = {SMIC: ("Z", "s_int", "_z_dot", "s")}

_AXES = "xyz"


# --------------------------------------------------------------------------------------------------
# Snapshots and exact resumption of fbmm.simulate
# --------------------------------------------------------------------------------------------------
@dataclass
class Snapshot:
    """The complete closed-loop state at simulation step ``step`` (time ``step·dt``).

    Attributes:
        step: step index. q, v: configuration and velocity.
        controller: the controller with its internal states just before its call at this step (None: no
            controller); ``bound``: whether it has been reset (False only for a fresh start).
        sensor_prev, sensor_acc: accelerometer states (previous point velocities, filtered accelerations);
            ``sensor_prev`` is None before the first step.
        rng_state: the sensors' noise generator state.
        friction_prev, avee_prev: friction and AVEE forces of the previous step that the EE force sensor
            reads at this step [N].
    """

    step: int
    q: np.ndarray
    v: np.ndarray
    controller: Any
    bound: bool
    sensor_prev: np.ndarray | None
    sensor_acc: np.ndarray | None
    rng_state: dict[str, Any] | None
    friction_prev: np.ndarray
    avee_prev: np.ndarray


def _shared_memo(obj: Any, robot: Robot) -> dict[int, Any]:
    """Deep-copy memo that shares the robot and the immutable parts (gains, trajectories) of ``obj``."""
    memo: dict[int, Any] = {id(robot): robot}
    shared = (SMICGains, VibrationGains, Trajectory, ForceProfile, Robot)
    seen: set[int] = set()
    stack = [obj]
    while stack:
        x = stack.pop()
        if id(x) in seen:
            continue
        seen.add(id(x))
        if isinstance(x, shared):
            memo[id(x)] = x
            continue
        if isinstance(x, dict):
            stack.extend(x.values())
        elif isinstance(x, list | tuple):
            stack.extend(x)
        elif hasattr(x, "__dict__") and not isinstance(x, np.ndarray | type):
            stack.extend(vars(x).values())
    return memo


def _clone(obj: Any, robot: Robot) -> Any:
    return None if obj is None else copy.deepcopy(obj, _shared_memo(obj, robot))


class _Resume:
    """Controller wrapper: resumes a snapshot at absolute step ``k0`` and snapshots again at step ``n_final``."""

    def __init__(self, inner: Any, robot: Robot, k0: int, dt: float, bound: bool, n_final: int) -> None:
        self.inner, self.robot, self.k0, self.dt, self.bound, self.n_final = inner, robot, k0, dt, bound, n_final
        self.snapshot: Any = None
        self.held_avee: Any = None
        self._last_avee: Any = None

    def _absolute(self, t: float) -> tuple[float, int]:
        k = int(round(t / self.dt))
        return (self.k0 + k) * self.dt, k

    def reset(self, robot: Robot, measurement: fbmm.Measurement) -> None:
        if not self.bound:
            ta, _ = self._absolute(measurement.t)
            self.inner.reset(robot, replace(measurement, t=ta))

    def __call__(self, t: float, measurement: fbmm.Measurement) -> fbmm.Command:
        ta, k = self._absolute(t)
        if k == self.n_final:
            self.snapshot = _clone(self.inner, self.robot)
            self.held_avee = self._last_avee
        cmd = self.inner(ta, replace(measurement, t=ta))
        self._last_avee = cmd.active.get("avee")
        return cmd

    def __repr__(self) -> str:
        return repr(self.inner)


class _ResumableSensors(Sensors):
    """Sensors that start from a snapshot's filter, noise and latency states and snapshot them at ``n_final``."""

    def __init__(self, like: Sensors, snap: Snapshot, n_final: int) -> None:
        super().__init__(like.noise, like.seed, like.accel_cutoff)
        self._snap = snap
        self._n_final = n_final
        self.captured: tuple[np.ndarray | None, np.ndarray | None, dict[str, Any]] | None = None

    def reset(self, n_points: int, dt: float) -> None:
        super().reset(n_points, dt)
        s = self._snap
        if s.sensor_acc is not None:
            if s.sensor_acc.shape != (n_points, 3):
                raise ParameterError("snapshot.sensor_acc", s.sensor_acc.shape, f"shape ({n_points}, 3)")
            self._acc = s.sensor_acc.copy()
        self._prev = None if s.sensor_prev is None else s.sensor_prev.copy()
        if s.rng_state is not None:
            self.rng.bit_generator.state = copy.deepcopy(s.rng_state)
        self._updates = 0
        self._measures = 0

    def update(self, point_velocities: np.ndarray) -> None:
        if self._updates == self._n_final:
            self.captured = (None if self._prev is None else self._prev.copy(),
                             None if self._acc is None else self._acc.copy(),
                             copy.deepcopy(dict(self.rng.bit_generator.state)))
        self._updates += 1
        super().update(point_velocities)

    def measure(self, t: float, q: np.ndarray, v: np.ndarray, ee_force: np.ndarray, in_contact: bool,
                model: pin.Model | None = None) -> fbmm.Measurement:
        if self._measures == 0:
            # The simulator's first reading lacks the previous step's friction and AVEE forces; add them in
            # its summation order: (surface + friction) + avee.
            ee_force = (ee_force + self._snap.friction_prev) + self._snap.avee_prev
        self._measures += 1
        return super().measure(t, q, v, ee_force, in_contact, model)


class _RecordingContact(PlaneContact):
    """A PlaneContact that records, per step, whether it was in contact and the friction it applied."""

    @classmethod
    def like(cls, s: PlaneContact) -> _RecordingContact:
        return cls(s.point, s.normal, s.stiffness, s.damping, s.mu, frame=s.frame, slip_velocity=s.slip_velocity,
                   name=s.name)

    def bind(self, robot: Robot) -> None:
        super().bind(robot)
        self.contact_log: list[bool] = []
        self.friction_log: list[np.ndarray] = []

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        super().compute(model, data, q, v, t, tau)
        self.contact_log.append(self.in_contact)
        self.friction_log.append(np.zeros(3))

    def friction(self, v: np.ndarray, a_free: np.ndarray, minv: np.ndarray, dt: float) -> np.ndarray | None:
        f = super().friction(v, a_free, minv, dt)
        if f is not None:
            self.friction_log[-1] = f.copy()
        return f


class ClosedLoop:
    """A robot, controller, surface and sensors that run from and to :class:`Snapshot` s with ``fbmm.simulate``.

    Args:
        robot: the robot. controller: a controller (fresh, not yet reset) or None.
        surface: the contact surface (one; it carries the AVEE actuator when ``avee``) or None.
        sensors: the sensor configuration (noise, seed, cut-off).
        dt: integration step [s]. control_period: controller period [s] (default ``dt``).
        q0, v0: initial state (default ``robot.q0``, ``robot.v0``).
        avee: add the AVEE actuator on the surface (as ``sims.run`` does).
        meta: metadata passed to every result.
    """

    def __init__(self, robot: Robot, *, controller: Any = None, surface: PlaneContact | None = None,
                 sensors: Sensors | None = None, dt: float = 1e-3, control_period: float | None = None,
                 q0: np.ndarray | None = None, v0: np.ndarray | None = None, avee: bool = True,
                 meta: dict[str, Any] | None = None) -> None:
        self.robot = robot
        self.controller = controller
        self.surface = surface
        self.sensors = sensors or Sensors()
        self.dt = float(dt)
        period = self.dt if control_period is None else float(control_period)
        ratio = period / self.dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ParameterError("control_period", control_period, f"a whole multiple of dt = {dt:g} s")
        self.ctrl_every = int(round(ratio))
        self.q0 = robot.q0.copy() if q0 is None else np.array(q0, dtype=float)
        self.v0 = robot.v0.copy() if v0 is None else np.array(v0, dtype=float)
        self.avee = bool(avee)
        self.meta = dict(meta or {})

    @property
    def control_period(self) -> float:
        """Controller period [s] (one step of :class:`ClosedLoopStepMap`)."""
        return self.ctrl_every * self.dt

    @classmethod
    def from_scenario(cls, scenario: Any) -> ClosedLoop:
        """The closed loop of a ``sims.scenario.Scenario`` (its controller is copied, not consumed)."""
        return cls(scenario.robot, controller=_clone(scenario.controller, scenario.robot), surface=scenario.surface,
                   sensors=scenario.sensors, dt=scenario.dt, control_period=scenario.params["control_period"],
                   q0=scenario.q0, v0=scenario.v0, avee=True, meta=scenario.meta())

    def initial(self) -> Snapshot:
        """The start of a run: ``(q0, v0)``, a fresh controller, empty sensor history."""
        return Snapshot(0, self.q0.copy(), self.v0.copy(), _clone(self.controller, self.robot), False, None, None,
                        None, np.zeros(3), np.zeros(3))

    def steps(self, duration: float) -> int:
        """Number of steps of ``duration`` [s] (a whole number of control periods)."""
        n = duration / self.dt
        if not duration > 0 or abs(n - round(n)) > 1e-6 or round(n) % self.ctrl_every:
            raise ParameterError("duration", duration, f"a positive multiple of the control period "
                                 f"{self.control_period:g} s")
        return int(round(n))

    def run(self, snap: Snapshot, duration: float, *, record_every: int = 1,
            max_penetration: float = 0.1) -> tuple[Result, Snapshot]:
        """Simulate ``duration`` [s] from ``snap`` with :func:`fbmm.simulate`; the result and the end snapshot.

        The result's time axis starts at 0 (add ``snap.step·dt`` for absolute time).
        """
        n = self.steps(duration)
        ctrl = None
        if snap.controller is not None:
            ctrl = _Resume(_clone(snap.controller, self.robot), self.robot, snap.step, self.dt, snap.bound, n)
        sensors = _ResumableSensors(self.sensors, snap, n)
        contact = _RecordingContact.like(self.surface) if self.surface is not None else None
        result = fbmm.simulate(self.robot, snap.q, snap.v, n * self.dt, self.dt, ctrl, contact, sensors=sensors,
                               control_period=self.control_period, record_every=record_every, avee=self.avee,
                               meta={**self.meta, "start_step": snap.step}, max_penetration=max_penetration)
        assert sensors.captured is not None
        prev, acc, rng_state = sensors.captured
        friction = np.zeros(3)
        avee_f = np.zeros(3)
        if contact is not None:
            friction = contact.friction_log[n - 1].copy()
            if self.avee and ctrl is not None:
                held = ctrl.held_avee
                value = float(np.asarray(held, dtype=float).reshape(-1)[0]) \
                    if held is not None and contact.contact_log[n - 1] else 0.0
                avee_f = np.float64(value) * contact.normal
        end = Snapshot(snap.step + n, result.q[-1].copy(), result.v[-1].copy(),
                       ctrl.snapshot if ctrl is not None else None, True, prev, acc, rng_state, friction, avee_f)
        return result, end


# --------------------------------------------------------------------------------------------------
# The step map
# --------------------------------------------------------------------------------------------------
def _parts(controller: Any) -> list[tuple[tuple[int, ...], Any]]:
    if controller is None:
        return []
    if hasattr(controller, "parts"):
        out = []
        for i, p in enumerate(controller.parts):
            out += [((i, *path), obj) for path, obj in _parts(p)]
        return out
    return [((), controller)]


def _get_part(controller: Any, path: tuple[int, ...]) -> Any:
    for i in path:
        controller = controller.parts[i]
    return controller


def controller_state_attributes(controller: Any) -> list[tuple[tuple[int, ...], str]]:
    """``(part path, attribute)`` of every internal state of a (composite) controller.

    Known classes are listed in :data:`STATE_ATTRIBUTES`; any other controller may name its states in a
    ``state_attributes`` tuple.
    """
    out = []
    for path, obj in _parts(controller):
        attrs: tuple[str, ...] = ()
        for cls, names in STATE_ATTRIBUTES.items():
            if isinstance(obj, cls):
                attrs = names
        attrs = tuple(getattr(obj, "state_attributes", attrs))
        out += [(path, a) for a in attrs]
    return out


def coordinate_groups(robot: Robot) -> list[str]:
    """A modal group per velocity coordinate: base heave / roll / pitch (flexible), vehicle (base), arm."""
    groups = []
    special = {"roll_b": "roll", "pitch_b": "pitch"}
    for i, name in enumerate(robot.q_names):
        if i in robot.flexible:
            groups.append(special.get(name, "base heave"))
        elif i in robot.base:
            groups.append("vehicle")
        else:
            groups.append("arm")
    return groups


class ClosedLoopStepMap:
    """The closed loop's one-control-period map about a snapshot (a :class:`fbmm.analysis.StepMap`).

    State components (``names``/``groups``): ``dq:*`` (tangent of ``q`` about the snapshot's ``q``), ``v:*``,
    the controller states (group ``controller``), the accelerometer states ``acc_prev``/``acc_filt`` on the
    ``axes`` (group ``sensor``) and the EE force-sensor latency on the ``axes`` (group ``contact``).

    Args:
        loop: the closed loop. snap: the operating point (bound, after at least one step).
        axes: world axes of the sensor and latency states (default: the x–z plane for a planar robot, else all);
            the other components are held at the snapshot's values.
    """

    def __init__(self, loop: ClosedLoop, snap: Snapshot, axes: Sequence[int] | None = None) -> None:
        if snap.sensor_prev is None or snap.sensor_acc is None or not snap.bound:
            raise ParameterError("snap", snap.step, "a snapshot after at least one control period")
        self.loop, self.snap = loop, snap
        robot = loop.robot
        self.model = robot.model
        self.q_ref = snap.q.copy()
        self.dt = loop.control_period
        if axes is None:
            axes = [0, 2] if robot.root == "fixed" and robot.name == "planar" else [0, 1, 2]
        self.axes = list(axes)
        self.attrs = controller_state_attributes(snap.controller)
        names: list[str] = []
        groups: list[str] = []
        cg = coordinate_groups(robot)
        names += [f"dq:{n}" for n in robot.q_names] + [f"v:{n}" for n in robot.q_names]
        groups += cg + cg
        for path, attr in self.attrs:
            val = np.asarray(getattr(_get_part(snap.controller, path), attr), dtype=float).reshape(-1)
            tag = type(_get_part(snap.controller, path)).__name__ + "".join(f"[{i}]" for i in path)
            names += [f"{tag}.{attr}[{i}]" for i in range(val.size)]
            groups += ["controller"] * val.size
        n_pts = snap.sensor_acc.shape[0]
        for kind in ("acc_prev", "acc_filt"):
            for p in range(n_pts):
                names += [f"{kind}[{p}].{_AXES[a]}" for a in self.axes]
                groups += ["sensor"] * len(self.axes)
        names += [f"force_latency.{_AXES[a]}" for a in self.axes]
        groups += ["contact"] * len(self.axes)
        self.names, self.groups = names, groups

    def pack(self, s: Snapshot) -> np.ndarray:
        """The state vector of a snapshot."""
        parts = [pin.difference(self.model, self.q_ref, s.q), s.v]
        for path, attr in self.attrs:
            parts.append(np.asarray(getattr(_get_part(s.controller, path), attr), dtype=float).reshape(-1))
        assert s.sensor_prev is not None and s.sensor_acc is not None
        parts += [s.sensor_prev[:, self.axes].reshape(-1), s.sensor_acc[:, self.axes].reshape(-1)]
        parts.append((s.friction_prev + s.avee_prev)[self.axes])
        return np.concatenate(parts)

    def unpack(self, x: np.ndarray) -> Snapshot:
        """The operating-point snapshot with the state vector ``x`` written in."""
        s = self.snap
        x = np.asarray(x, dtype=float).reshape(-1)
        nv = self.model.nv
        i = 0
        q = pin.integrate(self.model, self.q_ref, x[i:i + nv])
        i += nv
        v = x[i:i + nv].copy()
        i += nv
        ctrl = _clone(s.controller, self.loop.robot)
        for path, attr in self.attrs:
            obj = _get_part(ctrl, path)
            old = np.asarray(getattr(obj, attr), dtype=float)
            setattr(obj, attr, x[i:i + old.size].reshape(old.shape).copy())
            i += old.size
        assert s.sensor_prev is not None and s.sensor_acc is not None
        prev, acc = s.sensor_prev.copy(), s.sensor_acc.copy()
        na = len(self.axes)
        for arr in (prev, acc):
            k = arr.shape[0] * na
            arr[:, self.axes] = x[i:i + k].reshape(arr.shape[0], na)
            i += k
        lat = s.friction_prev + s.avee_prev
        lat[self.axes] = x[i:i + na]
        i += na
        if i != x.size:
            raise ParameterError("x", x.size, f"a state vector of size {i}")
        return Snapshot(s.step, q, v, ctrl, True, prev, acc, s.rng_state, lat, np.zeros(3))

    def state(self) -> np.ndarray:
        """The operating point's state vector."""
        return self.pack(self.snap)

    def step(self, x: np.ndarray) -> np.ndarray:
        """One control period of ``fbmm.simulate`` from ``x``."""
        _, end = self.loop.run(self.unpack(x), self.dt, record_every=1_000_000)
        return self.pack(end)


# --------------------------------------------------------------------------------------------------
# Scenario-level analysis
# --------------------------------------------------------------------------------------------------
@dataclass
class ModalAnalysis:
    """Modes of a scenario's closed loop about its operating point.

    Attributes:
        modes: the modes (:func:`fbmm.analysis.modes`). a_d: the linearised map. step_map: the map.
        t_op: time of the operating point [s]. scenario: the scenario. residual: ``|Φ(x0) − x0|_∞`` of the
            state components that settle (all but vehicle travel), a measure of how close x0 is to rest.
    """

    modes: list[Mode]
    a_d: np.ndarray
    step_map: ClosedLoopStepMap
    t_op: float
    scenario: Any
    residual: float

    @property
    def trajectory_acceleration(self) -> float:
        """Norm of the desired EE acceleration at ``t_op`` [m/s²]: 0 at an equilibrium or a steady travel."""
        traj = getattr(self.scenario, "trajectory", None)
        if traj is None:
            return 0.0
        return float(np.linalg.norm(traj(self.t_op)[2]))

    def base_mode(self) -> Mode:
        """The mode with the largest base-heave participation (see :func:`base_mode`)."""
        return base_mode(self.modes)

    def table(self, max_frequency_hz: float | None = 100.0) -> str:
        """The mode table (modes above ``max_frequency_hz`` hidden)."""
        sc = self.scenario
        title = (f"closed-loop modes of {sc.name}/{sc.vibration} ({sc.controller_kind}) about t = {self.t_op:g} s, "
                 f"control period {self.step_map.dt:g} s, {len(self.a_d)} states")
        text = format_modes(self.modes, max_frequency_hz=max_frequency_hz, title=title)
        if self.residual > SETTLED_RESIDUAL:
            text += (f"\nnote: the operating point is not at rest (one-step drift {self.residual:.3g}): the run did "
                     "not settle (an unstable loop in a limit cycle?); the modes are those of a point on its orbit")
        if self.trajectory_acceleration > 1e-9:
            text += (f"\nnote: the desired trajectory accelerates at t = {self.t_op:g} s "
                     f"({self.trajectory_acceleration:.3g} m/s²): these are the modes of the frozen-time map, not of "
                     "an equilibrium (pick a --t-op where the trajectory is at rest or travels steadily)")
        return text


def base_mode(mode_list: Sequence[Mode]) -> Mode:
    """The base mode: the mode (below 100 Hz) with the largest base-heave participation."""
    return find_mode(mode_list, "base heave", max_frequency_hz=100.0)


def scenario_modes(scenario: Any, *, t_op: float | None = None, eps: float = 1e-6) -> ModalAnalysis:
    """Run ``scenario`` to ``t_op`` (default: its duration) and linearise its closed loop there."""
    loop = ClosedLoop.from_scenario(scenario)
    t_op = scenario.duration if t_op is None else float(t_op)
    _, snap = loop.run(loop.initial(), t_op, record_every=1_000_000)
    return modes_at(loop, snap, scenario, eps=eps)


def modes_at(loop: ClosedLoop, snap: Snapshot, scenario: Any, *, eps: float = 1e-6) -> ModalAnalysis:
    """Linearise ``loop`` about the snapshot ``snap`` (``scenario`` only labels the result)."""
    smap = ClosedLoopStepMap(loop, snap)
    x0 = smap.state()
    a_d = linearise(smap, x0, eps)
    drift = smap.step(x0) - x0
    travel = [i for i, g in enumerate(smap.groups) if g == "vehicle" and smap.names[i].startswith("dq:")]
    settle = np.delete(drift, travel)
    return ModalAnalysis(modes(a_d, smap.dt, smap.names, smap.groups), a_d, smap, snap.step * loop.dt, scenario,
                         float(np.max(np.abs(settle))))


def analyse(name: str, vibration: str = "none", controller: str = "smic", *, t_op: float | None = None,
            eps: float = 1e-6, **overrides: Any) -> ModalAnalysis:
    """:func:`scenario_modes` of ``load_scenario(name, vibration, controller, **overrides)``."""
    from sims.scenario import load_scenario

    return scenario_modes(load_scenario(name, vibration, controller, **overrides), t_op=t_op, eps=eps)


@dataclass(frozen=True)
class LocusPoint:
    """One point of a root locus: the gain scale, the base mode there, and how the operating point was found.

    ``settled`` is True when the operating point is the end of a nonlinear run at this scale that came to rest
    (one-step drift below :data:`SETTLED_RESIDUAL`); False when that run diverged or never settled (an unstable
    closed loop has no state to run to) and the operating point is the one of the controller switched off
    (scale 0) with this scale's gains swapped in — exact up to the small change of the equilibrium with the
    K_P term.
    """

    scale: float
    mode: Mode
    settled: bool = True
    stable: bool = True

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"scale": self.scale, "settled": self.settled, "stable": self.stable, **self.mode.to_dict()}


def _scaled(vibration: str, scale: float) -> dict[str, float]:
    if vibration not in GAIN_NAMES:
        raise ParameterError("vibration", vibration, f"one of {sorted(GAIN_NAMES)} (the controllers with gains)")
    if not math.isfinite(scale) or scale < 0:
        raise ParameterError("scale", scale, "a gain scale >= 0")
    return {n: g * scale for n, g in zip(GAIN_NAMES[vibration], PAPER_GAINS[vibration], strict=True)}


class _GainStudy:
    """Modal analyses of one scenario as the AVCB/AVEE gains scale (shared fallback operating point)."""

    def __init__(self, scenario: str, vibration: str, controller: str, t_op: float | None,
                 overrides: dict[str, Any]) -> None:
        from sims.scenario import load_scenario

        _scaled(vibration, 1.0)
        for key in GAIN_NAMES[vibration]:
            if key in overrides:
                raise ParameterError(key, overrides[key], f"not set: the study scales {GAIN_NAMES[vibration]}")
        self.load = lambda s: load_scenario(scenario, vibration, controller, **{**overrides, **_scaled(vibration, s)})
        self.load(0.0)  # validate the names before any run
        self.vibration, self.t_op = vibration, t_op
        self._ref: tuple[ClosedLoop, Snapshot] | None = None

    def at(self, scale: float) -> tuple[ModalAnalysis, bool]:
        sc = self.load(scale)
        try:
            ma = scenario_modes(sc, t_op=self.t_op)
            if ma.residual <= SETTLED_RESIDUAL:
                return ma, True
        except fbmm.SimulationDiverged:
            pass
        # No settled state at this scale (divergence, or a limit cycle that never comes to rest).
        if self._ref is None:
            ref = self.load(0.0)
            loop = ClosedLoop.from_scenario(ref)
            _, snap = loop.run(loop.initial(), ref.duration if self.t_op is None else self.t_op,
                               record_every=1_000_000)
            self._ref = (loop, snap)
        loop, snap = self._ref
        ctrl = _clone(snap.controller, loop.robot)
        gains = VibrationGains(*(g * scale for g in PAPER_GAINS[self.vibration]))
        cls = AVCB if self.vibration == "avcb" else AVEE
        for _, part in _parts(ctrl):
            if isinstance(part, cls):
                part.gains = gains
        return modes_at(loop, replace(snap, controller=ctrl), sc), False


def root_locus(scenario: str, vibration: str, scales: Sequence[float], *, controller: str = "smic",
               t_op: float | None = None, **overrides: Any) -> list[LocusPoint]:
    """Base-mode eigenvalue as the ``vibration`` (AVCB / AVEE) gains scale from the paper's.

    Every gain (K_I, K_D, K_P) of the controller is multiplied by the scale (0 = the controller off; 1 = the
    paper's). Each point is a fresh run to the operating point and a linearisation there (see
    :class:`LocusPoint` for scales whose closed loop diverges).
    """
    study = _GainStudy(scenario, vibration, controller, t_op, overrides)
    out = []
    for s in scales:
        ma, settled = study.at(float(s))
        out.append(LocusPoint(float(s), ma.base_mode(), settled, all(m.stable for m in ma.modes)))
    return out


def smallest_scale(zeta: Callable[[float], float], zeta_target: float, *, hi: float = 10.0, n_scan: int = 10,
                   xtol: float = 1e-3) -> float:
    """Smallest ``s`` in [0, ``hi``] with ``zeta(s) >= zeta_target``: a scan in ``n_scan`` steps, then brentq.

    Raises:
        ParameterError: the target is not reached up to ``hi``.
    """
    if not 0.0 < zeta_target <= 1.0:
        raise ParameterError("zeta_target", zeta_target, "a damping ratio in (0, 1]")
    lo, z_lo = 0.0, zeta(0.0)
    if z_lo >= zeta_target:
        return 0.0
    for s in np.linspace(0.0, hi, n_scan + 1)[1:]:
        z_s = zeta(float(s))
        if z_s >= zeta_target:
            return float(optimize.brentq(lambda x: zeta(x) - zeta_target, lo, float(s), xtol=xtol))
        lo = float(s)
    raise ParameterError("zeta_target", zeta_target, f"a damping ratio reached for a scale up to {hi:g} "
                         f"(at {hi:g}: zeta = {z_s:.3f})")


def smallest_gain_scale(scenario: str, vibration: str, zeta_target: float, *, controller: str = "smic",
                        hi: float = 10.0, xtol: float = 1e-3, t_op: float | None = None,
                        **overrides: Any) -> float:
    """The smallest gain scale in [0, ``hi``] at which the base mode reaches damping ratio ``zeta_target``.

    ``scipy.optimize.brentq`` on ``ζ(scale) − ζ_target`` between 0 and the first point of a coarse scan (in
    steps of ``hi``/10) where the target is reached (:func:`smallest_scale`), so the root found is the
    smallest one up to the scan's resolution of non-monotone stretches.

    Raises:
        ParameterError: a bad target, or the target is not reached for any scale up to ``hi``.
    """
    study = _GainStudy(scenario, vibration, controller, t_op, overrides)
    return smallest_scale(lambda s: study.at(s)[0].base_mode().damping_ratio, zeta_target, hi=hi, xtol=xtol)


def stability_limit(scenario: str, vibration: str, *, controller: str = "smic", hi: float = 10.0,
                    xtol: float = 1e-3, t_op: float | None = None, **overrides: Any) -> float | None:
    """The smallest gain scale in [0, ``hi``] at which the closed loop loses stability (spectral radius 1).

    ``brentq`` on ``max|μ| − 1`` (continuous in the gains) after a scan in steps of ``hi``/10; None when the loop
    is stable up to ``hi``. Raises ParameterError if it is unstable already at scale 0.
    """
    study = _GainStudy(scenario, vibration, controller, t_op, overrides)

    def margin(s: float) -> float:
        ma = study.at(s)[0]
        return max(abs(m.multiplier) for m in ma.modes) - 1.0

    lo = 0.0
    if margin(lo) >= 0:
        raise ParameterError("scenario", scenario, "a closed loop that is stable with the controller off")
    for s in np.linspace(0.0, hi, 11)[1:]:
        if margin(float(s)) >= 0:
            return float(optimize.brentq(margin, lo, float(s), xtol=xtol))
        lo = float(s)
    return None


def plot_root_locus(points: Sequence[LocusPoint], path: str | Path, *, title: str = "") -> Path:
    """Plot the base-mode eigenvalues of a root locus in the complex plane (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lam = np.array([p.mode.eigenvalue for p in points])
    sc = np.array([p.scale for p in points])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax.plot(lam.real, lam.imag, "-", color="0.6", lw=1)
    h = ax.scatter(lam.real, lam.imag, c=sc, cmap="viridis", zorder=3)
    ax.scatter(lam.real, -lam.imag, c=sc, cmap="viridis", marker="x", zorder=3)
    bad = np.array([not p.stable for p in points])
    if bad.any():
        ax.scatter(lam.real[bad], lam.imag[bad], s=140, facecolors="none", edgecolors="red", zorder=4,
                   label="closed loop unstable (another mode)")
        ax.legend(fontsize=8, loc="lower left")
    fig.colorbar(h, ax=ax, label="gain scale (x paper)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("Re λ [1/s]")
    ax.set_ylabel("Im λ [rad/s]")
    ax.set_title(title or "base-mode root locus")
    ax.grid(True, alpha=0.3)
    ax2.plot(sc, [p.mode.damping_ratio for p in points], "o-", label="damping ratio ζ")
    ax2.set_xlabel("gain scale (x paper)")
    ax2.set_ylabel("ζ")
    ax3 = ax2.twinx()
    ax3.plot(sc, [p.mode.frequency_hz for p in points], "s--", color="C1", label="f_n [Hz]")
    ax3.set_ylabel("natural frequency [Hz]", color="C1")
    if bad.any():
        ax2.axvspan(float(sc[bad].min()), float(sc.max()), color="red", alpha=0.08, label="closed loop unstable")
        ax2.legend(fontsize=8, loc="best")
    ax2.grid(True, alpha=0.3)
    ax2.set_title("base mode vs gain scale")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class ModeCheck:
    """Base mode predicted by the linearisation against a damped-sinusoid fit to a nonlinear run."""

    predicted: Mode
    fit: DampedSinusoid
    amplitude: float

    @property
    def decay_error(self) -> float:
        """Relative error of the decay rate."""
        return abs(self.fit.decay_rate - self.predicted.decay_rate) / self.predicted.decay_rate

    @property
    def frequency_error(self) -> float:
        """Relative error of the ringing frequency."""
        w = abs(self.predicted.eigenvalue.imag)
        return abs(self.fit.omega - w) / w


def validate_base_mode(ma: ModalAnalysis, *, amplitude: float = 1e-4, duration: float = 1.0,
                       mode: Mode | None = None, coordinate: str | None = None) -> ModeCheck:
    """Excite a mode in the nonlinear closed loop and fit a damped sinusoid to one coordinate.

    The operating state is perturbed along the real part of the mode's eigenvector (default: the base mode),
    scaled so the observed ``coordinate`` (a name of ``robot.q_names``; default the base heave: ``y`` planar,
    ``z_b`` spatial) starts ``amplitude`` off; the fit is to the tangent-space difference
    (``pin.difference``) between the perturbed and the unperturbed nonlinear runs (both exact ``fbmm.simulate``
    runs from the snapshot).
    """
    md = mode or ma.base_mode()
    if not md.oscillatory:
        raise SimulationError(f"the mode is not oscillatory (zeta = {md.damping_ratio:.3f}); nothing rings")
    smap = ma.step_map
    robot = smap.loop.robot
    coord = coordinate or _heave_name(robot)
    if coord not in robot.q_names:
        raise ParameterError("coordinate", coord, f"one of {robot.q_names}")
    iv = robot.q_names.index(coord)
    iy = smap.names.index("dq:" + coord)
    vec = md.vector * np.exp(-1j * np.angle(md.vector[iy]))  # its entry of the observed coordinate made real
    dx = np.real(vec) / np.real(vec[iy]) * amplitude
    x0 = smap.state()
    r_p, _ = smap.loop.run(smap.unpack(x0 + dx), duration)
    r_n, _ = smap.loop.run(smap.unpack(x0), duration)
    model = robot.model
    y = np.array([pin.difference(model, qn, qp)[iv] for qp, qn in zip(r_p.q, r_n.q, strict=True)])
    fit = fit_damped_sinusoid(r_p.t, y, guess=(md.decay_rate, abs(md.eigenvalue.imag)))
    return ModeCheck(md, fit, amplitude)


def _heave_name(robot: Robot) -> str:
    return "z_b" if robot.root == "free_flyer" else robot.q_names[int(robot.flexible[0])]


def format_locus(points: Sequence[LocusPoint]) -> str:
    """A text table of a root locus."""
    lines = [f"{'scale':>6} {'Re(lam) 1/s':>12} {'Im(lam) rad/s':>13} {'f_n [Hz]':>9} {'zeta':>7}  label"]
    for p in points:
        m = p.mode
        lines.append(f"{p.scale:6.2f} {m.eigenvalue.real:12.3f} {m.eigenvalue.imag:13.3f} {m.frequency_hz:9.3f} "
                     f"{m.damping_ratio:7.3f}  {m.label}")
    return "\n".join(lines)
