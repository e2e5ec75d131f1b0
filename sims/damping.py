"""Which controller damps the flexible base? SMIC alone, with AVCB, with AVEE, with arm damping (issue 18).

:func:`compare_damping` runs the cases of :data:`CASES` on the scenarios of :data:`SCENARIOS` and reports, from the
recorded world state (the run metrics of :mod:`fbmm.run_metrics`, never a controller's own error):

* ``base_vibration_rms_after_contact_m``: the base *vibration* — the suspension points' heights about the
  quasi-static equilibrium of the current configuration under the recorded contact force — beside
  ``base_deviation_from_final_rms_after_contact_m`` (the drift from the final pose included);
* contact-force settling time and steady error, the EE's tangential world error and its distance from the
  desired path (``ee_tangential_rms_error_m``, ``ee_path_rms_error_m``), the arm's peak torque and the active
  force in contact;
* added here: the EE error the base's dynamic deflection causes, split at 0.5 Hz (its slow part is what an
  end-point correction can reach, its fast part is the base modes ringing), the drive's peak force and
  excursion (the arm damping moves the drive), and on :data:`MODAL_SCENARIOS` the closed-loop base mode.

Cases: ``none``, ``avcb``, ``avee``, ``arm`` (:class:`controllers.ArmDamping` in SMIC's redundancy resolution) and,
on scenarios whose SMIC uses slow task feedback, ``arm+epc`` (with :class:`controllers.EndpointCorrection`). Gains:
the scenario defaults (``gains=None``) or a mapping ``case -> overrides`` from :func:`tune` (one documented
procedure for every controller: the same objective, the same number of evaluations, the same seed).

``fbmm compare-damping`` is the command (``sims/cli/damping.py``); docs/STUDIES.md reports a run.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controllers.arm_damping import coupling_in_task_null_space
from fbmm import metrics as fm
from fbmm.errors import FbmmError, ParameterError, SimulationDiverged
from fbmm.files import output_file, output_folder
from fbmm.result import Result, json_default
from fbmm.run_metrics import LENGTH_RESOLUTION
from fbmm.sweep import random_samples, read_results, run_id, run_sweep
from sims.modal import SETTLED_RESIDUAL, analyse
from sims.scenario import Scenario, acting, check_shared, load_scenario, run

__all__ = ["SCENARIOS", "CASES", "PLANNER_CASES", "case_controller", "GAIN_SPACES", "FORCE_ERROR_LIMIT",
           "case_settings", "base_vibration",
           "case_metrics", "objective", "compare_damping", "DampingStudy", "merge", "run_case",
           "tune", "tune_case", "cutoff_study", "format_cutoffs", "plot_base_vibration", "format_table", "write_study",
           "coupling_numbers", "MODAL_SCENARIOS"]

#: The scenarios of the study.
SCENARIOS = ("planar", "spatial", "ur5-wall")
#: The cases: the scenario's vibration choice, and ``arm+epc`` = arm damping plus end-point correction.
CASES = ("none", "avcb", "avee", "arm", "arm+epc")
#: Cases that plan (issue 30; the extra ``ocp``): the scenario's ``--controller mpc`` / ``planned`` with no
#: vibration control; asked for by name (``--cases none,mpc``), not run by default (minutes per spatial run).
PLANNER_CASES = ("mpc", "planned")

#: Scenarios whose closed-loop base mode the modal analysis validates (docs/STUDIES.md §1: the spatial roll and
#: pitch modes do not, the slow feedback's 50 ms equilibrium refresh is an outer sampled loop).
MODAL_SCENARIOS = ("planar",)

#: Largest |steady contact-force error| [N] a tuned gain set may have (the issue's target).
FORCE_ERROR_LIMIT = 0.05

#: The gain space each controller is tuned over (:func:`tune`): parameter -> (low, high, "log"). AVCB and AVEE
#: span 0.1-10x the paper's gains; the arm damping's added damping ratios 0.01-1.
GAIN_SPACES: dict[str, dict[str, tuple[float, float, str]]] = {
    "avcb": {"K_bI": (0.8, 80.0, "log"), "K_bD": (8.0, 800.0, "log"), "K_bP": (0.8, 80.0, "log")},
    "avee": {"K_eI": (0.06, 6.0, "log"), "K_eD": (0.7, 70.0, "log"), "K_eP": (0.1, 10.0, "log")},
    "arm": {"arm_zeta_heave": (0.01, 1.0, "log"), "arm_zeta_roll": (0.01, 1.0, "log"),
            "arm_zeta_pitch": (0.01, 1.0, "log")},
}
GAIN_SPACES["arm+epc"] = dict(GAIN_SPACES["arm"])  # the correction's cut-off stays the scenario's (see cutoff_study)


def case_settings(case: str) -> tuple[str, dict[str, Any]]:
    """The scenario's ``vibration`` choice and the parameter overrides of a case."""
    if case not in CASES + PLANNER_CASES:
        raise ParameterError("case", case, f"one of {list(CASES + PLANNER_CASES)}")
    if case == "arm+epc":
        return "arm", {"endpoint_correction": True}
    if case in PLANNER_CASES:
        return "none", {}
    return case, {}


def case_controller(case: str) -> str:
    """The scenario's main controller of a case: ``smic``, or the planner of a planning case."""
    return case if case in PLANNER_CASES else "smic"


def shared_overrides(name: str, case: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters of ``overrides`` (shared by every case of a study) that act in ``case``.

    An AVEE gain acts in ``avee`` only (:func:`sims.scenario.acting`); :func:`check_cases` makes sure that each acts
    in some case.
    """
    vibration, extra = case_settings(case)
    own = acting(name, vibration, case_controller(case), {**extra, **overrides})
    return {k: v for k, v in own.items() if k not in extra}


def check_cases(name: str, cases: Sequence[str], overrides: Mapping[str, Any]) -> None:
    """Every parameter of ``overrides`` acts in at least one of ``cases`` (else the error names what would use it)."""
    check_shared(name, [(*case_settings(c)[:1], case_controller(c), case_settings(c)[1]) for c in cases], overrides)


def _applicable(name: str, case: str) -> bool:
    """``arm+epc`` only where SMIC uses slow task feedback (the end-point correction needs it)."""
    if case != "arm+epc":
        return True
    return bool(load_scenario(name).params["task_feedback"] == "slow")


# --------------------------------------------------------------------------------------------------
# World-state measures
# --------------------------------------------------------------------------------------------------
def _onset(result: Result) -> float | None:
    return fm.contact_onset(result.t, result.contact_normal_force)


def _point_heights(model: pin.Model, data: pin.Data, frames: Sequence[int], q: np.ndarray) -> np.ndarray:
    pin.framesForwardKinematics(model, data, q)
    return np.array([data.oMf[f].translation[2] for f in frames])


def base_vibration(result: Result, scenario: Scenario, every: int = 10) -> dict[str, Any]:
    """The time series behind ``base_vibration_rms_after_contact_m`` (:mod:`fbmm.run_metrics`), for figures.

    At every ``every``-th sample: the suspension points' heights at the recorded ``q`` minus their heights at
    the quasi-static equilibrium of that configuration, :meth:`fbmm.Robot.static_equilibrium` with the
    surface's recorded force on the EE as the load — the quantity the run metric takes the RMS of (it solves
    every 5 ms and interpolates; the published number is always the metric's). Also the EE's world position at
    ``q`` minus at that equilibrium: the EE error the base's dynamic deflection causes.

    Returns:
        ``t`` (samples), ``vibration`` (samples × points) [m], ``ee_deflection`` (samples × 3) [m].
    """
    robot = scenario.robot
    model = robot.model
    data = model.createData()
    frames = [robot.frame_id(f) for f in robot.suspension_frames]
    idx = np.arange(0, len(result.t), max(1, int(every)))
    vib = np.zeros((idx.size, len(frames)))
    deflection = np.zeros((idx.size, 3))
    q_prev = result.q[0]
    for row, k in enumerate(idx):
        q, load = result.q[k], result.contact_force[k]
        try:
            q_s = robot.static_equilibrium(q, ee_force=load)
        except FbmmError:  # far from any equilibrium (a diverging run): start from the last one found
            q_s = robot.static_equilibrium(q_prev, ee_force=load)
        q_prev = q_s
        h_s = _point_heights(model, data, frames, q_s)
        ee_s = data.oMf[robot.ee_frame_id].translation.copy()
        vib[row] = _point_heights(model, data, frames, q) - h_s
        deflection[row] = data.oMf[robot.ee_frame_id].translation - ee_s
    return {"t": result.t[idx], "vibration": vib, "ee_deflection": deflection}


def _peak_after(result: Result, onset: float | None, columns: Sequence[int] | np.ndarray) -> float | None:
    if onset is None or not len(columns):
        return None
    return float(np.max(np.abs(result.tau[result.t >= onset][:, list(columns)])))


def case_metrics(scenario: Scenario, result: Result, *, vibration_every: int = 10,
                 vibration: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The study's measures of one run (see the module docstring).

    The base vibration, the drift from final, the world tracking and path errors and the in-contact peaks are the
    run metrics (:meth:`fbmm.Result.metrics`); added here: the EE deflection error's split at 0.5 Hz (from
    :func:`base_vibration`, or ``vibration`` if already computed) and the drive's effort.
    """
    m = result.metrics()
    onset = m["contact_onset_s"]
    robot = scenario.robot
    vib = vibration if vibration is not None else base_vibration(result, scenario, vibration_every)
    return {
        "status": result.meta.get("status", "ok"),
        "contact_onset_s": onset,
        **{k: m.get(k) for k in _RUN_METRICS},
        **_deflection_bands(vib, scenario, onset),
        "peak_drive_force_in_contact_N": _peak_after(result, onset, robot.base),
        "peak_drive_force_N": float(np.max(np.abs(result.tau[:, robot.base]))) if robot.base.size else None,
        "base_drive_excursion_m": _drive_excursion(result, scenario),
    }


#: The run metrics (:mod:`fbmm.run_metrics`) the study reports.
_RUN_METRICS = ("base_vibration_rms_after_contact_m", "base_vibration_max_after_contact_m",
                "base_deviation_from_final_rms_after_contact_m", "base_settling_time_s", "base_settled",
                "contact_force_settling_time_s", "contact_force_steady_error_N", "ee_tangential_rms_error_m",
                "ee_path_rms_error_m", "ee_path_max_error_m", "peak_joint_torque_contact_Nm",
                "peak_active_force_contact_N")


#: Frequency [Hz] splitting the EE deflection error into its slow part (the arm's 0.2 Hz circle, the
#: approach) and its vibration part (the base modes, 0.9-6 Hz on the tyre bases).
DEFLECTION_SPLIT_HZ = 0.5


def _deflection_bands(vib: Mapping[str, Any], scenario: Scenario, onset: float | None) -> dict[str, float | None]:
    """RMS (t ≥ onset) of the EE deflection error in the surface plane: all, below and above 0.5 Hz.

    The split is a zero-phase 4th-order Butterworth (``scipy.signal.sosfiltfilt``) of the deflection about its
    contact-phase mean; the mean (the static tilt under the contact force) counts in ``all`` only.
    """
    from scipy.signal import butter, sosfiltfilt

    keys = ("ee_deflection_rms_m", "ee_deflection_slow_rms_m", "ee_deflection_fast_rms_m")
    t = np.asarray(vib["t"])
    if onset is None or np.sum(t >= onset) < 30:
        return dict.fromkeys(keys)
    n = np.asarray(scenario.surface.normal, dtype=float)
    d = np.asarray(vib["ee_deflection"])[t >= onset] @ (np.eye(3) - np.outer(n, n))
    fs = 1.0 / float(np.median(np.diff(t)))
    rms = lambda x: float(np.sqrt(np.mean(np.sum(x**2, axis=1))))  # noqa: E731
    dev = d - d.mean(axis=0)
    slow = sosfiltfilt(butter(4, DEFLECTION_SPLIT_HZ, "lowpass", fs=fs, output="sos"), dev, axis=0)
    return dict(zip(keys, (rms(d), rms(slow), rms(dev - slow)), strict=True))


def _drive_excursion(result: Result, scenario: Scenario) -> float | None:
    """Largest distance [m] of the base from where it would be without the damping motion (its path or start)."""
    robot = scenario.robot
    if robot.base.size == 0:
        return None
    if robot.root == "free_flyer":
        xy = result.q[:, :2]
        return float(np.max(np.linalg.norm(xy - xy[0], axis=1)))
    ib = [robot.model.joints[robot.model.getJointId(robot.q_names[i])].idx_q for i in robot.base]
    path = scenario.base_path
    ref = np.array([path(t)[0] for t in result.t]) if path is not None else result.q[:1, ib]
    return float(np.max(np.abs(result.q[:, ib] - ref)))


def objective(metrics: Mapping[str, Any]) -> float:
    """The tuning objective: base vibration RMS after contact [m].

    ``inf`` if the run failed or |steady contact-force error| > :data:`FORCE_ERROR_LIMIT`.
    """
    vib = metrics.get("base_vibration_rms_after_contact_m")
    err = metrics.get("contact_force_steady_error_N")
    if metrics.get("status", "ok") != "ok" or vib is None or err is None or not math.isfinite(float(vib)):
        return math.inf
    return float(vib) if abs(float(err)) <= FORCE_ERROR_LIMIT else math.inf


# --------------------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------------------
@dataclass
class DampingStudy:
    """What :func:`compare_damping` computed: ``metrics[scenario][case]``, the vibration series for the figures."""

    metrics: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    vibration: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    gains: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    coupling: dict[str, dict[str, Any]] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (no time series)."""
        return {"settings": self.settings, "gains": self.gains, "coupling": self.coupling, "metrics": self.metrics}


def merge(study: DampingStudy, other: DampingStudy, *, suffix: str,
          only: Mapping[str, Mapping[str, Any]] | None = None) -> DampingStudy:
    """``study`` with ``other``'s cases added as ``<case><suffix>`` (only those in ``only[scenario]`` if given)."""
    for name, cases in other.metrics.items():
        for case, m in cases.items():
            if only is not None and case not in only.get(name, {}):
                continue
            key = f"{case}{suffix}"
            study.metrics.setdefault(name, {})[key] = m
            study.vibration.setdefault(name, {})[key] = other.vibration[name][case]
            study.gains.setdefault(name, {})[key] = other.gains[name][case]
    return study


def run_case(name: str, case: str, **overrides: Any) -> tuple[Scenario, Result]:
    """Build and run one case; a diverged run returns its partial result (status ``diverged``)."""
    vibration, extra = case_settings(case)
    scenario = load_scenario(name, vibration, case_controller(case), **{**extra, **overrides})
    try:
        result = run(scenario)
    except SimulationDiverged as exc:
        if exc.result is None:
            raise
        result = exc.result
    return scenario, result


def _base_mode(name: str, case: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The closed-loop base mode at the end of the run (the mode with the largest base participation)."""
    vibration, extra = case_settings(case)
    ma = analyse(name, vibration, **{**extra, **overrides})
    bm = ma.base_mode()
    return {"base_mode_frequency_hz": bm.frequency_hz, "base_mode_zeta": bm.damping_ratio,
            "base_mode_decay_rate_per_s": bm.decay_rate, "base_mode_settled": bool(ma.residual <= SETTLED_RESIDUAL)}


def coupling_numbers(name: str) -> dict[str, Any]:
    """Rank and singular values of the base coupling in the EE task's null space at the scenario's start pose.

    Three column sets: the arm alone, drive and arm (what the arm damping uses), with the rigid-base Jacobian.
    """
    sc = load_scenario(name)
    robot = sc.robot
    out: dict[str, Any] = {"flexible": [robot.q_names[i] for i in robot.flexible]}
    for label, cols in (("arm", robot.arm), ("drive+arm", robot.actuated)):
        c = coupling_in_task_null_space(robot, sc.q0, sc.task_rows, columns=cols)
        out[label] = {"null_dim": c.null_dim, "rank": c.rank, "singular_values": list(c.singular_values)}
    out["flexible_inertia"] = list(c.flexible_inertia)
    return out


def compare_damping(scenarios: Sequence[str] = SCENARIOS, cases: Sequence[str] = CASES, *,
                    gains: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
                    progress: Callable[[str, float], None] | None = None, vibration_every: int = 10,
                    modal: bool = True, **overrides: Any) -> DampingStudy:
    """Run every applicable (scenario, case) and measure it (see the module docstring).

    Args:
        scenarios, cases: what to run (``arm+epc`` is skipped where SMIC has no slow feedback).
        gains: ``gains[scenario][case]`` parameter overrides (from :func:`tune`); default the scenario's.
        progress: called with ``("scenario/case", fraction done)``.
        vibration_every: sample stride of :func:`base_vibration`.
        modal: add the closed-loop base mode (``base_mode_zeta`` and decay rate, :func:`sims.modal.analyse` at the
            end of the run) on :data:`MODAL_SCENARIOS`.
        **overrides: scenario parameters for every run (e.g. ``duration``).
    """
    study = DampingStudy(settings={"overrides": dict(overrides), "vibration_every": vibration_every})
    todo = [(n, c) for n in scenarios for c in cases if _applicable(n, c)]
    for name in scenarios:
        check_cases(name, [c for n, c in todo if n == name], overrides)
    for i, (name, case) in enumerate(todo):
        if progress is not None:
            progress(f"{name}/{case}", i / len(todo))
        g = dict((gains or {}).get(name, {}).get(case, {}))
        t0 = time.perf_counter()
        own = shared_overrides(name, case, overrides)
        scenario, result = run_case(name, case, **{**own, **g})
        wall = time.perf_counter() - t0
        vib = base_vibration(result, scenario, vibration_every)
        m = case_metrics(scenario, result, vibration=vib)
        m["wall_time_s"] = wall
        study.metrics.setdefault(name, {})[case] = m
        study.gains.setdefault(name, {})[case] = {**scenario.gains(), **({"tuned": g} if g else {})}
        if name in MODAL_SCENARIOS and modal and case not in PLANNER_CASES:  # a plan is no linear feedback law
            m.update(_base_mode(name, case, {**own, **g}))
        study.vibration.setdefault(name, {})[case] = {"t": vib["t"], "vibration": vib["vibration"],
                                                      "onset": m["contact_onset_s"]}
    for name in scenarios:
        study.coupling[name] = coupling_numbers(name)
    if progress is not None:
        progress("done", 1.0)
    return study


# --------------------------------------------------------------------------------------------------
# Gain choice: one procedure for every controller
# --------------------------------------------------------------------------------------------------
def tune_case(params: Mapping[str, Any]) -> dict[str, Any]:
    """The sweep engine's function (picklable): run ``params`` (``scenario``, ``case`` and overrides), measure."""
    p = dict(params)
    name, case = p.pop("scenario"), p.pop("case")
    scenario, result = run_case(name, case, **p)
    m = case_metrics(scenario, result)
    m["objective"] = objective(m)
    m["run_status"] = m.pop("status")  # the sweep table's own "status" column is the engine's (ok/error)
    return m


def tune(name: str, case: str, budget: int, directory: str | Path, *, seed: int = 0, workers: int = 1,
         progress: bool = True, **overrides: Any) -> dict[str, Any]:
    """Choose a controller's gains: the best of its scenario defaults and ``budget`` log-uniform samples.

    The samples are drawn from :data:`GAIN_SPACES` ``[case]``; the defaults are the paper's gains for AVCB and AVEE
    and the documented ones for the arm damping. The procedure is the same for every controller: the same objective
    (:func:`objective`: base vibration RMS after contact, subject to the steady force error), the same number of
    evaluations (``budget + 1``), the same seed; the runs go through :func:`fbmm.sweep.run_sweep` (resumable in
    ``directory``, ``workers`` cases at once on threads).

    Returns:
        ``{"gains": best overrides or {} if no sample is feasible, "objective": its value, "evaluations": n,
        "feasible": n}``.
    """
    if case not in GAIN_SPACES:
        raise ParameterError("case", case, f"one of {sorted(GAIN_SPACES)} (the cases with gains)")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ParameterError("budget", budget, "an integer >= 1 (evaluations per controller)")
    vibration, extra = case_settings(case)
    overrides = shared_overrides(name, case, overrides)
    base = {"scenario": name, "case": case, **overrides}
    defaults = load_scenario(name, vibration, **{**extra, **overrides}).params
    start = {**base, **{k: float(defaults[k]) for k in GAIN_SPACES[case]}}
    cases = [start, *random_samples(GAIN_SPACES[case], budget, seed=seed, base=base)]
    folder = Path(directory) / f"{name}-{case}"
    run_sweep(tune_case, cases, folder, workers=workers, progress=progress, label=f"tune {name}/{case}")
    wanted = {run_id(c) for c in cases}
    rows = [r for r in read_results(folder) if r["run_id"] in wanted]
    keys = list(GAIN_SPACES[case])
    best: dict[str, Any] = {}
    best_value = math.inf
    feasible = 0
    for r in rows:
        value = float(r.get("objective", math.inf)) if r.get("status") == "ok" else math.inf
        if math.isfinite(value):
            feasible += 1
            if value < best_value:
                best_value, best = value, {k: float(r[f"param.{k}"]) for k in keys}
    return {"gains": best, "objective": best_value if best else None, "evaluations": len(rows),
            "feasible": feasible, "space": {k: list(v) for k, v in GAIN_SPACES[case].items()}}


def cutoff_study(name: str, cutoffs: Sequence[float], *, gains: Mapping[str, Any] | None = None,
                 **overrides: Any) -> list[dict[str, Any]]:
    """The end-point correction's trade-off: ``arm+epc`` at each cut-off [Hz] (arm gains ``gains``).

    Returns one row per cut-off: the cut-off and the measures of :func:`case_metrics` (a diverged run has status
    ``diverged`` and its measures up to the divergence).
    """
    rows = []
    own = shared_overrides(name, "arm+epc", overrides)
    for fc in cutoffs:
        scenario, result = run_case(name, "arm+epc", **{**own, **(gains or {}), "endpoint_cutoff": float(fc)})
        rows.append({"endpoint_cutoff_hz": float(fc), **case_metrics(scenario, result)})
    return rows


def format_cutoffs(rows: Sequence[Mapping[str, Any]]) -> str:
    """A Markdown table of :func:`cutoff_study`."""
    keys = (("status", "status", 1.0), ("base vibration [mm]", "base_vibration_rms_after_contact_m", 1e3),
            ("distance from the path rms [mm]", "ee_path_rms_error_m", 1e3),
            ("EE tangential world error rms [mm]", "ee_tangential_rms_error_m", 1e3),
            ("deflection error below 0.5 Hz [mm]", "ee_deflection_slow_rms_m", 1e3),
            ("deflection error above 0.5 Hz [mm]", "ee_deflection_fast_rms_m", 1e3),
            ("peak drive effort [N or N·m]", "peak_drive_force_N", 1.0))
    lines = ["| cut-off [Hz] | " + " | ".join(k[0] for k in keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for r in rows:
        cells = " | ".join(_cell(r.get(k), sc, k) for _, k, sc in keys)
        lines.append(f"| {r['endpoint_cutoff_hz']:g} | {cells} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------
def plot_base_vibration(study: DampingStudy, path: str | Path, scenario: str) -> Path:
    """The base vibration of the cases side by side as a PNG.

    One panel per case, shared axes; the defaults on the first row, the tuned gains (cases ``<case> tuned``) on a
    second row under their untuned twins.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    series = study.vibration[scenario]
    base_cases = [c for c in series if not c.endswith(" tuned")]
    rows = [base_cases] + ([[f"{c} tuned" if f"{c} tuned" in series else None for c in base_cases]]
                           if any(c.endswith(" tuned") for c in series) else [])
    fig = Figure(figsize=(3.0 * len(base_cases), 2.6 * len(rows) + 0.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), len(base_cases), sharex=True, sharey=True, squeeze=False)
    n_points = 1
    for i, row in enumerate(rows):
        for j, case in enumerate(row):
            ax = axes[i][j]
            if case is None:
                ax.set_axis_off()
                continue
            s = series[case]
            vib = 1e3 * np.asarray(s["vibration"])
            n_points = vib.shape[1]
            for k in range(vib.shape[1]):
                ax.plot(s["t"], vib[:, k], lw=0.7)
            if s["onset"] is not None:
                ax.axvline(s["onset"], color="0.6", lw=0.8, ls="--")
            rms = study.metrics[scenario][case]["base_vibration_rms_after_contact_m"]
            ax.set_title(f"{case}: {1e3 * rms:.3g} mm rms" if rms is not None else case, fontsize=9)
            ax.grid(alpha=0.3)
            if i == len(rows) - 1:
                ax.set_xlabel("t [s]")
        first = next(j for j, c in enumerate(row) if c is not None)
        axes[i][first].set_ylabel("at the tyre points [mm]" if n_points > 1 else "suspension [mm]")
        if first:  # the panel under "none" is empty: show the time axis on the first drawn one
            axes[i][first].tick_params(labelleft=True)
    fig.suptitle(f"{scenario}: base vibration about the quasi-static equilibrium (contact at the dashed line)",
                 fontsize=10)
    path = Path(path)
    output_file(path, "path")
    fig.savefig(path, dpi=100)
    return path


_ROWS = (
    ("base vibration rms after contact [mm]", "base_vibration_rms_after_contact_m", 1e3),
    ("base vibration max after contact [mm]", "base_vibration_max_after_contact_m", 1e3),
    ("base deviation from final rms [mm]", "base_deviation_from_final_rms_after_contact_m", 1e3),
    ("base settling time [s] (- : not settled)", "base_settling_time_s", 1.0),
    ("base mode f_n [Hz] (modal analysis)", "base_mode_frequency_hz", 1.0),
    ("base mode zeta (modal analysis)", "base_mode_zeta", 1.0),
    ("base mode decay rate [1/s]", "base_mode_decay_rate_per_s", 1.0),
    ("contact-force settling time [s]", "contact_force_settling_time_s", 1.0),
    ("contact-force steady error [N]", "contact_force_steady_error_N", 1.0),
    ("EE tangential world error rms [mm]", "ee_tangential_rms_error_m", 1e3),
    ("distance from the path rms [mm]", "ee_path_rms_error_m", 1e3),
    ("distance from the path max [mm]", "ee_path_max_error_m", 1e3),
    ("EE deflection error rms [mm]", "ee_deflection_rms_m", 1e3),
    ("  of which below 0.5 Hz [mm]", "ee_deflection_slow_rms_m", 1e3),
    ("  of which above 0.5 Hz [mm]", "ee_deflection_fast_rms_m", 1e3),
    ("peak arm torque in contact [N·m]", "peak_joint_torque_contact_Nm", 1.0),
    ("peak drive effort in contact [N or N·m] (largest |tau| over the drive)", "peak_drive_force_in_contact_N", 1.0),
    ("peak drive effort [N or N·m]", "peak_drive_force_N", 1.0),
    ("base drive excursion [m]", "base_drive_excursion_m", 1.0),
    ("peak active force in contact [N]", "peak_active_force_contact_N", 1.0),
    ("wall time [s]", "wall_time_s", 1.0),
)


def _cell(value: Any, scale: float, key: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if key.endswith("_m") and abs(value) < LENGTH_RESOLUTION:  # a difference of metre-sized coordinates: 0
        return "0"
    return f"{value * scale:.4g}"


def format_table(study: DampingStudy, scenario: str) -> str:
    """A Markdown table of one scenario: a row per measure, a column per case."""
    cases = study.metrics[scenario]
    head = "| measure | " + " | ".join(cases) + " |"
    lines = [head, "|---" * (len(cases) + 1) + "|"]
    lines.append("| status | " + " | ".join(str(m["status"]) for m in cases.values()) + " |")
    for label, key, scale in _ROWS:
        lines.append(f"| {label} | " + " | ".join(_cell(m.get(key), scale, key) for m in cases.values()) + " |")
    return "\n".join(lines)


def write_study(study: DampingStudy, out: str | Path) -> list[Path]:
    """``out/damping.json``, ``out/damping.md`` and a base-vibration figure per scenario."""
    out = output_folder(out, "out")
    paths = [out / "damping.json", out / "damping.md"]
    paths[0].write_text(json.dumps(study.to_dict(), indent=2, default=json_default) + "\n")
    text = []
    for name in study.metrics:
        text += [f"## {name}", "", format_table(study, name), ""]
        paths.append(plot_base_vibration(study, out / f"damping_{name}.png", name))
    cut = study.settings.get("cutoff_study")
    if cut:
        text += [f"## end-point correction cut-off ({cut['scenario']}, arm+epc)", "", format_cutoffs(cut["rows"]), ""]
    paths[1].write_text("\n".join(text))
    return paths
