"""The metrics of a run (docs/design.md §7, issue 9), computed from a :class:`~fbmm.result.Result`.

One implementation used by every report (``fbmm run``, ``fbmm compare``, sweeps). Every number is measured
in the simulated world from the recorded state, over the window its name says; a controller's own signal
is reported under a name that says so. Definitions:

* ``contact_onset_s``: first time the normal contact force exceeds 0. The **contact phase** is every sample
  at or after the onset, the **approach** every sample before it (the whole run when there is no contact).
  Peaks and windows are reported per phase and named so: the paper's comparisons are about the contact, and
  a whole-run peak is often an approach sample (AVCB answering the arm's acceleration, the joint torque of
  the gravity hold at t = 0).
* settling (``base_*``, ``contact_force_*``, ``base_vibration_*``): :func:`fbmm.metrics.settling` after the
  onset: ``<name>_settling_time_s`` is the last time that ``|signal − final|`` exceeds 5 % of its largest
  deviation after the onset (final = mean of the last 0.25 s), measured from t = 0, **or None when the
  signal has not settled** (it leaves the band during the hold at the end of the record: the longest of
  0.5 s, the last 10 % of the contact phase and one period of the signal's slowest mode); ``<name>_settled``
  says which (None without contact), ``<name>_settling_residual`` is the largest deviation over the hold as a
  fraction of the largest one (settled ⇔ ≤ 0.05) and ``<name>_settling_hold_s`` the hold. The slowest mode's
  period is :func:`fbmm.metrics.dominant_period` of the signal after the onset; for the base vibration, an RMS
  over points that doubles the frequency of an oscillation about zero, the longest of the points' own. The
  base signal is the suspension deflection ``y`` (planar) or the heave ``z_b``
  (free flyer); the contact force the normal force; the base vibration the RMS over the suspension points
  of their heights about the quasi-static equilibrium (below). ``time_resolution_s`` is the sample spacing:
  the resolution of every time metric (no interpolation between samples).
* **Active force** ``Σ_i |F_i|`` over every actuator point (:attr:`fbmm.Result.active_force`, the curve of
  the figures too; one point for AVEE and planar AVCB, four for spatial AVCB):
  ``peak_active_force_contact_N`` / ``peak_active_force_approach_N``: its largest value in each phase (None
  for an empty phase); ``active_window_contact_s``: the first and last contact-phase sample at which it
  exceeds 5 % of its contact-phase peak (None when it is zero in contact); ``active_window_whole_run_s``: the
  same over the whole run against the whole-run peak (it shows an actuator that also acts in the approach).
  No whole-run peak is reported: it is the larger of the two phase peaks.
* ``contact_force_steady_N``: mean normal force over the last 0.5 s; ``..._error_N`` minus F_d.
* **Tracking, in the world.** The EE error is ``e = p_EE − x_d``: ``p_EE`` the world EE position the
  simulator recorded (``ee_position``, on the task's world rows ``meta['task_rows']``), ``x_d`` the desired
  position (``info.x_d``: the controller's trajectory evaluated at the sample time, used only at the samples
  where the controller ran; every scenario runs it at every sample). With ``n`` the pushing direction (minus
  the first surface's normal) the error splits into ``e_n = e·n`` and the tangential part ``e_t = e − e_n n``:

  - ``ee_normal_steady_error_m``: mean of ``e_n`` over the last 0.5 s (positive = deeper than desired);
  - ``ee_tangential_rms_error_m`` / ``ee_tangential_max_error_m``: RMS / largest ``|e_t|`` over the contact
    phase (the tracking error: where the EE is against where it should be *now*);
  - ``ee_path_rms_error_m`` / ``ee_path_max_error_m``: RMS / largest distance, in the surface's tangent plane,
    of the EE from the desired path of the contact phase (the polyline of ``x_d`` over the contact phase,
    :func:`fbmm.metrics.path_distance`): where the EE is against where the path is, whenever it gets there
    (for a circle on a wall: the distance from the circle; for a line: from the line).
  - ``controller_tangential_rms_error_rigid_base_m``: the same RMS of the *controller's own* error signal
    ``info.e``, reported only when it is not the world error: with ``task_feedback = slow`` the controller
    measures the EE as if the base were rigid at its static equilibrium, so this number says how well the arm
    tracks relative to that ideal base, not where the EE is (None otherwise).
* ``peak_joint_torque_contact_Nm`` / ``peak_joint_torque_approach_Nm``: largest |τ| over the arm joints
  (``meta['arm_coordinates']``) in each phase; per joint in ``peak_joint_torques_contact_Nm`` /
  ``peak_joint_torques_approach_Nm``.
* ``peak_contact_force_N``: largest normal contact force; ``peak_friction_force_N``: largest |friction| on
  the EE (both zero outside contact, so these are contact-phase peaks).
* ``gains``: the gains of the case, from the scenario's metadata (None outside scenarios).
* **Base: vibration and drift**, after contact (t ≥ onset), at the base's suspension points
  (``robot.suspension_frames``: the four tyre points of a tyre base, the suspended body of the planar model),
  their world heights from forward kinematics of the recorded ``q``:

  - ``base_vibration_rms_after_contact_m``: RMS over time of the RMS over the points of their height about the
    **quasi-static equilibrium of the current arm configuration**: for each sample, the base pose
    :meth:`fbmm.Robot.static_equilibrium` gives with every non-flexible coordinate (arm, base drive) held at
    that sample and the surface's recorded force on the EE (``contact_force``) as a constant load; actuator
    forces are left out (they are the control being measured). The equilibrium is solved every
    :data:`EQUILIBRIUM_EVERY` = 5 ms and interpolated by a cubic spline (tested to 1e-4 of the RMS against a
    solve at every sample). What remains is the base's dynamic response: its modes ringing and its response to
    the arm's accelerations; the base's quasi-static tilt as the arm changes pose is removed.
    ``base_vibration_max_after_contact_m``: the largest such deviation of any point;
  - ``base_deviation_from_final_rms_after_contact_m``: the same RMS about the points' final heights (mean of
    the last 0.25 s): vibration *plus* quasi-static drift (the metric that was called base vibration before);
  - free-flyer bases also: ``base_{heave,roll,pitch}_vibration_rms_after_contact_{m,rad}`` (about the
    equilibrium) and ``base_{heave,roll,pitch}_deviation_from_final_rms_after_contact_{m,rad}``; roll and pitch
    are the ZYX Euler angles of the base quaternion.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.linalg import null_space
from scipy.spatial.transform import Rotation

from fbmm import metrics as m
from fbmm.errors import FbmmError

if TYPE_CHECKING:
    from fbmm.result import Result

__all__ = ["run_metrics", "settling_metrics", "rounded", "format_metric", "METRIC_KEYS", "BASE_KEYS",
           "FREE_FLYER_KEYS", "EQUILIBRIUM_EVERY"]

#: Keys of the base metrics of every run (None without contact or without a flexible base).
BASE_KEYS: tuple[str, ...] = (
    "base_vibration_rms_after_contact_m",
    "base_vibration_max_after_contact_m",
    "base_vibration_settling_time_s",
    "base_vibration_settled",
    "base_vibration_settling_residual",
    "base_vibration_settling_hold_s",
    "base_deviation_from_final_rms_after_contact_m",
)
#: Keys of the metrics of every run (None where a metric does not apply, e.g. no contact).
METRIC_KEYS: tuple[str, ...] = (
    "contact_onset_s",
    "peak_active_force_contact_N",
    "peak_active_force_approach_N",
    "active_window_contact_s",
    "active_window_whole_run_s",
    "time_resolution_s",
    "base_settling_time_s",
    "base_settled",
    "base_settling_residual",
    "base_settling_hold_s",
    "contact_force_settling_time_s",
    "contact_force_settled",
    "contact_force_settling_residual",
    "contact_force_settling_hold_s",
    "contact_force_steady_N",
    "contact_force_steady_error_N",
    "ee_normal_steady_error_m",
    "ee_tangential_rms_error_m",
    "ee_tangential_max_error_m",
    "ee_path_rms_error_m",
    "ee_path_max_error_m",
    "controller_tangential_rms_error_rigid_base_m",
    "peak_joint_torques_contact_Nm",
    "peak_joint_torque_contact_Nm",
    "peak_joint_torques_approach_Nm",
    "peak_joint_torque_approach_Nm",
    "peak_contact_force_N",
    "peak_friction_force_N",
    *BASE_KEYS,
    "gains",
)
#: Keys added for a robot on a free-flyer (tyre) base.
FREE_FLYER_KEYS: tuple[str, ...] = (
    "base_heave_vibration_rms_after_contact_m",
    "base_roll_vibration_rms_after_contact_rad",
    "base_pitch_vibration_rms_after_contact_rad",
    "base_heave_deviation_from_final_rms_after_contact_m",
    "base_roll_deviation_from_final_rms_after_contact_rad",
    "base_pitch_deviation_from_final_rms_after_contact_rad",
)


def _none_if_nan(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def run_metrics(result: Result, *, force_desired: float | None = None) -> dict[str, Any]:
    """Metrics of ``result`` (see the module docstring); ``force_desired`` [N] overrides ``meta['F_d']``."""
    t = result.t
    meta = result.meta
    out: dict[str, Any] = {}
    fn = result.contact_normal_force
    onset = m.contact_onset(t, fn)
    out["contact_onset_s"] = onset
    contact = t >= onset if onset is not None else np.zeros(t.shape, dtype=bool)
    phases = {"contact": contact, "approach": ~contact}
    active = result.active_force
    for phase, mask in phases.items():
        out[f"peak_active_force_{phase}_N"] = m.peak_abs(active[mask]) if mask.any() else None
    out["active_window_contact_s"] = _window(t[contact], active[contact]) if contact.any() else None
    out["active_window_whole_run_s"] = _window(t, active)
    out["time_resolution_s"] = float(np.median(np.diff(t))) if len(t) > 1 else None
    names = meta.get("q_names", [])
    spatial = meta.get("root") == "free_flyer"
    base_idx = names.index("z_b") if spatial else (names.index("y") if "y" in names else None)
    q = result.q
    # heave z_b is q[2] for a free flyer (names are in v order, q has the quaternion)
    out.update(settling_metrics("base", t, q[:, 2 if spatial else base_idx] if base_idx is not None else None,
                                onset))
    out.update(settling_metrics("contact_force", t, fn, onset))
    out["contact_force_steady_N"] = m.steady_mean(t, fn) if onset is not None else 0.0
    f_d = force_desired if force_desired is not None else meta.get("F_d")
    out["contact_force_steady_error_N"] = (out["contact_force_steady_N"] - f_d) if f_d is not None else None
    out.update(_tracking_metrics(result, onset))
    arm_names = meta.get("arm_coordinates") or [n for n in names if n.startswith("theta")]
    arm = [names.index(n) for n in arm_names if n in names]
    tau = result.tau
    for phase, mask in phases.items():
        peaks = {names[i]: m.peak_abs(tau[mask, i]) for i in arm} if mask.any() else {}
        out[f"peak_joint_torques_{phase}_Nm"] = peaks
        out[f"peak_joint_torque_{phase}_Nm"] = max(peaks.values()) if peaks else None
    out["peak_contact_force_N"] = m.peak_abs(fn)
    out["peak_friction_force_N"] = m.peak_abs(np.linalg.norm(result.contact_friction, axis=1))
    out["gains"] = meta.get("gains")
    out.update(_base_metrics(result, onset))
    return {k: _clean(v) for k, v in out.items()}


_TRACKING_KEYS = ("ee_normal_steady_error_m", "ee_tangential_rms_error_m", "ee_tangential_max_error_m",
                  "ee_path_rms_error_m", "ee_path_max_error_m", "controller_tangential_rms_error_rigid_base_m")


def settling_metrics(name: str, t: np.ndarray, y: np.ndarray | None, onset: float | None,
                     period: float | None = None) -> dict[str, Any]:
    """``{name}_settling_time_s``, ``_settled``, ``_settling_residual``, ``_settling_hold_s`` of ``y`` after ``onset``.

    :func:`fbmm.metrics.settling` with its defaults (``period``: the slowest mode's period [s], None to estimate
    it from ``y``); all None when ``y`` or ``onset`` is None.
    """
    got = m.settling(t, y, onset, period=period) if y is not None else m.Settling(None, None, None)
    return {f"{name}_settling_time_s": got.time, f"{name}_settled": got.settled,
            f"{name}_settling_residual": got.residual, f"{name}_settling_hold_s": got.hold}


def _window(t: np.ndarray, f: np.ndarray) -> list[float] | None:
    w = m.active_window(t, f)
    return None if w is None else [w[0], w[1]]


def _control_instants(result: Result) -> np.ndarray:
    """Mask of the samples at which the controller ran (its ``info`` is of that sample's time)."""
    t = result.t
    period = result.meta.get("control_period")
    if not period:
        return np.ones(t.shape, dtype=bool)
    k = t / float(period)
    return np.asarray(np.abs(k - np.round(k)) <= 1e-6, dtype=bool)


def _tracking_metrics(result: Result, onset: float | None) -> dict[str, Any]:
    """World-frame EE tracking and path errors (module docstring), and the controller's own error."""
    out: dict[str, Any] = dict.fromkeys(_TRACKING_KEYS)
    meta = result.meta
    x_d = result.arrays.get("info.x_d")
    rows = meta.get("task_rows")
    surfaces = meta.get("surfaces") or []
    if x_d is None or rows is None or not surfaces or np.shape(x_d)[1:] != (len(rows),):
        return out
    t = result.t
    valid = _control_instants(result)
    n = -np.asarray(surfaces[0]["normal"], dtype=float)[rows]  # pushing direction in task coordinates
    norm = float(np.linalg.norm(n))
    if norm == 0.0:  # the task rows do not contain the normal: no normal/tangential split
        return out
    n = n / norm
    tangent = null_space(n[None, :])  # orthonormal basis of the surface's tangent space (task coordinates)
    p = np.asarray(result.ee_position, dtype=float)[:, rows]
    x_d = np.asarray(x_d, dtype=float)
    e = p - x_d
    e_n = e @ n
    e_t = np.linalg.norm(e - np.outer(e_n, n), axis=1)
    if valid.any():
        out["ee_normal_steady_error_m"] = m.steady_mean(t[valid], e_n[valid])
    contact = valid & (t >= onset) if onset is not None else np.zeros(t.shape, dtype=bool)
    if contact.any():
        out["ee_tangential_rms_error_m"] = m.rms(e_t, contact)
        out["ee_tangential_max_error_m"] = m.peak_abs(e_t[contact])
        path = m.path_distance(p[contact] @ tangent, x_d[contact] @ tangent)
        out["ee_path_rms_error_m"] = m.rms(path)
        out["ee_path_max_error_m"] = m.peak_abs(path)
        info_e = result.arrays.get("info.e")
        feedback = ((meta.get("scenario") or {}).get("params") or {}).get("task_feedback")
        if info_e is not None and feedback == "slow" and np.shape(info_e) == np.shape(e):
            own = np.asarray(info_e, dtype=float)
            own_t = np.linalg.norm(own - np.outer(own @ n, n), axis=1)
            out["controller_tangential_rms_error_rigid_base_m"] = m.rms(own_t, contact)
    return out


#: Spacing [s] of the equilibrium solves of the base-vibration metrics (cubic-spline interpolated between).
EQUILIBRIUM_EVERY = 0.005


def _base_signals(robot: Any, frames: list[int], qs: np.ndarray) -> np.ndarray:
    """Per row of ``qs``: heights [m] of the suspension points, then (free flyer) heave [m], roll and pitch [rad]."""
    qs = np.atleast_2d(qs)
    heights = robot.frame_positions(qs, frames)[:, :, 2]
    if robot.root != "free_flyer":
        return heights
    return np.column_stack([heights, qs[:, 2], _roll_pitch(qs[:, 3:7])])


def _equilibrium_signals(result: Result, robot: Any, frames: list[int], start: int,
                         every: float) -> np.ndarray:
    """:func:`_base_signals` of the quasi-static equilibrium at samples ``start:``, interpolated.

    The equilibrium of a sample holds its non-flexible coordinates (arm, base drive) and balances the flexible
    ones under gravity, the passive elements and the surface's recorded force on the EE
    (:meth:`fbmm.Robot.static_equilibrium`). It is solved every ``every`` seconds and interpolated between
    with a cubic spline.
    """
    t, q, f_ee = result.t, result.q, result.contact_force
    n = len(t)
    spacing = float(np.median(np.diff(t))) if n > 1 else every
    step = max(1, int(round(every / spacing)))
    idx = np.unique(np.r_[np.arange(start, n, step), n - 1])
    solved = _base_signals(robot, frames, robot.static_equilibria(q[idx], f_ee[idx]))
    if len(idx) < 4:
        return np.column_stack([np.interp(t[start:], t[idx], col) for col in solved.T])
    return np.asarray(CubicSpline(t[idx], solved, axis=0)(t[start:]))


def _base_metrics(result: Result, onset: float | None) -> dict[str, Any]:
    """Vibration of the base about its quasi-static equilibrium and deviation from its final pose (docstring)."""
    free_flyer = result.meta.get("root") == "free_flyer"
    out: dict[str, Any] = dict.fromkeys(BASE_KEYS + (FREE_FLYER_KEYS if free_flyer else ()))
    if onset is None:
        return out
    try:
        robot = result.robot()
    except FbmmError:
        return out
    frames = [robot.frame_id(f) for f in robot.suspension_frames]
    if not frames or robot.flexible.size == 0:
        return out
    t, q = result.t, result.q
    after = t >= onset
    start = int(np.flatnonzero(after)[0])
    actual = _base_signals(robot, frames, q[start:])
    try:
        equilibrium = _equilibrium_signals(result, robot, frames, start, EQUILIBRIUM_EVERY)
    except FbmmError:  # no equilibrium (a base that tips over): no vibration metrics
        equilibrium = None
    finals = np.array([m.final_value(t[start:], col) for col in actual.T])
    npts = len(frames)
    drift = actual - finals
    out["base_deviation_from_final_rms_after_contact_m"] = m.rms(np.sqrt(np.mean(drift[:, :npts] ** 2, axis=1)))
    if equilibrium is not None:
        vib = actual - equilibrium
        point_rms = np.sqrt(np.mean(vib[:, :npts] ** 2, axis=1))
        out["base_vibration_rms_after_contact_m"] = m.rms(point_rms)
        out["base_vibration_max_after_contact_m"] = m.peak_abs(vib[:, :npts].reshape(-1))
        periods = [m.dominant_period(t[start:], col) for col in vib[:, :npts].T]
        slowest = max((p for p in periods if p is not None), default=None)
        out.update(settling_metrics("base_vibration", t[start:], point_rms, onset, slowest))
    if free_flyer:
        for j, (name, unit) in enumerate((("heave", "m"), ("roll", "rad"), ("pitch", "rad")), start=npts):
            out[f"base_{name}_deviation_from_final_rms_after_contact_{unit}"] = m.rms(drift[:, j])
            if equilibrium is not None:
                out[f"base_{name}_vibration_rms_after_contact_{unit}"] = m.rms(vib[:, j])
    return out


def _roll_pitch(quat: np.ndarray) -> np.ndarray:
    """Roll and pitch [rad] of (x, y, z, w) quaternions (Pinocchio's order), as in ``pin.rpy`` (ZYX)."""
    yaw_pitch_roll = Rotation.from_quat(quat).as_euler("ZYX")
    return np.column_stack([yaw_pitch_roll[:, 2], yaw_pitch_roll[:, 1]])


# ---------------------------------------------------------------------------------------------- printing
#: Significant digits of printed metrics that are not times.
PRINT_DIGITS = 4
#: Lengths [m] below this are printed as 0: differences of metre-sized world coordinates resolve ~1e-16 m.
LENGTH_RESOLUTION = 1e-12


def _time_decimals(resolution: float | None) -> int:
    if resolution is None or not resolution > 0:
        return 3
    return max(0, math.ceil(-math.log10(resolution) - 1e-9))


def _round(key: str, value: Any, decimals: int) -> Any:
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int | float | np.integer | np.floating):
        x = float(value)
        if not math.isfinite(x) or x == 0.0:
            return x
        if key.endswith("_s"):  # a sample time: its resolution is the sample spacing
            return round(x, decimals)
        if key.endswith("_m") and abs(x) < LENGTH_RESOLUTION:  # rounding noise of metre-sized coordinates
            return 0.0
        return float(f"{x:.{PRINT_DIGITS}g}")
    if isinstance(value, Mapping):
        return {k: _round(k if key.endswith("_s") else f"{key}.{k}", v, decimals) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_round(key, v, decimals) for v in value]
    return value


def rounded(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """``metrics`` rounded for printing: to the digits the measurement supports.

    Times (keys ending in ``_s``) to the sample spacing ``metrics['time_resolution_s']`` (1 ms → 3 decimals:
    ``1.8880000000000001`` → ``1.888``), lengths (``_m``) below :data:`LENGTH_RESOLUTION` to 0, every other
    number to :data:`PRINT_DIGITS` significant digits.
    The saved metrics (``metrics.json``, ``--json``, sweep tables) keep full precision; only what is printed
    for reading is rounded.
    """
    decimals = _time_decimals(metrics.get("time_resolution_s"))
    return {k: _round(k, v, decimals) for k, v in metrics.items()}


def format_metric(metrics: Mapping[str, Any], key: str) -> str:
    """One metric of ``metrics`` as printed in tables (:func:`rounded`).

    A settling time of a signal that did not settle reads ``not settled (residual r)``; a missing value ``-``;
    a window ``a-b``; a flag ``yes``/``no``.
    """
    value = rounded({"time_resolution_s": metrics.get("time_resolution_s"), key: metrics.get(key)})[key]
    if value is None:
        stem = key.removesuffix("_settling_time_s")
        if stem != key and metrics.get(f"{stem}_settled") is False:
            residual = metrics.get(f"{stem}_settling_residual")
            return "not settled" + (f" (residual {residual:.2g})" if residual is not None else "")
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list) and len(value) == 2 and all(isinstance(x, float) for x in value):
        return f"{value[0]:g}-{value[1]:g}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _clean(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return _none_if_nan(float(v))
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v
