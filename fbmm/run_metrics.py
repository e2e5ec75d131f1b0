"""The metrics of a run (DESIGN §7, issue 9), computed from a :class:`~fbmm.result.Result`.

One implementation used by every report (``fbmm run``, ``fbmm compare``, sweeps). Definitions:

* ``contact_onset_s``: first time the normal contact force exceeds 0.
* settling times (``base_settling_time_s``, ``contact_force_settling_time_s``): the last time after the
  onset that ``|signal − final|`` exceeds 5 % of its largest deviation after the onset (final = mean of
  the last 0.25 s), measured from t = 0. The base signal is the suspension deflection ``y`` (planar) or
  the heave ``z_b`` (spatial).
* ``peak_active_force_N`` / ``active_window_s``: on the active force magnitude ``Σ_i |F_i|`` (summed
  over the actuator's points: one for AVEE and planar AVCB, four for spatial AVCB).
* ``contact_force_steady_N``: mean normal force over the last 0.5 s; ``..._error_N`` minus F_d.
* ``ee_normal_steady_error_m``: mean over the last 0.5 s of the EE error along the pushing direction
  (−n, positive = deeper than desired); ``ee_tangential_rms_error_m``: RMS of the tangential error
  norm over the contact phase (t ≥ onset).
* ``peak_joint_torque_Nm``: largest |τ| over the arm joints (per joint in ``peak_joint_torques_Nm``).
* ``gains``: the gains of the case, from the scenario's metadata (None outside scenarios).
* spatial only: ``base_vibration_rms_after_contact_m`` — RMS over time (t ≥ onset) of the RMS over the
  four tyre points of their height deviation from the final heights; it combines heave, roll and pitch
  in metres at the points where the base rests (heave/roll/pitch RMS are reported as well);
  ``peak_friction_force_N``: max |friction| on the EE.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from fbmm import metrics as m

if TYPE_CHECKING:
    from fbmm.result import Result

__all__ = ["run_metrics"]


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
    act = result.series("active")
    if act:
        mag = np.sum([np.sum(np.abs(np.reshape(a, (len(t), -1))), axis=1) for a in act.values()], axis=0)
    else:
        mag = np.zeros_like(t)
    out["peak_active_force_N"] = m.peak_abs(mag)
    out["active_window_s"] = list(w) if (w := m.active_window(t, mag)) is not None else None
    names = meta.get("q_names", [])
    spatial = meta.get("root") == "free_flyer"
    base_idx = names.index("z_b") if spatial else (names.index("y") if "y" in names else None)
    q = result.q
    if base_idx is not None:
        qi = base_idx if not spatial else 2  # heave z_b is q[2] for a free flyer
        out["base_settling_time_s"] = m.settling_time(t, q[:, qi], onset)
    else:
        out["base_settling_time_s"] = None
    out["contact_force_settling_time_s"] = m.settling_time(t, fn, onset)
    out["contact_force_steady_N"] = m.steady_mean(t, fn) if onset is not None else 0.0
    f_d = force_desired if force_desired is not None else meta.get("F_d")
    out["contact_force_steady_error_N"] = (out["contact_force_steady_N"] - f_d) if f_d is not None else None
    info_e = result.arrays.get("info.e")
    rows = meta.get("task_rows")
    surfaces = meta.get("surfaces") or []
    if info_e is not None and rows is not None and surfaces:
        n = -np.asarray(surfaces[0]["normal"])[rows]  # pushing direction in task coordinates
        n = n / np.linalg.norm(n)
        e_n = info_e @ n
        e_t = info_e - np.outer(e_n, n)
        out["ee_normal_steady_error_m"] = m.steady_mean(t, e_n)
        mask = t >= onset if onset is not None else np.zeros_like(t, dtype=bool)
        out["ee_tangential_rms_error_m"] = m.rms(np.linalg.norm(e_t, axis=1), mask) if mask.any() else None
    else:
        out["ee_normal_steady_error_m"] = None
        out["ee_tangential_rms_error_m"] = None
    arm_names = meta.get("arm_coordinates") or [n for n in names if n.startswith("theta")]
    arm = [names.index(n) for n in arm_names if n in names]
    tau = result.tau
    peaks = {names[i]: m.peak_abs(tau[:, i]) for i in arm}
    out["peak_joint_torques_Nm"] = peaks
    out["peak_joint_torque_Nm"] = max(peaks.values()) if peaks else 0.0
    out["gains"] = meta.get("gains")
    if spatial:
        out.update(_spatial_metrics(result, onset))
    return {k: _clean(v) for k, v in out.items()}


def _spatial_metrics(result: Result, onset: float | None) -> dict[str, Any]:
    t = result.t
    out: dict[str, Any] = {}
    fr = result.contact_friction
    out["peak_friction_force_N"] = m.peak_abs(np.linalg.norm(fr, axis=1))
    comp = [v for k, v in result.arrays.items() if k.startswith("force.") and k.endswith(".compression")]
    if onset is None or not comp:
        out["base_vibration_rms_after_contact_m"] = None
        for name in ("heave", "roll", "pitch"):
            out[f"base_{name}_rms_after_contact"] = None
        return out
    mask = t >= onset
    heights = -np.column_stack([c.reshape(-1) for c in comp])  # height change of each tyre point
    finals = np.array([m.final_value(t, h) for h in heights.T])
    dev = heights - finals
    out["base_vibration_rms_after_contact_m"] = m.rms(np.sqrt(np.mean(dev**2, axis=1)), mask)
    q = result.q
    rpy = _roll_pitch(q[:, 3:7])
    for name, sig in (("heave", q[:, 2]), ("roll", rpy[:, 0]), ("pitch", rpy[:, 1])):
        out[f"base_{name}_rms_after_contact"] = m.rms(sig - m.final_value(t, sig), mask)
    return out


def _roll_pitch(quat: np.ndarray) -> np.ndarray:
    """Roll and pitch [rad] of (x, y, z, w) quaternions (Pinocchio's order), as in ``pin.rpy`` (ZYX)."""
    yaw_pitch_roll = Rotation.from_quat(quat).as_euler("ZYX")
    return np.column_stack([yaw_pitch_roll[:, 2], yaw_pitch_roll[:, 1]])


def _clean(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return _none_if_nan(float(v))
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v
