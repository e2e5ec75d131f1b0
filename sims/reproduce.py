"""Reproduce the paper's section VI: both studies, every case, our metrics beside the paper's numbers.

The paper (Salehi & Vossoughi) reports a planar study (2-DOF arm on a 1-DOF flexible base, Figs 2-13: SMIC
with AVCB, Case 1, and with AVEE, Case 2) and a spatial one (4-DOF arm on a 6-DOF flexible base, Figs 15-17:
SMIC with and without AVEE). :data:`PAPER` holds what it reports; :func:`compare` runs one study's cases and
computes the docs/design.md §7 metrics (:meth:`fbmm.result.Result.metrics`); :func:`claims` checks the paper's
claims on our numbers; :func:`format_table` prints both side by side; :func:`reproduce` does it all and writes
runs, figures, ``comparison.json`` and ``report.md`` (``fbmm reproduce --out DIR``).

The paper leaves the impedance gains, the trajectory and the timing unstated (docs/design.md §6), so our numbers do
not match it to the digit; the claims to test are the orderings (AVEE needs less force, for a shorter
time, settles earlier, with about 10x smaller gains) and the tracking of the desired force and position.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import html
import json
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any, cast

import numpy as np

from controllers import PAPER_GAINS
from fbmm import run_metrics
from fbmm.errors import FbmmError, ParameterError, SimulationDiverged, SimulationError
from fbmm.files import atomic_write, output_folder
from fbmm.result import Result, json_default
from fbmm.viz.result_replay import replay_from_result
from fbmm.viz.server import MeshcatServerError
from sims.background import Background, available_cpus
from sims.scenario import (
    SCENARIO_PARAMS,
    VIBRATIONS,
    acting,
    check_shared,
    describe_params,
    load_scenario,
    run,
    unknown_scenario,
)

__all__ = [
    "PAPER",
    "PAPER_CASES",
    "QUICK_DURATIONS",
    "METRIC_KEYS",
    "compare",
    "format_table",
    "claims",
    "write_figures",
    "reproduce",
    "table_cells",
    "table_notes",
    "REPLAYS",
]



def _paper_planar(vibration: str, peak: float, window: list[float], damped_before: float) -> dict[str, Any]:
    """A planar case of :data:`PAPER` as section VI reports it.

    Its peak active force [N] and active window [s] in contact; base vibration and contact force both "damped
    before" one time [s]; the contact force about 2.5 N (error 0.25 N against F_d = 2.25 N) in either case; the
    case's gains.
    """
    return {"peak_active_force_contact_N": peak, "active_window_contact_s": window,
            "base_settling_time_s": damped_before, "contact_force_settling_time_s": damped_before,
            "contact_force_steady_N": 2.5, "contact_force_steady_error_N": 0.25,
            "gains": {vibration: PAPER_GAINS[vibration].params()}}


#: What the paper reports (section VI). ``cases`` holds numbers keyed like our metrics; metrics listed in
#: ``upper_bounds`` are "damped before X s", those in ``approximate`` are "about X".
PAPER: dict[str, dict[str, Any]] = {
    "planar": {
        "source": "Salehi & Vossoughi, section VI, Figs 2-13 (2-DOF arm on a 1-DOF flexible base)",
        "y_d_m": 0.8,
        "F_d_N": 2.25,
        "wall_stiffness_N_per_m": 1000.0,
        "cases": {"avcb": _paper_planar("avcb", 1.71, [1.6, 2.5], 2.3),
                  "avee": _paper_planar("avee", 1.52, [1.6, 1.75], 1.8)},
        "upper_bounds": ["base_settling_time_s", "contact_force_settling_time_s"],
        "approximate": ["peak_active_force_contact_N", "active_window_contact_s", "contact_force_steady_N",
                        "contact_force_steady_error_N"],
        "claims": [
            "AVEE needs a lower peak active force than AVCB (1.52 N vs 1.71 N)",
            "AVEE is active for a shorter time (1.6-1.75 s vs 1.6-2.5 s)",
            "base vibration and contact force are damped before 1.8 s with AVEE, before 2.3 s with AVCB",
            f"AVEE works with about 10x smaller gains: {PAPER_GAINS['avee'].text()} vs {PAPER_GAINS['avcb'].text()}",
            "both cases provide the desired position y_d = 0.8 m and force (contact force about 2.5 N, F_d = 2.25 N)",
        ],
    },
    "spatial": {
        "source": "Salehi & Vossoughi, section VI, Figs 15-17 (4-DOF arm on a 6-DOF flexible base)",
        "y_d_m": 2.0,
        "F_d_N": 2.5,
        "radius_m": 0.5,
        "cases": {},
        "upper_bounds": [],
        "approximate": [],
        "claims": [
            "AVEE damps the base vibration after contact faster and with lower amplitude than SMIC alone (Fig. 15)",
            "AVEE damps the contact force faster and with lower amplitude than SMIC alone (Fig. 16)",
            "SMIC/AVEE traces the circle R = 0.5 m on the wall y_d = 2 m pressing F_dy = 2.5 N (Fig. 17)",
        ],
    },
}

#: Simulated durations [s] of ``reproduce(quick=True)`` (tests): contact and its first transient only.
QUICK_DURATIONS: dict[str, float] = {"planar": 2.2, "spatial": 2.5}

#: Metric keys every case of a comparison has (None when not available, e.g. a run that diverged early).
METRIC_KEYS: tuple[str, ...] = run_metrics.METRIC_KEYS
_SPATIAL_KEYS = run_metrics.FREE_FLYER_KEYS

Progress = Callable[[str, float], None]


# ---------------------------------------------------------------------------------------------- compare
def _case_entry(result: Result | None, status: str, message: str | None, wall: float,
                gains: dict[str, Any], spatial: bool) -> dict[str, Any]:
    keys = METRIC_KEYS + (_SPATIAL_KEYS if spatial else ())
    entry: dict[str, Any] = {"status": status, "message": message, "wall_time_s": round(wall, 3),
                             "simulated_s": None, **{k: None for k in keys}}
    if result is not None and len(result) >= 2:
        entry["simulated_s"] = float(result.t[-1])
        try:
            entry.update(result.metrics())
        except (FbmmError, ValueError) as exc:  # a partial result the metrics cannot digest
            entry["message"] = f"{message or ''} (metrics failed: {exc})".strip()
    if entry["gains"] is None:
        entry["gains"] = gains
    return entry


#: The paper's cases (SMIC alone, Case 1 AVCB, Case 2 AVEE): what :func:`compare` and :func:`reproduce` run by
#: default. The arm damping (``"arm"``, beyond the paper) is compared in :mod:`sims.damping`.
PAPER_CASES = ("none", "avcb", "avee")


def compare(name: str, *, cases: Sequence[str] = PAPER_CASES, progress: Progress | None = None,
            return_results: bool = False, controller: str = "smic",
            **overrides: Any) -> dict[str, Any] | tuple[dict[str, Any], dict[str, Result | None]]:
    """Run the cases of scenario ``name`` and collect their metrics beside the paper's numbers.

    Args:
        name: Scenario name (``"planar"`` or ``"spatial"``; other registered scenarios get ``paper = None``).
        cases: Vibration-control cases, from :data:`sims.scenario.VIBRATIONS` (default :data:`PAPER_CASES`).
        progress: Called as ``progress(case, fraction)`` with the fraction (0..1) of that case's run done.
        return_results: Also return the :class:`~fbmm.result.Result` of each case.
        controller: Main controller, ``"smic"`` (the paper's) or ``"impedance"``.
        **overrides: Scenario parameters (e.g. ``duration=2.2`` [s]), validated by :func:`sims.scenario.load_scenario`;
            each case
            gets those that act in it (an AVEE gain goes to the ``avee`` case only), and one that acts in none of the
            cases is an error (:func:`sims.scenario.check_shared`).

    Returns:
        dict or (dict, dict): ``{"scenario", "controller", "overrides", "F_d_N", "cases": {case: entry}, "paper"}``; an
            entry holds
            ``status`` (``"ok"``, ``"diverged"``, ``"failed"``), ``message`` (None when ok), ``wall_time_s``,
            ``simulated_s`` and the metrics of :data:`METRIC_KEYS` (plus, for the spatial study,
            ``fbmm.run_metrics.FREE_FLYER_KEYS``) with every other metric of :meth:`~fbmm.result.Result.metrics`.
            With ``return_results``, also ``{case: Result or None}`` (the partial result of a diverged run).

    Raises:
        ParameterError: Unknown scenario, case or parameter, or a bad value (before anything runs).

    Notes:
        A run that diverges (:class:`fbmm.SimulationDiverged`) does not stop the others: its entry gets status
        ``"diverged"``, the message, and the metrics of the partial result.
    """
    if name not in SCENARIO_PARAMS:
        raise unknown_scenario(name)
    bad = [c for c in cases if c not in VIBRATIONS]
    if bad or not cases:
        raise ParameterError("cases", list(cases), f"a non-empty list from {list(VIBRATIONS)}")
    # Validate first: every override acts in some case, and each case gets the ones that act in it.
    check_shared(name, [(case, controller, {}) for case in cases], overrides)
    scenarios = {case: load_scenario(name, case, controller, **acting(name, case, controller, overrides))
                 for case in cases}
    spatial = name == "spatial" or any(s.robot.model.nq > s.robot.model.nv for s in scenarios.values())
    entries: dict[str, dict[str, Any]] = {}
    results: dict[str, Result | None] = {}
    for case, scn in scenarios.items():
        cb = (lambda f, c=case: progress(c, f)) if progress is not None else None
        status, message, res = "ok", None, None
        t0 = time.perf_counter()
        try:
            res = run(scn, progress=cb)
        except SimulationDiverged as exc:
            status, message, res = "diverged", str(exc), exc.result
        except SimulationError as exc:
            status, message = "failed", str(exc)
        entries[case] = _case_entry(res, status, message, time.perf_counter() - t0, scn.gains(), spatial)
        results[case] = res
    first = next(iter(scenarios.values()))
    comparison = {"scenario": name, "controller": controller, "overrides": dict(overrides),
                  "F_d_N": float(first.params["F_d"]), "cases": entries, "paper": PAPER.get(name)}
    return (comparison, results) if return_results else comparison


def _compare_with_results(name: str, progress: Progress | None, overrides: dict[str, Any]
                          ) -> tuple[dict[str, Any], dict[str, Result | None]]:
    return cast("tuple[dict[str, Any], dict[str, Result | None]]",
                compare(name, progress=progress, return_results=True, **overrides))


# ---------------------------------------------------------------------------------------------- table
def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int | float | np.floating):
        x = float(v)
        if not math.isfinite(x):
            return str(x)
        return "0" if x == 0 else f"{x:.4g}"
    if isinstance(v, list | tuple):
        if len(v) == 2 and all(isinstance(x, int | float) for x in v):
            return f"{_fmt(v[0])}-{_fmt(v[1])}"
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return str(v)


def _gain_vector(gains: Any, case: str) -> list[float] | None:
    """The AVCB or AVEE gains (I, D, P) of a gains dict (``{"avcb": {"K_bI": ..}}``), or None."""
    if not isinstance(gains, Mapping) or case not in PAPER_GAINS or not isinstance(gains.get(case), Mapping):
        return None
    g = gains[case]
    try:
        return [float(g[k]) for k in PAPER_GAINS[case].names]
    except (KeyError, TypeError, ValueError):
        return None


_ROWS: tuple[tuple[str, str], ...] = (
    ("status", "status"),
    ("contact onset [s]", "contact_onset_s"),
    ("peak active force in contact [N]", "peak_active_force_contact_N"),
    ("peak active force, approach [N]", "peak_active_force_approach_N"),
    ("active window in contact [s]", "active_window_contact_s"),
    ("active window, whole run [s]", "active_window_whole_run_s"),
    ("base settling time [s]", "base_settling_time_s"),
    ("  its hold [s]", "base_settling_hold_s"),
    ("base vibration settling time [s]", "base_vibration_settling_time_s"),
    ("  its hold [s]", "base_vibration_settling_hold_s"),
    ("contact-force settling time [s]", "contact_force_settling_time_s"),
    ("  its hold [s]", "contact_force_settling_hold_s"),
    ("contact force, steady [N]", "contact_force_steady_N"),
    ("contact-force error, steady [N]", "contact_force_steady_error_N"),
    ("peak contact force [N]", "peak_contact_force_N"),
    ("EE normal error, steady [m]", "ee_normal_steady_error_m"),
    ("EE tangential RMS error [m]", "ee_tangential_rms_error_m"),
    ("EE tangential max error [m]", "ee_tangential_max_error_m"),
    ("EE path RMS error [m]", "ee_path_rms_error_m"),
    ("EE path max error [m]", "ee_path_max_error_m"),
    ("controller's tangential RMS error, rigid base [m]", "controller_tangential_rms_error_rigid_base_m"),
    ("peak joint torque in contact [N·m]", "peak_joint_torque_contact_Nm"),
    ("peak joint torque, approach [N·m]", "peak_joint_torque_approach_Nm"),
    ("base vibration RMS after contact [m]", "base_vibration_rms_after_contact_m"),
    ("base vibration max after contact [m]", "base_vibration_max_after_contact_m"),
    ("base deviation from final, RMS after contact [m]", "base_deviation_from_final_rms_after_contact_m"),
    ("peak friction force [N]", "peak_friction_force_N"),
    ("vibration gains (I, D, P)", "gains"),
    ("wall time [s]", "wall_time_s"),
)


def _paper_cell(paper: Mapping[str, Any], case: str, key: str) -> str:
    value = (paper.get("cases") or {}).get(case, {}).get(key)
    if value is None:
        return ""
    if key == "gains":
        return _fmt(_gain_vector(value, case))
    text = _fmt(value)
    if key in paper.get("upper_bounds", ()):
        return f"< {text}"
    if key in paper.get("approximate", ()):
        return f"~ {text}"
    return text


def table_cells(comparison: Mapping[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The cells of :func:`format_table`: the header and one row per metric present (the same strings).

    Args:
        comparison: A :func:`compare` result.

    Returns:
        (list of str, list of list of str): ``["metric", case, "paper case", ...]`` and the rows, each ``[label, cell,
            ...]``.
    """
    cases: Mapping[str, Mapping[str, Any]] = comparison.get("cases", {})
    paper: Mapping[str, Any] = comparison.get("paper") or {}
    columns: list[tuple[str, Callable[[str], str]]] = []
    for case, entry in cases.items():
        def ours(key: str, entry: Mapping[str, Any] = entry, case: str = case) -> str:
            if key == "gains":
                return _fmt(_gain_vector(entry.get("gains"), case))
            if key == "status":
                return str(entry.get(key))
            return run_metrics.format_metric(entry, key)
        columns.append((case, ours))
        if case in (paper.get("cases") or {}):
            def theirs(key: str, case: str = case) -> str:
                return _paper_cell(paper, case, key)
            columns.append((f"paper {case}", theirs))
    present = [(label, key) for label, key in _ROWS
               if any(e.get(key) is not None or e.get(key.replace("_settling_time_s", "_settled")) is False
                      for e in cases.values()) or key == "gains"]
    body = [[label] + [cell(key) for _, cell in columns] for label, key in present]
    return ["metric"] + [c for c, _ in columns], body


def table_notes(comparison: Mapping[str, Any]) -> list[str]:
    """The lines :func:`format_table` prints below the table: the desired force and the paper's claims."""
    paper: Mapping[str, Any] = comparison.get("paper") or {}
    out = []
    f_d = comparison.get("F_d_N")
    if f_d is not None or paper.get("F_d_N") is not None:
        out.append(f"desired force F_d: ours {_fmt(f_d)} N, paper {_fmt(paper.get('F_d_N'))} N")
    if not paper.get("cases") and paper.get("claims"):
        out.append("the paper reports no numbers for this study, only:")
        out.extend(f"  - {c}" for c in paper["claims"])
    return out


def format_table(comparison: Mapping[str, Any]) -> str:
    """A plain-text table of the metrics per case, with the paper's numbers beside its cases.

    Args:
        comparison: A :func:`compare` result.

    Returns:
        str: The table (one metric per line; columns: our value per case, then ``paper <case>`` where the paper
            reports that case; ``< x`` = "damped before x", ``~ x`` = "about x"), followed by the desired force
            and, for the spatial study, the paper's qualitative claims (:func:`table_cells`, :func:`table_notes`).
    """
    name = comparison.get("scenario", "?")
    paper: Mapping[str, Any] = comparison.get("paper") or {}
    header, body = table_cells(comparison)
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]

    def line(row: list[str]) -> str:
        return "  ".join(f"{c:<{widths[0]}}" if i == 0 else f"{c:>{widths[i]}}" for i, c in enumerate(row)).rstrip()

    out = [f"{name} study: our metrics beside the paper's numbers ({paper.get('source', 'no paper numbers')})",
           line(header), line(["-" * w for w in widths]), *(line(r) for r in body)]
    return "\n".join([*out, *table_notes(comparison)])


# ---------------------------------------------------------------------------------------------- claims
def _value(cases: Mapping[str, Mapping[str, Any]], case: str, key: str) -> tuple[Any, str | None]:
    """(value, None) or (None, reason it is not available)."""
    entry = cases.get(case)
    if entry is None:
        return None, f"no {case} run"
    status = entry.get("status", "ok")
    if status != "ok":
        return None, f"{case} {status}"
    value = entry.get(key)
    if value is None:
        stem = key.removesuffix("_settling_time_s")
        if stem != key and entry.get(f"{stem}_settled") is False:
            return None, f"{case}: {run_metrics.format_metric(entry, key)}"
        return None, f"{case}: {key} not available"
    return value, None


#: The verdicts of a claim: it holds, the two cases of an ordering are the same within its tolerance, or it does
#: not hold (the ordering is the other way beyond the tolerance, a tracking bound is exceeded, or a case is missing,
#: diverged or lacks the metric).
VERDICTS = ("holds", "the same", "does not hold")
#: Tolerance of an ordering of times (settling times measured from each case's contact onset, active-window
#: lengths), relative to the larger of the two: the 5 % settling time of an oscillating signal moves by up to half
#: a period of its slowest mode when the band moves, so two times closer than this are reported as the same.
TIME_TOLERANCE = 0.2
#: Tolerance of an ordering of amounts (peak forces, RMS amplitudes), relative to the larger of the two.
AMOUNT_TOLERANCE = 0.05


def _claim(text: str, paper: str, ours: str, verdict: str) -> dict[str, Any]:
    return {"claim": text, "paper": paper, "ours": ours, "verdict": verdict, "holds": verdict == "holds"}


def _since_onset(cases: Mapping[str, Mapping[str, Any]], case: str, value: Any) -> float:
    onset = cases[case].get("contact_onset_s")
    return float(value) - (float(onset) if onset is not None else 0.0)


def _ordering(cases: Mapping[str, Mapping[str, Any]], text: str, paper: str, key: str, better: str, worse: str,
              unit: str, tolerance: float, transform: Callable[[Any], float] = float,
              show: Callable[[Any], str] | None = None) -> dict[str, Any]:
    """Claim "``better`` has a smaller ``transform(key)`` than ``worse``", beyond ``tolerance`` (relative).

    Two values within ``tolerance`` of the larger are "the same"; a settling time is compared as the time since
    each case's contact onset, and two signals that have both not settled are the same (neither settles within
    the record).
    """
    settling = key.endswith("_settling_time_s")
    a, why_a = _value(cases, better, key)
    b, why_b = _value(cases, worse, key)
    if settling and why_a and why_b and all(cases.get(c, {}).get(key.replace("_settling_time_s", "_settled")) is False
                                            for c in (better, worse)):
        return _claim(text, paper, f"neither has settled within the record ({why_a}; {why_b})", "the same")
    if why_a or why_b:
        return _claim(text, paper, f"not evaluable ({'; '.join(w for w in (why_a, why_b) if w)})", "does not hold")
    va, vb = transform(a), transform(b)
    show = show or (lambda v: f"{_fmt(transform(v))} {unit}")
    ours = f"{better} {show(a)} vs {worse} {show(b)}"
    if settling:
        va, vb = _since_onset(cases, better, a), _since_onset(cases, worse, b)
        ours += f" ({_fmt(va)} vs {_fmt(vb)} s after contact)"
    largest = max(abs(va), abs(vb))
    apart = abs(va - vb) / largest if largest > 0 else 0.0
    ours += f"; {apart:.1%} apart, tolerance {tolerance:.0%}"
    verdict = "the same" if apart <= tolerance else "holds" if va < vb else "does not hold"
    return _claim(text, paper, ours, verdict)


def _bound(within: bool) -> str:
    return "holds" if within else "does not hold"


def _window_length(w: Any) -> float:
    return float(w[1]) - float(w[0])


def _force_tracked(cases: Mapping[str, Mapping[str, Any]], case: str, f_d: float | None, tol: float,
                   paper: str) -> dict[str, Any]:
    text = f"{case.upper()}: contact force tracked (steady within {tol:.0%} of F_d)"
    steady, why = _value(cases, case, "contact_force_steady_N")
    if why:
        return _claim(text, paper, f"not evaluable ({why})", "does not hold")
    if f_d is None:
        err = cases[case].get("contact_force_steady_error_N")
        f_d = None if err is None else float(steady) - float(err)
    if f_d is None or f_d == 0:
        return _claim(text, paper, "not evaluable (no F_d)", "does not hold")
    rel = abs(float(steady) - f_d) / abs(f_d)
    return _claim(text, paper, f"{_fmt(steady)} N vs F_d {_fmt(f_d)} N ({rel:.1%} off)", _bound(rel <= tol))


def _path_traced(cases: Mapping[str, Mapping[str, Any]], case: str, tol: float, paper: str) -> dict[str, Any]:
    text = f"{case.upper()}: the EE traces the desired path on the wall (world path RMS error within {tol * 1e3:g} mm)"
    err, why = _value(cases, case, "ee_path_rms_error_m")
    if why:
        return _claim(text, paper, f"not evaluable ({why})", "does not hold")
    worst = cases[case].get("ee_path_max_error_m")
    ours = f"{float(err) * 1e3:.3g} mm RMS" + (f", {float(worst) * 1e3:.3g} mm max" if worst is not None else "")
    return _claim(text, paper, ours, _bound(float(err) <= tol))


def _ee_tracked(cases: Mapping[str, Mapping[str, Any]], case: str, tol: float, paper: str) -> dict[str, Any]:
    text = f"{case.upper()}: EE height tracked (steady normal error within {tol * 1e3:g} mm)"
    err, why = _value(cases, case, "ee_normal_steady_error_m")
    if why:
        return _claim(text, paper, f"not evaluable ({why})", "does not hold")
    return _claim(text, paper, f"{float(err) * 1e3:.3g} mm", _bound(abs(float(err)) <= tol))


def claims(comparison: Mapping[str, Any], *, force_tolerance: float = 0.05,
           ee_tolerance_m: float = 1e-3, time_tolerance: float = TIME_TOLERANCE,
           amount_tolerance: float = AMOUNT_TOLERANCE) -> list[dict[str, Any]]:
    """The paper's claims evaluated on our numbers.

    Args:
        comparison: A :func:`compare` result (or a hand-made dict of the same shape: ``scenario`` and ``cases``).
        force_tolerance: Relative tolerance [-] of "the contact force is tracked": ``|steady − F_d| <= tol · F_d``.
        ee_tolerance_m: Tolerance [m] of "the EE is where it should be": ``|steady normal EE error| <= tol`` (planar
            height),
            ``path RMS error <= tol`` (spatial circle), both measured in the world.
        time_tolerance: Relative tolerance [-] of an ordering of times (:data:`TIME_TOLERANCE`): settling times
            since contact and active-window lengths within it of the larger one are "the same".
        amount_tolerance: Relative tolerance [-] of an ordering of forces and amplitudes (:data:`AMOUNT_TOLERANCE`).

    Returns:
        list of dict: ``{"claim": str, "paper": str, "ours": str, "verdict": str, "holds": bool}`` per claim, the
            verdict one of :data:`VERDICTS` (``holds`` is ``verdict == "holds"``). Planar study: AVEE vs AVCB
            on
            peak active force and active-window length in contact, base and contact-force settling, and the force
            and EE-height tracking of each case. Spatial study: AVEE vs none on the base vibration RMS after
            contact and its settling, the contact-force settling time and peak, the force tracking, and the path
            AVEE traces. Other scenarios: []. A claim on a case that is missing, diverged, not settled or lacks the
            metric does not hold (``ours`` says why). The paper's "about 10x smaller gains" is not a claim here:
            the gains are inputs (the paper's own), so comparing them would hold by construction.
    """
    name = comparison.get("scenario")
    cases: Mapping[str, Mapping[str, Any]] = comparison.get("cases", {})
    f_d = comparison.get("F_d_N")
    f_d = float(f_d) if f_d is not None else None
    out: list[dict[str, Any]] = []
    if name == "planar":
        out.append(_ordering(cases, "AVEE needs a lower peak active force than AVCB (in contact)",
                             "AVEE 1.52 N vs AVCB 1.71 N", "peak_active_force_contact_N", "avee", "avcb", "N",
                             amount_tolerance))
        out.append(_ordering(cases, "AVEE is active for a shorter time than AVCB (active-window length in contact)",
                             "AVEE 1.6-1.75 s (0.15 s) vs AVCB 1.6-2.5 s (0.9 s)", "active_window_contact_s", "avee",
                             "avcb", "s", time_tolerance, _window_length,
                             lambda w: f"{_fmt(w)} s ({_fmt(_window_length(w))} s)"))
        out.append(_ordering(cases, "AVEE damps the base vibration earlier than AVCB (base settling time)",
                             "AVEE before 1.8 s vs AVCB before 2.3 s", "base_settling_time_s", "avee", "avcb", "s",
                             time_tolerance))
        out.append(_ordering(cases, "AVEE damps the contact force earlier than AVCB (contact-force settling time)",
                             "AVEE before 1.8 s vs AVCB before 2.3 s", "contact_force_settling_time_s", "avee",
                             "avcb", "s", time_tolerance))
        for case in ("avcb", "avee"):
            if case in cases:
                out.append(_force_tracked(cases, case, f_d, force_tolerance,
                                          "desired force provided (contact force ~2.5 N, F_d = 2.25 N)"))
        for case in ("avcb", "avee"):
            if case in cases:
                out.append(_ee_tracked(cases, case, ee_tolerance_m, "desired position y_d = 0.8 m provided"))
    elif name == "spatial":
        out.append(_ordering(cases, "AVEE lowers the base vibration after contact (RMS of the tyre-point heights "
                             "about the quasi-static equilibrium)",
                             "Fig. 15: damped better, lower time and amplitude with AVEE",
                             "base_vibration_rms_after_contact_m", "avee", "none", "m",
                             amount_tolerance))
        out.append(_ordering(cases, "AVEE damps the base vibration sooner (settling of the base vibration)",
                             "Fig. 15: damped better, lower time and amplitude with AVEE",
                             "base_vibration_settling_time_s", "avee", "none", "s", time_tolerance))
        out.append(_ordering(cases, "AVEE damps the contact force sooner (contact-force settling time)",
                             "Fig. 16: damped better, lower time with AVEE", "contact_force_settling_time_s",
                             "avee", "none", "s", time_tolerance))
        if any("peak_contact_force_N" in e for e in cases.values()):
            out.append(_ordering(cases, "AVEE lowers the contact-force amplitude (peak normal force)",
                                 "Fig. 16: lower amplitude with AVEE", "peak_contact_force_N", "avee", "none", "N",
                                 amount_tolerance))
        for case in ("none", "avee"):
            if case in cases:
                out.append(_force_tracked(cases, case, f_d, force_tolerance, "F_dy = 2.5 N on the wall"))
        if "avee" in cases:
            out.append(_path_traced(cases, "avee", ee_tolerance_m,
                                    "Fig. 17: SMIC/AVEE traces the circle R = 0.5 m on the wall"))
    return out


# ---------------------------------------------------------------------------------------------- figures
def _usable(res: Result | None) -> Result | None:
    return res if res is not None and len(res) >= 2 else None


#: The planar figures (paper Figs 2-13): file stem, ``fbmm.plots`` function, title, keyword arguments.
_PLANAR_FIGURES: tuple[tuple[str, str, str, dict[str, Any]], ...] = (
    ("ee_position", "plot_ee_position", "EE vertical position (paper Figs 2-3)", {}),
    ("contact_force", "plot_contact_force", "contact force on the roof (paper Figs 4-5)", {}),
    ("base_vibration", "plot_base_vibration", "vibration of the base (paper Figs 6-7)", {}),
    ("active_force", "plot_active_force", "active control force (paper Figs 8-9)", {}),
    ("torque_link1", "plot_joint_torques", "control torque of link 1 (paper Figs 10-11)", {"joints": ["theta1"]}),
    ("torque_link2", "plot_joint_torques", "control torque of link 2 (paper Figs 12-13)", {"joints": ["theta2"]}),
)
#: The most worker processes :func:`reproduce` makes by default (``workers=None``).
MAX_FIGURE_WORKERS = 4
#: The young generation's threshold of Python's cyclic garbage collector while :func:`reproduce` runs (Python's
#: default is 700 allocations). The job keeps most of what it allocates (results, matplotlib's artists, the modules
#: its workers import) and makes little cyclic garbage, so at the default a collection starts every few hundred
#: allocations and the older generations' collections walk the whole heap again and again: about 10 % of the
#: job's CPU time in a profile. The older generations' thresholds are left as they are; the previous thresholds
#: are restored when :func:`reproduce` returns or raises (docs/BENCHMARKS.md §5).
GC_YOUNG_THRESHOLD = 100_000
#: The runs each study's figures draw.
_FIGURE_CASES: dict[str, tuple[str, ...]] = {"planar": ("none", "avcb", "avee"), "spatial": ("none", "avee")}


def _figure_stems(name: str, res: Mapping[str, Result | None]) -> list[str]:
    """The figures study ``name`` has (``res``: its usable runs), as the file stems after ``"<study>_"``."""
    if name == "planar":
        return [f[0] for f in _PLANAR_FIGURES] if res.get("avcb") or res.get("avee") else []
    if name == "spatial":
        none, avee = res.get("none"), res.get("avee")
        if none is None and avee is None:
            return []
        return ["base_vibration", "contact_force", "ee_path_3d"]
    return []


def _make_figure(name: str, stem: str, res: Mapping[str, Result | None]) -> Any:
    """Build figure ``stem`` of study ``name`` from its usable runs (a matplotlib Figure)."""
    from fbmm import plots  # matplotlib (extra "plot"): imported only when figures are written

    if name == "planar":
        cols = [("Case 1: SMIC/AVCB", res.get("avcb")), ("Case 2: SMIC/AVEE", res.get("avee"))]
        _, fn, title, kw = next(f for f in _PLANAR_FIGURES if f[0] == stem)
        return plots.comparison_figure(getattr(plots, fn), cols, reference=res.get("none"), suptitle=title, **kw)
    none, avee = res.get("none"), res.get("avee")
    cols = [("(a) without AVEE (SMIC only)", none), ("(b) with AVEE (SMIC/AVEE)", avee)]
    if stem == "base_vibration":
        return plots.comparison_figure(plots.plot_base_vibration, cols, reference=none,
                                       rows=[{"component": c} for c in ("heave", "roll", "pitch")],
                                       suptitle="vibration of the base after contact (paper Fig. 15)")
    if stem == "contact_force":
        return plots.comparison_figure(plots.plot_contact_force, cols, reference=none,
                                       suptitle="contact force (paper Fig. 16)")
    main = cast(Result, avee or none)  # _figure_stems gives no figure when both are missing
    return plots.plot_ee_path_3d({plots.CASE_LABELS["avee" if avee else "none"]: main},
                                 title="3-D motion of the EE (paper Fig. 17)")


def _render_figure(name: str, stem: str, res: Mapping[str, Result | None], fig_dir: Path, dpi: float) -> Path:
    """Build and write one figure; a module-level function, so that a worker process can run it."""
    from fbmm import plots  # matplotlib (extra "plot"): imported only when figures are written

    return cast(Path, plots.save_figure(_make_figure(name, stem, res), fig_dir / f"{name}_{stem}.png", dpi=dpi))


def _warm_plots() -> None:
    """Import matplotlib (through fbmm.plots) in a worker as it starts, while this process still runs the studies."""
    from fbmm import plots  # noqa: F401 - matplotlib (extra "plot"), imported in the worker before any task


def _study_figures(name: str, results: Mapping[str, Result | None]) -> tuple[list[str], dict[str, Result | None]]:
    usable = {k: _usable(results.get(k)) for k in _FIGURE_CASES.get(name, ())}
    return _figure_stems(name, usable), usable


def write_figures(name: str, results: Mapping[str, Result | None], fig_dir: str | Path, *,
                  dpi: float = 90) -> list[Path]:
    """Write the paper-equivalent comparison figures of one study.

    Args:
        name: The study.
        results: The runs of :func:`compare` (``return_results=True``).
        fig_dir: Folder of the PNGs (created when missing).
        dpi: Resolution [dots/in].

    Returns:
        list of Path: Planar (Figs 2-13, AVCB left, AVEE right, SMIC alone as a grey reference): ``planar_ee_position``,
            ``planar_contact_force``, ``planar_base_vibration``, ``planar_active_force``, ``planar_torque_link1``,
            ``planar_torque_link2``. Spatial (Figs 15-17, without AVEE left, with AVEE right):
            ``spatial_base_vibration``, ``spatial_contact_force``, ``spatial_ee_path_3d``. Other names: [].
    """
    stems, usable = _study_figures(name, results)
    return [_render_figure(name, stem, usable, Path(fig_dir), dpi) for stem in stems]


# ---------------------------------------------------------------------------------------------- reproduce
def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=2, default=json_default) + "\n"


def _params_text(name: str, results: Mapping[str, Result | None], overrides: Mapping[str, Any]) -> str:
    for res in results.values():
        params = ((res.meta.get("scenario") or {}).get("params") if res is not None else None)
        if params:
            return describe_params(name, params)
    values = {k: p.default for k, p in SCENARIO_PARAMS[name].items()}
    values.update(overrides)
    return describe_params(name, values)


_STUDY_TITLES = {
    "planar": "Planar study: 2-DOF arm on a 1-DOF flexible base (paper Figs 2-13)",
    "spatial": "Spatial study: 4-DOF arm on a 6-DOF flexible base (paper Figs 15-17)",
}


def _verdict(claim: Mapping[str, Any]) -> str:
    """A claim's verdict (:data:`VERDICTS`; a claim without one, as 0.2 wrote them, from its ``holds``)."""
    return str(claim.get("verdict") or ("holds" if claim["holds"] else "does not hold"))


def _report(out: Path, studies: Mapping[str, dict[str, Any]], figures: Mapping[str, list[Path]],
            params: Mapping[str, str], command: str, quick: bool) -> str:
    lines = ["# Reproduction of Salehi & Vossoughi, section VI (SMIC with AVCB / AVEE)", "",
             f"Regenerate with `{command}`.", ""]
    if quick:
        lines += [f"**Quick mode**: shortened runs ({', '.join(f'{k} {v:g} s' for k, v in QUICK_DURATIONS.items())})"
                  " for tests; the steady-state numbers and settling times are not meaningful.", ""]
    lines += ["Our numbers do not match the paper's to the digit: the paper leaves the impedance gains, the "
              "trajectory and the timing unstated (docs/design.md §6), so the claims tested are the orderings and the "
              "tracking. Metric definitions: docs/design.md §7 (`fbmm/run_metrics.py`). In the tables `< x` means the "
              "paper says \"damped before x\", `~ x` \"about x\", `-` not available.", ""]
    for name, cmp_ in studies.items():
        lines += [f"## {_STUDY_TITLES.get(name, name)}", "", "### Runs", ""]
        for case, entry in cmp_["cases"].items():
            status = entry["status"] + (f": {entry['message']}" if entry.get("message") else "")
            sim = entry.get("simulated_s")
            lines.append(f"- `{case}`: {status}; simulated {_fmt(sim)} s in {_fmt(entry['wall_time_s'])} s "
                         f"(`{name}/{case}/run.npz`, `{name}/{case}/metrics.json`)")
        lines += ["", "### Metrics beside the paper's numbers", "", "```text", format_table(cmp_), "```", "",
                  "### The paper's claims on our numbers", ""]
        for i, c in enumerate(cmp_.get("claims", []), 1):
            lines.append(f"{i}. **{_verdict(c)}**: {c['claim']}. Paper: {c['paper']}. Ours: {c['ours']}.")
        if not cmp_.get("claims"):
            lines.append("(no claims for this study)")
        lines += ["", "### Figures", ""]
        for p in figures.get(name, []):
            rel = p.relative_to(out) if p.is_relative_to(out) else p
            lines.append(f"![{p.stem}]({rel.as_posix()})")
        lines += ["", "### Scenario parameters (paper values and our assumptions)", "", "```text", params[name],
                  "```", ""]
    return "\n".join(lines)


#: The runs :func:`reproduce` writes a replay of (``<study>/<case>/replay.html``): the paper's AVEE case of each study.
REPLAYS: tuple[tuple[str, str], ...] = (("planar", "avee"), ("spatial", "avee"))

_INDEX_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1150px; margin: 0 auto; padding: 1em 1.5em; color: #222; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; } h3 { font-size: 1.05em; }
table { border-collapse: collapse; font-size: 13px; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 2px 7px; text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; } th { background: #f3f3f3; }
.holds { color: #176a17; } .same { color: #7a5b00; } .fails { color: #a31515; }
.note { color: #555; font-size: 0.92em; }
figure { display: inline-block; margin: 0.4em; vertical-align: top; } figure img { max-width: 540px; width: 100%; }
figcaption { font-size: 0.85em; color: #555; } pre { font-size: 12px; overflow-x: auto; }
a.replay { font-weight: 600; }
"""


def _rel(path: Path, out: Path) -> str:
    """``path`` relative to ``out`` as a URL path (what a page in ``out`` links to)."""
    return (path.relative_to(out) if path.is_relative_to(out) else path).as_posix()


def _index(out: Path, studies: Mapping[str, dict[str, Any]], figures: Mapping[str, list[Path]],
           replays: Mapping[str, Path | str], params: Mapping[str, str], command: str, quick: bool) -> str:
    """``index.html``: one page, opened from ``file://`` with no server, of what :func:`reproduce` wrote.

    The metric tables (:func:`table_cells`, the strings of ``report.md``), the claims, the figures (``<img>`` of
    the PNGs beside it, by relative path), links to the replays, runs and metrics files, and the parameter tables.
    """
    e = html.escape
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             "<title>fbmm: reproduction of Salehi &amp; Vossoughi, section VI</title>",
             f"<style>{_INDEX_STYLE}</style>", "</head>", "<body>",
             "<h1>Reproduction of Salehi &amp; Vossoughi, section VI (SMIC with AVCB / AVEE)</h1>",
             f"<p>Regenerate with <code>{e(command)}</code>. This page, the figures and the replays open from the "
             "folder with no server; the same numbers are in <a href=\"report.md\">report.md</a> and "
             "<a href=\"comparison.json\">comparison.json</a>. Metric definitions: docs/design.md §7; in the tables "
             "<code>&lt; x</code> means the paper says \"damped before x\", <code>~ x</code> \"about x\", "
             "<code>-</code> not available.</p>"]
    if quick:
        parts.append('<p class="note"><b>Quick mode</b>: shortened runs; the steady-state numbers and settling '
                     "times are not meaningful.</p>")
    parts.append("<p>" + " · ".join(f'<a href="#{e(n)}">{e(_STUDY_TITLES.get(n, n))}</a>' for n in studies) + "</p>")
    for name, cmp_ in studies.items():
        parts += [f'<h2 id="{e(name)}">{e(_STUDY_TITLES.get(name, name))}</h2>', "<h3>Replays</h3>", "<ul>"]
        for key, target in replays.items():
            if key.startswith(f"{name}/"):
                if isinstance(target, Path):
                    parts.append(f'<li><a class="replay" href="{e(_rel(target, out))}">replay of {e(key)}</a> '
                                 "(robot, surface, EE path, force arrows; plays in the browser)</li>")
                else:
                    parts.append(f"<li>{e(key)}: no replay ({e(target)})</li>")
        parts += ["</ul>", "<h3>Runs</h3>", "<ul>"]
        for case, entry in cmp_["cases"].items():
            status = entry["status"] + (f": {entry['message']}" if entry.get("message") else "")
            parts.append(f"<li><code>{e(case)}</code>: {e(status)}; simulated {e(_fmt(entry.get('simulated_s')))} s "
                         f'(<a href="{e(name)}/{e(case)}/metrics.json">metrics.json</a>, '
                         f'<a href="{e(name)}/{e(case)}/run.npz">run.npz</a>)</li>')
        header, body = table_cells(cmp_)
        parts += ["</ul>", "<h3>Metrics beside the paper's numbers</h3>", "<table>",
                  "<tr>" + "".join(f"<th>{e(c)}</th>" for c in header) + "</tr>",
                  *("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in body), "</table>"]
        parts += [f'<p class="note">{e(line.strip())}</p>' for line in table_notes(cmp_)]
        parts += ["<h3>The paper's claims on our numbers</h3>", "<ol>"]
        for c in cmp_.get("claims", []):
            verdict = _verdict(c)
            cls = {"holds": "holds", "the same": "same"}.get(verdict, "fails")
            parts.append(f'<li class="{cls}"><b>{verdict}</b>: {e(c["claim"])}. Paper: {e(c["paper"])}. '
                         f"Ours: {e(c['ours'])}.</li>")
        parts += ["</ol>", "<h3>Figures</h3>"]
        for p in figures.get(name, []):
            parts.append(f'<figure><a href="{e(_rel(p, out))}"><img src="{e(_rel(p, out))}" alt="{e(p.stem)}"></a>'
                         f"<figcaption>{e(p.stem)}</figcaption></figure>")
        parts += ["<h3>Scenario parameters</h3>",
                  f"<details><summary>paper values and our assumptions</summary><pre>{e(params[name])}</pre></details>"]
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)


def _replays_of(out: Path, name: str, results: Mapping[str, Result | None]) -> list[tuple[str, Result | None, Path]]:
    """The replays of :data:`REPLAYS` for study ``name``: ``(key "study/case", its run or None, file)``."""
    return [(f"{study}/{case}", _usable(results.get(case)), out / study / case / "replay.html")
            for study, case in REPLAYS if study == name]


def _write_replay(res: Result | None, path: Path) -> Path | str:
    """One replay file (a module-level function, so that a worker process can run it), or why there is none."""
    if res is None:
        return "the run has no samples"
    try:
        return replay_from_result(res, path)  # a meshcat scene in this process (fbmm.viz.static_scene)
    except (ImportError, MeshcatServerError) as exc:  # the replay needs meshcat (extra "viz")
        return f"meshcat is not available: {exc}"


@contextlib.contextmanager
def _fewer_collections() -> Iterator[None]:
    """Raise the collector's young threshold to :data:`GC_YOUNG_THRESHOLD` (forked workers inherit it); restore it.

    A threshold of 0 (automatic collection off) or one already higher is left alone.
    """
    before = gc.get_threshold()
    if 0 < before[0] < GC_YOUNG_THRESHOLD:
        gc.set_threshold(GC_YOUNG_THRESHOLD, *before[1:])
    try:
        yield
    finally:
        gc.set_threshold(*before)


@_fewer_collections()
def reproduce(out_dir: str | Path, *, quick: bool = False, progress: Progress | None = None,
              studies: Sequence[str] = ("planar", "spatial"), replays: bool = True,
              timings: dict[str, float] | None = None, workers: int | None = None) -> Path:
    """Run both studies, every case; write runs, metrics, figures, replays, reports and ``index.html``.

    Args:
        out_dir: Output folder (created when missing; existing files are overwritten).
        quick: Shortened runs (:data:`QUICK_DURATIONS`: planar 2.2 s, spatial 2.5 s) for tests.
        progress: Called as ``progress("<study>/<case>", fraction)`` while each case runs.
        studies: The studies to run, from ``"planar"`` and ``"spatial"``.
        replays: Also write the replays of :data:`REPLAYS` (``<study>/avee/replay.html``; needs meshcat, the extra
            "viz").
        timings: Filled with the wall time [s] of each phase of this process: ``"<study>/runs_and_metrics"``,
            ``"<study>/started"`` (handing the study's replays and figures to the workers, or making them here),
            ``"<study>/save"``, ``"figures_and_replays"`` (after the last study: making those no worker has started
            and waiting for the others) and ``"report"`` (``benchmarks/bench_reproduce.py`` reports them).
        workers: Processes making the figures and replays beside this one (:class:`sims.background.Background`),
            which, its studies done, makes those no worker has started yet (:meth:`Background.finish`): default one
            fewer than the available CPUs, at most :data:`MAX_FIGURE_WORKERS`; 0 makes them all here, after each
            study's runs. Where forking is not safe (not Linux, or a process running threads) they are made here
            whatever this says.

    While it runs, Python's cyclic garbage collector starts a young collection every :data:`GC_YOUNG_THRESHOLD`
    allocations (Python's default is 700); the previous threshold is restored afterwards.

    Returns:
        Path: The written ``out_dir/report.md``.

    Notes:
        Writes ``<study>/<case>/run.npz`` (+ ``run.json``, :meth:`~fbmm.result.Result.save`; the partial result
        of a diverged run) and ``<study>/<case>/metrics.json``; ``figures/<study>_*.png``
        (:func:`write_figures`); ``comparison.json`` (``{"schema", "quick", "command", "studies": {study:
        comparison with its "claims"}}``); ``report.md``; ``<study>/avee/replay.html`` (standalone replays); and
        ``index.html``, the page to open first: the tables, claims and figures of ``report.md`` with links to the
        replays and files, one self-contained HTML file that works from ``file://`` (images by relative path). A
        diverged case is recorded with status ``"diverged"`` and its message; the other cases go on.
    """
    bad = [s for s in studies if s not in PAPER]
    if bad or not studies:
        raise ParameterError("studies", list(studies), f"a non-empty list from {sorted(PAPER)}")
    out = output_folder(out_dir, "out_dir")
    command = f"fbmm reproduce --out {out}" + (" --quick" if quick else "")
    comparisons: dict[str, dict[str, Any]] = {}
    figures: dict[str, list[Path]] = {}
    params: dict[str, str] = {}
    replay_files: dict[str, Path | str] = {}
    times = timings if timings is not None else {}
    clock = time.perf_counter()

    def phase(label: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        times[label] = now - clock
        clock = now

    # The figures and replays are made in worker processes (sims.background: forked, so made first) while this
    # process runs the next study; where forking is not safe they are made here, the same files.
    fig_dir = out / "figures"
    if workers is None:
        # This process runs the studies and then helps with what is left (Background.finish): one CPU each. Eleven
        # tasks of 0.05-0.5 s, and each worker first imports matplotlib (~0.45 s): more than four cannot pay.
        workers = min(available_cpus() - 1, MAX_FIGURE_WORKERS)
    background = Background(workers=workers, initializer=_warm_plots)
    # every figure and replay: (which, its call, its future); a call is submitted as it is and redone here if need be
    tasks: list[tuple[tuple[str, str], functools.partial[Any], Future[Any]]] = []
    try:
        for name in studies:
            overrides: dict[str, Any] = {"duration": QUICK_DURATIONS[name]} if quick else {}
            cb = (lambda case, f, n=name: progress(f"{n}/{case}", f)) if progress is not None else None
            cmp_, results = _compare_with_results(name, cb, overrides)
            cmp_["claims"] = claims(cmp_)
            phase(f"{name}/runs_and_metrics")
            for case in results:
                (out / name / case).mkdir(parents=True, exist_ok=True)  # before a worker writes a replay there
            # the replays first: each is the longest single task
            for key, res, path in (_replays_of(out, name, results) if replays else []):
                if progress is not None:
                    progress(f"{key} replay", 0.0)
                call: functools.partial[Any] = functools.partial(_write_replay, res, path)
                tasks.append((("replay", key), call, background.submit(call)))
            stems, usable = _study_figures(name, results)
            figures[name] = []
            for stem in stems:
                call = functools.partial(_render_figure, name, stem, usable, fig_dir, 90.0)
                tasks.append((("figure", name), call, background.submit(call)))
            phase(f"{name}/started")
            for case, res in results.items():
                case_dir = out / name / case
                if res is not None:
                    res.save(case_dir / "run.npz")
                (case_dir / "metrics.json").write_text(_dump(cmp_["cases"][case]))
            phase(f"{name}/save")
            params[name] = _params_text(name, results, overrides)
            comparisons[name] = cmp_
        # what no worker has started yet is made here, from the last; a worker that died (killed, out of memory)
        # leaves its task here too
        made = background.finish([t[2] for t in tasks], [t[1] for t in tasks])
        for ((kind, key), _, _), made_one in zip(tasks, made, strict=True):
            if kind == "figure":
                figures[key].append(made_one)
            else:
                replay_files[key] = made_one
                if progress is not None:
                    progress(f"{key} replay", 1.0)
        phase("figures_and_replays")
    finally:
        background.close()
    doc = {"schema": "fbmm-reproduce/1", "quick": quick, "command": command, "studies": comparisons}
    (out / "comparison.json").write_text(_dump(doc))
    report = out / "report.md"
    report.write_text(_report(out, comparisons, figures, params, command, quick))
    atomic_write(out / "index.html", _index(out, comparisons, figures, replay_files, params, command, quick))
    phase("report")
    return report
