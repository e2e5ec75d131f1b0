"""The semi-implicit (symplectic) Euler simulator (DESIGN §4).

Each step at time ``t_k``:

1. kinematics of ``(q_k, v_k)`` (one ``forwardKinematics`` + frame placements + joint Jacobians);
2. passive force elements (suspension, tyres) and the surfaces' normal penalty forces;
3. accelerometers updated; every ``control_period`` the controller gets a :class:`Measurement` and
   returns a :class:`Command`, held until the next call;
4. actuation ``τ`` on the actuated coordinates and the active actuators (AVCB, AVEE);
5. ``a_free = ABA(q, v, τ_total)``; Coulomb friction solved implicitly per surface with ``M⁻¹``
   (:meth:`PlaneContact.friction`), ``a = a_free + M⁻¹ Jᵀ f_t``;
6. ``v_{k+1} = v_k + dt·a``, ``q_{k+1} = pin.integrate(q_k, v_{k+1}·dt)``.

The force sensor a controller sees at step k reads the normal force at step k plus the friction and
AVEE forces applied over step k−1 (one step of sensor latency, since friction at k depends on the
command at k).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm import __version__
from fbmm.controller import Command, Controller
from fbmm.errors import ParameterError, SimulationDiverged, SimulationError
from fbmm.forces import Actuator, ForceElement, PlaneContact, PointActuator
from fbmm.result import Result
from fbmm.robot import Robot
from fbmm.sensors import Sensors
from fbmm.validation import check_positive

__all__ = ["simulate", "make_avee", "stability_estimate", "StabilityWarning"]


#: Largest number of integration steps of one run, and of recorded samples (memory bound, ~1 GB of logs).
MAX_STEPS = 100_000_000
MAX_RECORDS = 2_000_000


class StabilityWarning(UserWarning):
    """``dt`` is above the explicit-stability estimate of a stiff element (:func:`stability_estimate`)."""

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def make_avee(surface: PlaneContact, frame: str) -> PointActuator:
    """The AVEE actuator: a force between ``frame`` and ``surface`` along its normal, only in contact."""
    return PointActuator([frame], gate=surface, name="avee")


def _check_state(robot: Robot, q0: Any, v0: Any) -> tuple[np.ndarray, np.ndarray]:
    model = robot.model
    q = robot.q0.copy() if q0 is None else np.array(q0, dtype=float).reshape(-1)
    v = robot.v0.copy() if v0 is None else np.array(v0, dtype=float).reshape(-1)
    if q.shape != (model.nq,):
        raise ParameterError("q0", q0, f"a vector of nq = {model.nq} numbers")
    if v.shape != (model.nv,):
        raise ParameterError("v0", v0, f"a vector of nv = {model.nv} numbers")
    if not np.all(np.isfinite(q)):
        raise ParameterError("q0", q0, "finite numbers")
    if not np.all(np.isfinite(v)):
        raise ParameterError("v0", v0, "finite numbers")
    if robot.root == "free_flyer":
        quat = q[3:7]
        nrm = float(np.linalg.norm(quat))
        if abs(nrm - 1.0) > 1e-6:
            raise ParameterError("q0", q0, "a unit quaternion in q0[3:7] (free-flyer base)")
    return q, v


def simulate(robot: Robot, q0: np.ndarray | None = None, v0: np.ndarray | None = None, duration: float = 1.0,
             dt: float = 1e-3, controller: Controller | None = None,
             surface: PlaneContact | Sequence[PlaneContact] | None = None, *,
             sensors: Sensors | None = None, control_period: float | None = None, record_every: int = 1,
             avee: bool = True, progress: Callable[[float], None] | None = None,
             meta: dict[str, Any] | None = None, max_penetration: float = 0.1, max_kinetic_energy: float = 1e5,
             observer: Callable[[float, np.ndarray], None] | None = None) -> Result:
    """Simulate ``robot`` from ``(q0, v0)`` for ``duration`` seconds.

    Args:
        robot: the robot (its force elements and actuators are applied).
        q0, v0: initial state (default: ``robot.q0``, ``robot.v0``).
        duration: simulated time [s], > 0.
        dt: integration step [s], in (0, 0.1].
        controller: an object following :class:`~fbmm.controller.Controller` (None: passive robot).
        surface: one or more :class:`~fbmm.forces.PlaneContact`; the first one carries the AVEE actuator.
        sensors: the sensor suite (default: noise-free, 50 Hz accelerometer filter).
        control_period: controller period [s], a multiple of ``dt`` (default ``dt``).
        record_every: keep every n-th sample (the last one always).
        avee: add the AVEE actuator on the first surface.
        progress: called with the fraction done (0..1) about 100 times per run.
        meta: extra metadata stored in the result (the scenario, ...).
        max_penetration: a penetration deeper than this [m] is reported as divergence.
        max_kinetic_energy: a kinetic energy above this [J] is reported as divergence (energy blow-up;
            the default is ~60× the energy of the 35 kg spatial robot moving at 10 m/s).
        observer: called with ``(t, q)`` at every recorded sample (live views).

    Returns:
        the :class:`~fbmm.result.Result`.

    Raises:
        ParameterError: a bad argument (named).
        SimulationDiverged: non-finite state or runaway penetration; ``.result`` holds the samples so far.
    """
    duration = check_positive("duration", duration, "s")
    max_penetration = check_positive("max_penetration", max_penetration, "m")
    max_kinetic_energy = check_positive("max_kinetic_energy", max_kinetic_energy, "J")
    dt = check_positive("dt", dt, "s")
    if dt > 0.1 or dt < 1e-6:
        raise ParameterError("dt", dt, "a step in [1e-06, 0.1] s")
    if dt > duration:
        raise ParameterError("dt", dt, f"a step no longer than duration = {duration:g} s")
    if isinstance(record_every, bool) or not isinstance(record_every, int | np.integer) or record_every < 1:
        raise ParameterError("record_every", record_every, "an integer >= 1")
    q, v = _check_state(robot, q0, v0)
    n_steps = int(round(duration / dt))
    if n_steps > MAX_STEPS:
        raise ParameterError("duration", duration, f"at most {MAX_STEPS:.0e} steps: duration <= "
                             f"{MAX_STEPS * dt:g} s at dt = {dt:g} s")
    if n_steps // record_every > MAX_RECORDS:
        raise ParameterError("record_every", record_every, f"an integer >= {n_steps // MAX_RECORDS + 1} "
                             f"(at most {MAX_RECORDS:.0e} recorded samples)")
    ctrl_every = 1
    if control_period is not None:
        control_period = check_positive("control_period", control_period, "s")
        if control_period > duration:
            raise ParameterError("control_period", control_period, f"a period <= duration = {duration:g} s")
        ratio = control_period / dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ParameterError("control_period", control_period, f"a whole multiple of dt = {dt:g} s")
        ctrl_every = int(round(ratio))
    surfaces: list[PlaneContact] = [] if surface is None else \
        [surface] if isinstance(surface, PlaneContact) else list(surface)
    for s in surfaces:
        if not isinstance(s, PlaneContact):
            raise ParameterError("surface", s, "a PlaneContact or a sequence of them")
        s.bind(robot)
    model = robot.model
    data = model.createData()
    passive: list[ForceElement] = [*robot.force_elements, *surfaces]
    actuators: dict[str, Actuator] = dict(robot.actuators)
    avee_act: PointActuator | None = None
    if surfaces and avee:
        avee_act = make_avee(surfaces[0], robot.ee_frame)
        avee_act.bind(robot)
        actuators["avee"] = avee_act
    zero3 = np.zeros(3)
    _warn_if_unstable(robot, q, surfaces, dt)
    sensors = sensors or Sensors()
    accel_frames = [robot.ee_frame_id] + [robot.frame_id(f) for f in robot.suspension_frames]
    sensors.reset(len(accel_frames), dt)
    ee_id = robot.ee_frame_id
    mask = np.zeros(model.nv)
    mask[robot.actuated] = 1.0

    rec_idx = list(range(0, n_steps + 1, record_every))
    if rec_idx[-1] != n_steps:
        rec_idx.append(n_steps)
    n_rec = len(rec_idx)
    logs: dict[str, np.ndarray] = {
        "t": np.zeros(n_rec), "q": np.zeros((n_rec, model.nq)), "v": np.zeros((n_rec, model.nv)),
        "a": np.zeros((n_rec, model.nv)), "tau": np.zeros((n_rec, model.nv)),
        "ee_position": np.zeros((n_rec, 3)), "ee_velocity": np.zeros((n_rec, 3)),
        "contact_normal_force": np.zeros(n_rec), "contact_friction": np.zeros((n_rec, 3)),
        "contact_force": np.zeros((n_rec, 3)), "ee_force_sensor": np.zeros((n_rec, 3)),
    }
    for el in passive:
        for ch, val in el.values.items():
            logs[f"force.{el.name}.{ch}"] = np.zeros((n_rec, *np.shape(val)))
    for name, act in actuators.items():
        logs[f"active.{name}"] = np.zeros((n_rec, act.size))

    command = Command(tau=np.zeros(model.nv))
    tau_p = np.zeros(model.nv)
    last_friction = np.zeros(3)
    point_vel = np.zeros((len(accel_frames), 3))
    next_record = 0
    progress_every = max(1, n_steps // 100)
    base_meta = {
        "fbmm_version": __version__, "robot": robot.name, "robot_params": robot.params, "urdf": robot.urdf,
        "root": robot.root, "q_names": robot.q_names, "ee_frame": robot.ee_frame, "dt": dt,
        "duration": duration, "control_period": ctrl_every * dt, "record_every": record_every,
        "arm_coordinates": [robot.q_names[i] for i in robot.arm],
        "controller": repr(controller) if controller is not None else None,
        "surfaces": [{"name": s.name, "point": s.point.tolist(), "normal": s.normal.tolist(),
                      "stiffness": s.stiffness, "damping": s.damping, "mu": s.mu} for s in surfaces],
        "actuators": sorted(actuators),
        "sensors": {"noise": vars(sensors.noise), "seed": sensors.seed, "accel_cutoff": sensors.accel_cutoff},
        **(meta or {}),
    }

    def partial(k_rec: int, status: str) -> Result:
        arrays = {key: val[:k_rec] for key, val in logs.items()}
        return Result(arrays, {**base_meta, "status": status})

    k, t = 0, 0.0
    try:
        # Overflow or an invalid operation anywhere in a step (controller included) is a divergence, not a
        # warning followed by NaNs.
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            for k in range(n_steps + 1):
                t = k * dt
                pin.forwardKinematics(model, data, q, v)
                pin.updateFramePlacements(model, data)
                pin.computeJointJacobians(model, data)  # from the placements above: one kinematic pass per step
                tau_p[:] = 0.0
                for el in passive:
                    el.compute(model, data, q, v, t, tau_p)
                for i, fid in enumerate(accel_frames):
                    point_vel[i] = pin.getFrameVelocity(model, data, fid, RF).linear
                sensors.update(point_vel)
                surface_force = surfaces[0].values["force"] if surfaces else np.zeros(3)
                if controller is not None and k % ctrl_every == 0:
                    avee_force = avee_act.values["force"][0] * avee_act.direction if avee_act is not None else zero3
                    sensor_force = surface_force + last_friction + avee_force
                    meas = sensors.measure(t, q, v, sensor_force, bool(surfaces and surfaces[0].in_contact), model)
                    if k == 0:
                        controller.reset(robot, meas)
                    command = controller(t, meas)
                    for name in command.active:
                        if name not in actuators:
                            raise SimulationError(f"controller commands actuator {name!r}, which this run does not "
                                                  f"have (actuators: {sorted(actuators)})")
                # np.where, not mask * tau: entries of unactuated coordinates are ignored (Command's contract), even
                # a NaN there (0 * NaN would be NaN).
                applied = np.where(mask > 0.0, command.tau, 0.0)
                tau_total = tau_p + applied
                for name, act in actuators.items():
                    act.set_command(command.active.get(name))
                    act.compute(model, data, q, v, t, tau_total)
                a = pin.aba(model, data, q, v, tau_total)
                friction_on = [s for s in surfaces if s.in_contact and s.mu > 0.0]
                last_friction = np.zeros(3)
                if friction_on:
                    minv = pin.computeMinverse(model, data, q)
                    minv = np.triu(minv) + np.triu(minv, 1).T
                    for s in friction_on:
                        f = s.friction(v, a, minv, dt)
                        if f is not None:
                            a = a + minv @ (s.jacobian.T @ f)
                            if s is surfaces[0]:
                                last_friction = f
                if k == rec_idx[next_record]:
                    r = next_record
                    logs["t"][r] = t
                    logs["q"][r] = q
                    logs["v"][r] = v
                    logs["a"][r] = a
                    logs["tau"][r] = applied
                    logs["ee_position"][r] = data.oMf[ee_id].translation
                    logs["ee_velocity"][r] = pin.getFrameVelocity(model, data, ee_id, RF).linear
                    if surfaces:
                        s0 = surfaces[0]
                        logs["contact_normal_force"][r] = s0.values["normal_force"][0]
                        logs["contact_friction"][r] = s0.values["friction"]
                        logs["contact_force"][r] = s0.values["force"]
                        avee_now = avee_act.values["force"][0] * avee_act.direction if avee_act is not None else zero3
                        logs["ee_force_sensor"][r] = s0.values["force"] + avee_now
                    for el in passive:
                        for ch, val in el.values.items():
                            logs[f"force.{el.name}.{ch}"][r] = val
                    for name, act in actuators.items():
                        logs[f"active.{name}"][r] = act.values["force"]
                    for key, signal in command.info.items():
                        lk = f"info.{key}"
                        if lk not in logs:
                            logs[lk] = np.zeros((n_rec, *np.shape(signal)))
                        logs[lk][r] = signal
                    next_record += 1
                    if observer is not None:
                        observer(t, q)
                if progress is not None and (k % progress_every == 0 or k == n_steps):
                    progress(k / n_steps)
                if k == n_steps:
                    break
                v = v + dt * a
                q = pin.integrate(model, q, v * dt)
                bad = _first_bad(q, v)
                if bad is not None:
                    name = robot.q_names[bad] if bad < len(robot.q_names) else f"index {bad}"
                    raise SimulationDiverged(f"state became non-finite at t = {t + dt:.6g} s (step {k + 1}) "
                                             f"in coordinate {name!r}", time=t + dt, step=k + 1, coordinate=name,
                                             result=partial(next_record, "diverged"))
                kinetic = pin.computeKineticEnergy(model, data, q, v)
                if not kinetic <= max_kinetic_energy:
                    raise SimulationDiverged(
                        f"kinetic energy {kinetic:.3g} J exceeds max_kinetic_energy = {max_kinetic_energy:g} J at "
                        f"t = {t + dt:.6g} s (step {k + 1}); fastest coordinate "
                        f"{robot.q_names[int(np.argmax(np.abs(v)))]!r}", time=t + dt, step=k + 1,
                        coordinate=robot.q_names[int(np.argmax(np.abs(v)))], result=partial(next_record, "diverged"))
                for s in surfaces:
                    depth = s.penetration(data.oMf[s.frame_id].translation)
                    if depth > max_penetration:
                        raise SimulationDiverged(
                            f"penetration into {s.name!r} of {depth:.3g} m exceeds max_penetration = "
                            f"{max_penetration:g} m at t = {t:.6g} s (step {k})", time=t, step=k, coordinate=s.name,
                            result=partial(next_record, "diverged"))
    except FloatingPointError as exc:
        raise SimulationDiverged(f"floating-point {exc} at t = {t:.6g} s (step {k})", time=t, step=k,
                                 coordinate=None, result=partial(next_record, "diverged")) from exc
    return Result(logs, {**base_meta, "status": "ok"})


def stability_estimate(robot: Robot, q: np.ndarray, surfaces: Sequence[PlaneContact] = ()) -> dict[str, float]:
    """Largest stable step [s] of symplectic Euler for each stiff element: ``2/ω`` with ``ω = sqrt(k/m_eff)``.

    ``m_eff`` is the inverse of the element's direction through ``M⁻¹`` at ``q`` (joint: the joint's entry of
    ``M⁻¹``; tyre or surface: ``1/(dᵀ J M⁻¹ Jᵀ d)`` along the force direction ``d``); ``k`` is the
    suspension stiffness, the tyre's ``K2`` (its small-compression stiffness) or the wall stiffness.
    """
    from fbmm.forces import LinearSuspension, Tyre

    model = robot.model
    data = model.createData()
    minv = pin.computeMinverse(model, data, q)
    minv = np.triu(minv) + np.triu(minv, 1).T
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    out: dict[str, float] = {}

    def limit(k: float, inv_mass: float) -> float:
        return 2.0 / np.sqrt(k * inv_mass) if inv_mass > 0 else np.inf

    for el in robot.force_elements:
        if isinstance(el, LinearSuspension):
            out[el.name] = limit(el.k, minv[el.iv, el.iv])
        elif isinstance(el, Tyre):
            jz = pin.getFrameJacobian(model, data, el.frame_id, RF)[2]
            out[el.name] = limit(el.K2, float(jz @ minv @ jz))
    for srf in surfaces:
        jn = srf.normal @ pin.getFrameJacobian(model, data, srf.frame_id, RF)[:3]
        out[srf.name] = limit(srf.stiffness, float(jn @ minv @ jn))
    return out


def _warn_if_unstable(robot: Robot, q: np.ndarray, surfaces: Sequence[PlaneContact], dt: float) -> None:
    limits = stability_estimate(robot, q, surfaces)
    if not limits:
        return
    name = min(limits, key=lambda k: limits[k])
    if dt > limits[name]:
        warnings.warn(f"dt = {dt:g} s is above the stability estimate {limits[name]:.3g} s of the stiffest "
                      f"element {name!r}; the run is likely to diverge", StabilityWarning, stacklevel=3)


def _first_bad(q: np.ndarray, v: np.ndarray) -> int | None:
    if np.all(np.isfinite(v)) and np.all(np.isfinite(q)):
        return None
    bad_v = np.flatnonzero(~np.isfinite(v))
    return int(bad_v[0]) if bad_v.size else int(np.flatnonzero(~np.isfinite(q))[0])


