"""Beyond-the-paper studies on the sweep engine (issue 6): gain maps, sensor noise, robustness Monte Carlo.

Each study is a set of planar runs executed by :func:`fbmm.sweep.run_sweep` (resumable: rerunning a study skips
the runs already in its ``results.csv``), then summarised into a dict, a Markdown table and PNG figures.
``docs/STUDIES.md`` reports them; regenerate with::

    python -m sims.studies gain-maps  [--out results/studies] [--img docs/img] [--workers 2] [--duration 3]
    python -m sims.studies noise      [...]
    python -m sims.studies robustness [...] [--samples 30] [--seed 0]
    python -m sims.studies all        [...]

gain-maps
    AVCB and AVEE over a (K_D, K_P) grid of 0.25, 1, 4, 16 x the paper's values (the paper's K_I kept): base
    settling time and peak active force.
noise
    accelerometer and force-sensor white noise (one at a time, two seeds each) per vibration controller:
    tracking and settling metrics plus steady-state fluctuations (:func:`noise_case`).
robustness
    Monte Carlo over wall stiffness (100–10000 N/m, log-uniform), suspension stiffness ``robot_k`` (±50 %),
    friction μ (0–0.6) and a payload (0–2 kg, see :func:`payload_overrides`), the same draws for every
    controller: fraction of runs that stay stable and within the force tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers import PAPER_GAINS
from fbmm.errors import FbmmError, ParameterError
from fbmm.sweep import random_samples, read_results, run_id, run_sweep
from fbmm.validation import check_integer, check_real
from sims.scenario import load_scenario, run
from sims.scenario_sweep import build_cases, case_metrics, run_case

__all__ = ["gain_maps", "noise", "robustness", "noise_case", "robustness_case", "payload_overrides", "main",
           "STEADY_WINDOW", "FORCE_TOLERANCE"]

#: Window [s] at the end of a run over which steady-state fluctuations are measured.
STEADY_WINDOW = 0.5
#: Relative contact-force tolerance of the robustness study: |F_steady − F_d| <= 10 % of F_d.
FORCE_TOLERANCE = 0.10
#: Per vibration controller: the names of its K_D and K_P and the paper's values of them (the gain maps' axes).
GAINS = {vib: (paper.names[1], paper.names[2], paper.gains.K_D, paper.gains.K_P) for vib, paper in PAPER_GAINS.items()}
VIBS = ("none", "avcb", "avee")


# --------------------------------------------------------------------------------------------------
# Run functions (picklable, module level)
# --------------------------------------------------------------------------------------------------
def _steady_std(t: np.ndarray, y: np.ndarray) -> float:
    mask = t >= t[-1] - STEADY_WINDOW
    return float(np.std(y[mask]))


def _steady_rms(t: np.ndarray, y: np.ndarray) -> float:
    mask = t >= t[-1] - STEADY_WINDOW
    return float(np.sqrt(np.mean(y[mask] ** 2)))


def noise_case(params: Mapping[str, Any]) -> dict[str, Any]:
    """``run_case`` plus steady-state fluctuation metrics over the last :data:`STEADY_WINDOW` seconds.

    ``active_force_rms_steady_N``: RMS of the active force (``Result.active_force``, ``Σ|F_i|``);
    ``contact_force_std_steady_N``: std of the normal contact force; ``base_std_steady_m``: std of the base
    deflection ``y``; ``ee_normal_std_steady_m``: std of the world EE height (the planar surface normal is world
    z); ``contact_losses``: how often the contact opened again after the first touch (bounces).
    """
    p = dict(params)
    sc = load_scenario(p.pop("scenario"), p.pop("vibration", "none"), p.pop("controller", "smic"), **p)
    res = run(sc)
    m = case_metrics(res)
    t = res.t
    m["active_force_rms_steady_N"] = _steady_rms(t, res.active_force)
    fn = res.contact_normal_force
    onset = m.get("contact_onset_s")
    # Contact losses after the first touch (bounces): falling edges of "in contact" after the onset.
    touching = fn > 0
    m["contact_losses"] = int(np.count_nonzero(touching[:-1] & ~touching[1:])) if onset is not None else 0
    m["contact_force_std_steady_N"] = _steady_std(t, res.contact_normal_force)
    m["base_std_steady_m"] = _steady_std(t, res.q[:, sc.robot.q_names.index("y")])
    m["ee_normal_std_steady_m"] = _steady_std(t, res.ee_position[:, 2])
    return m


def payload_overrides(payload_kg: float, m2: float = 1.0, i2: float = 0.125, l2: float = 0.5) -> dict[str, float]:
    """Scenario overrides that approximate a payload at the EE by a heavier link 2.

    The planar xacro keeps link 2's centre of mass at L2/2, so a tip payload ``m_p`` becomes ``robot_m2 = m2 + m_p``
    and ``robot_I2 = I2 + ¾·m_p·L2²``: the inertia about the elbow then equals the tip payload's (``m_p·L2²``),
    while its gravity moment about the elbow is half the true one (the payload acts at L2/2, not L2).
    """
    payload_kg = check_real("payload_kg", payload_kg, "a mass >= 0 [kg]", lambda m: m >= 0)
    return {"robot_m2": m2 + payload_kg, "robot_I2": i2 + 0.75 * payload_kg * l2 * l2}


def robustness_case(params: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`noise_case` with ``payload_kg`` mapped by :func:`payload_overrides`."""
    p = dict(params)
    payload = float(p.pop("payload_kg", 0.0))
    if payload:
        p.update(payload_overrides(payload))
    return noise_case(p)


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------
def _rows(directory: Path, cases: Sequence[Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The table's rows (only those of ``cases`` when given: a folder may hold earlier studies' runs too)."""
    rows = read_results(directory / "results.csv")
    if cases is None:
        return rows
    ids = {run_id(c) for c in cases}
    return [r for r in rows if r["run_id"] in ids]


def _plt() -> Any:
    import matplotlib  # extra "plot": imported only when a study draws its figures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _value_and_tag(row: Mapping[str, Any], metric: str) -> tuple[float | None, str]:
    """A row's metric and how to label it: ``""`` (a value), ``"div."`` (the run failed), ``"n.s."`` (not settled)."""
    if row["status"] != "ok":
        return None, "div."
    value = row.get(metric)
    stem = metric.removesuffix("_settling_time_s")
    if value is None and stem != metric and row.get(f"{stem}_settled") is False:
        return None, "n.s."
    return (None if value is None else float(value)), ""


def _factors(size: int) -> list[float]:
    """``size`` gain factors spaced by 4x from a quarter of the paper's (1x included): 0.25, 1, 4, 16, ..."""
    if size < 2:
        raise ParameterError("size", size, "a grid size >= 2")
    return [4.0 ** (i - 1) for i in range(size)]


# --------------------------------------------------------------------------------------------------
# Studies
# --------------------------------------------------------------------------------------------------
def gain_maps(out: str | Path = "results/studies", *, img: str | Path = "docs/img", workers: int = 2,
              duration: float = 3.0, size: int = 4, progress: bool = True) -> dict[str, Any]:
    """AVCB and AVEE over (K_D, K_P) = paper × 4^k (k = −1, 0, 1, ...): settling time and peak active force maps."""
    out, img = Path(out), Path(img)
    summary: dict[str, Any] = {"duration_s": duration, "factors": _factors(size)}
    base_cases = build_cases("planar", "none", base={"duration": duration})
    all_cases = {}
    for vib, (kd, kp, kd0, kp0) in GAINS.items():
        grid_axes = {kd: [kd0 * f for f in _factors(size)], kp: [kp0 * f for f in _factors(size)]}
        all_cases[vib] = build_cases("planar", vib, base={"duration": duration}, grid_axes=grid_axes)
    # Every name and value is valid: now run (one table per controller, and the passive reference).
    run_sweep(run_case, base_cases, out / "gain_map_none", workers=1, progress=progress, label="none")
    ref = _rows(out / "gain_map_none", base_cases)[0]
    summary["none"] = {k: ref.get(k) for k in ("base_settling_time_s", "contact_force_settling_time_s")}
    plt = _plt()
    for vib, (kd, kp, _, _) in GAINS.items():
        run_sweep(run_case, all_cases[vib], out / f"gain_map_{vib}", workers=workers, progress=progress,
                  label=f"gain map {vib}")
        rows = _rows(out / f"gain_map_{vib}", all_cases[vib])
        kds = sorted({r[f"param.{kd}"] for r in rows})
        kps = sorted({r[f"param.{kp}"] for r in rows})
        maps: dict[str, np.ndarray] = {}
        tags: dict[str, list[list[str]]] = {}
        for metric in ("base_settling_time_s", "peak_active_force_contact_N", "contact_force_settling_time_s"):
            grid = np.full((len(kps), len(kds)), np.nan)
            tag = [["" for _ in kds] for _ in kps]
            for r in rows:
                i, j = kps.index(r[f"param.{kp}"]), kds.index(r[f"param.{kd}"])
                val, tag[i][j] = _value_and_tag(r, metric)
                grid[i, j] = np.nan if val is None else val
            maps[metric], tags[metric] = grid, tag
        summary[vib] = {"K_D": kds, "K_P": kps, **{k: v.tolist() for k, v in maps.items()},
                        "tags": tags, "statuses": sorted({r["status"] for r in rows})}
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        for ax, metric, title, cmap in ((axes[0], "base_settling_time_s", "base settling time [s]", "viridis_r"),
                                        (axes[1], "peak_active_force_contact_N", "peak active force in contact [N]",
                                         "magma_r")):
            data = maps[metric]
            im = ax.imshow(data, origin="lower", cmap=cmap, aspect="auto")
            ax.set_xticks(range(len(kds)), [f"{x:g}" for x in kds])
            ax.set_yticks(range(len(kps)), [f"{x:g}" for x in kps])
            ax.set_xlabel(f"{kd} [N·s/m]")
            ax.set_ylabel(f"{kp} [N/m]")
            ax.set_title(f"{vib.upper()}: {title}")
            for (i, j), val in np.ndenumerate(data):
                ax.text(j, i, tags[metric][i][j] or f"{val:.3g}", ha="center", va="center",
                        color="k", fontsize=9, bbox={"facecolor": "white", "alpha": 0.7, "lw": 0, "pad": 1.5})
            ax.add_patch(plt.Rectangle((kds.index(GAINS[vib][2]) - 0.5, kps.index(GAINS[vib][3]) - 0.5), 1, 1,
                                       fill=False, ec="cyan", lw=2))
            fig.colorbar(im, ax=ax)
        fig.suptitle(f"planar, {duration:g} s runs, K_I at the paper's value; cyan: the paper's gains; passive "
                     f"base settles at {_fmt(summary['none']['base_settling_time_s'])} s", fontsize=9)
        fig.tight_layout()
        img.mkdir(parents=True, exist_ok=True)
        fig.savefig(img / f"gain_map_{vib}.png", dpi=100)
        plt.close(fig)
    return summary


def noise(out: str | Path = "results/studies", *, img: str | Path = "docs/img", workers: int = 2,
          duration: float = 3.0, accel_levels: Sequence[float] = (0.0, 0.1, 0.3, 1.0),
          force_levels: Sequence[float] = (0.0, 0.05, 0.2, 0.5), seeds: Sequence[int] = (0, 1),
          progress: bool = True) -> dict[str, Any]:
    """Accelerometer and force-sensor noise, one at a time, for every vibration controller."""
    out, img = Path(out), Path(img)
    cases: list[dict[str, Any]] = []
    for vib in VIBS:
        cases += build_cases("planar", vib, base={"duration": duration},
                             grid_axes={"noise_accel": list(accel_levels), "seed": list(seeds)})
        cases += build_cases("planar", vib, base={"duration": duration},
                             grid_axes={"noise_force": list(force_levels), "seed": list(seeds)})
    run_sweep(noise_case, cases, out / "noise", workers=workers, progress=progress, label="noise")
    every = _rows(out / "noise", cases)
    rows = [r for r in every if r["status"] == "ok"]
    metrics = ("base_settling_time_s", "contact_force_settling_time_s", "ee_tangential_rms_error_m",
               "contact_force_steady_error_N", "active_force_rms_steady_N", "contact_force_std_steady_N",
               "base_std_steady_m", "ee_normal_std_steady_m")
    summary: dict[str, Any] = {"duration_s": duration, "seeds": list(seeds), "not_ok": 0}
    summary["not_ok"] = sum(1 for r in every if r["status"] != "ok")
    plt = _plt()
    for kind, levels in (("accel", accel_levels), ("force", force_levels)):
        key, other = f"param.noise_{kind}", f"param.noise_{'force' if kind == 'accel' else 'accel'}"
        table: dict[str, dict[str, list[float | str | None]]] = {}
        for vib in VIBS:
            table[vib] = {}
            for metric in metrics:
                means: list[float | str | None] = []
                for lev in levels:
                    sel = [r for r in rows if r["param.vibration"] == vib and r.get(key) == lev and not r.get(other)]
                    got = [_value_and_tag(r, metric) for r in sel]
                    unsettled = sum(tag == "n.s." for _, tag in got)
                    vals = [v for v, _ in got if v is not None]
                    if unsettled:  # a mean over the settled runs only would hide the others
                        means.append(f"n.s. ({unsettled} of {len(sel)})")
                    else:
                        means.append(float(np.mean(vals)) if vals else None)
                table[vib][metric] = means
        summary[kind] = {"levels": list(levels), "table": table}
        fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
        for ax, metric, label in ((axes[0], "base_settling_time_s", "base settling time [s]"),
                                  (axes[1], "contact_force_std_steady_N", "contact force std, steady [N]"),
                                  (axes[2], "base_std_steady_m", "base deflection std, steady [m]"),
                                  (axes[3], "active_force_rms_steady_N", "active force RMS, steady [N]")):
            marks: list[tuple[float, str]] = []
            for vib in VIBS:
                ys = [v if isinstance(v, float) else np.nan for v in table[vib][metric]]
                (line,) = ax.plot(list(levels), ys, "o-", label=vib)
                marks += [(lev, line.get_color()) for lev, v in zip(levels, table[vib][metric], strict=True)
                          if isinstance(v, str)]
            for lev, color in marks:  # a run that did not settle has no settling time: say so on the plot
                ax.annotate("not settled", (lev, 1.0), xycoords=("data", "axes fraction"), ha="center", va="top",
                            color=color, fontsize=7)
            ax.set_xlabel("accelerometer noise σ [m/s²]" if kind == "accel" else "force-sensor noise σ [N]")
            ax.set_title(label, fontsize=9)
            ax.grid(True, alpha=0.3)
        axes[0].legend()
        fig.suptitle(f"planar, {duration:g} s, mean of seeds {list(seeds)}", fontsize=9)
        fig.tight_layout()
        img.mkdir(parents=True, exist_ok=True)
        fig.savefig(img / f"noise_{kind}.png", dpi=100)
        plt.close(fig)
    return summary


ROBUST_RANGES: dict[str, tuple[float, float] | tuple[float, float, str]] = {
    "wall_stiffness": (100.0, 10000.0, "log"), "robot_k": (1000.0, 3000.0), "mu": (0.0, 0.6),
    "payload_kg": (0.0, 2.0),
}


def _robust_flags(r: Mapping[str, Any], f_d: float, duration: float) -> tuple[bool, bool]:
    """(stable, within force tolerance) of a robustness row."""
    force = r.get("contact_force_steady_N")
    stable = r["status"] == "ok" and force is not None and force > 0 and r.get("base_settled") is True
    err = r.get("contact_force_steady_error_N")
    within = stable and err is not None and abs(err) <= FORCE_TOLERANCE * f_d
    return stable, within


def robustness(out: str | Path = "results/studies", *, img: str | Path = "docs/img", workers: int = 2,
               duration: float = 3.0, samples: int = 30, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Monte Carlo over wall stiffness, suspension stiffness, friction and payload; the same draws per controller."""
    out, img = Path(out), Path(img)
    draws = random_samples(ROBUST_RANGES, samples, seed)
    for name, spec in ROBUST_RANGES.items():  # names and extreme values, before any run
        for val in spec[:2]:
            over = payload_overrides(float(val)) if name == "payload_kg" else {name: float(val)}
            for vib in VIBS:
                load_scenario("planar", vib, "smic", **{**over, "duration": duration})
    cases = [{"scenario": "planar", "vibration": vib, "controller": "smic", "duration": float(duration), **d}
             for vib in VIBS for d in draws]
    run_sweep(robustness_case, cases, out / "robustness", workers=workers, progress=progress, label="robustness")
    rows = _rows(out / "robustness", cases)
    f_d = float(load_scenario("planar").params["F_d"])
    summary: dict[str, Any] = {"duration_s": duration, "samples": samples, "seed": seed,
                               "ranges": {k: list(v) for k, v in ROBUST_RANGES.items()},
                               "force_tolerance_N": FORCE_TOLERANCE * f_d}
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharey=True)
    for ax, vib in zip(axes, VIBS, strict=True):
        mine = [r for r in rows if r["param.vibration"] == vib]
        flags = [_robust_flags(r, f_d, duration) for r in mine]
        n = len(mine)
        settle = [float(r["base_settling_time_s"]) for r, (st, _) in zip(mine, flags, strict=True) if st]
        summary[vib] = {
            "runs": n, "diverged": sum(r["status"] == "diverged" for r in mine),
            "error": sum(r["status"] == "error" for r in mine),
            "stable_fraction": sum(st for st, _ in flags) / n if n else None,
            "within_tolerance_fraction": sum(w for _, w in flags) / n if n else None,
            "median_base_settling_s": float(np.median(settle)) if settle else None,
            "worst_force_error_N": max((abs(r["contact_force_steady_error_N"]) for r, (st, _) in
                                        zip(mine, flags, strict=True) if st), default=None),
            "bounce_fraction": sum((r.get("contact_losses") or 0) > 0 for r in mine) / n if n else None,
            "median_peak_force_ratio": float(np.median([r["peak_contact_force_N"] / f_d for r in mine
                                                        if r.get("peak_contact_force_N") is not None]))
            if n else None,
            "worst_peak_force_ratio": max((r["peak_contact_force_N"] / f_d for r in mine
                                          if r.get("peak_contact_force_N") is not None), default=None),
        }
        for r, (st, w) in zip(mine, flags, strict=True):
            color = "tab:green" if w else "tab:orange" if st else "tab:red"
            y = r.get("base_settling_time_s") if st else duration
            ax.scatter(r["param.wall_stiffness"], y, c=color, s=15 + 25 * r["param.mu"] / 0.6)
        ax.set_xscale("log")
        ax.set_xlabel("wall stiffness [N/m] (marker size: μ)")
        ax.set_title(f"{vib}: {summary[vib]['within_tolerance_fraction']:.0%} within tolerance, "
                     f"{summary[vib]['stable_fraction']:.0%} stable", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("base settling time [s] (unstable: plotted at the duration)")
    fig.suptitle("planar robustness Monte Carlo: green within force tolerance, orange stable but off, red "
                 "unstable/diverged", fontsize=9)
    fig.tight_layout()
    img.mkdir(parents=True, exist_ok=True)
    fig.savefig(img / "robustness.png", dpi=100)
    plt.close(fig)
    # What the failures have in common: the parameters of the runs outside the tolerance.
    bad = [{k.removeprefix("param."): r[k] for k in r if k.startswith("param.") and
            k.removeprefix("param.") in ROBUST_RANGES} | {"vibration": r["param.vibration"], "status": r["status"]}
           for r in rows if not _robust_flags(r, f_d, duration)[1]]
    summary["outside_tolerance"] = bad
    return summary


# --------------------------------------------------------------------------------------------------
# Reports and the command
# --------------------------------------------------------------------------------------------------
def _gain_map(vib: str, d: Mapping[str, Any], metric: str) -> list[str]:
    """The Markdown rows of one gain map: ``metric`` over the K_P rows and K_D columns, a tag where a run has one."""
    rows = ["| " + GAINS[vib][1] + " \\ " + GAINS[vib][0] + " | " + " | ".join(f"{x:g}" for x in d["K_D"]) + " |",
            "|---" * (len(d["K_D"]) + 1) + "|"]
    for i, kp in enumerate(d["K_P"]):
        rows.append(f"| {kp:g} | " + " | ".join(tag or _fmt(v) for v, tag in
                                                zip(d[metric][i], d["tags"][metric][i], strict=True)) + " |")
    return rows


def markdown(name: str, s: Mapping[str, Any]) -> str:
    """A Markdown table of a study summary."""
    lines: list[str] = []
    if name == "gain-maps":
        for vib in GAINS:
            d = s[vib]
            lines.append(f"\n{vib.upper()} base settling time [s] (rows {GAINS[vib][1]}, columns {GAINS[vib][0]}):\n")
            lines += _gain_map(vib, d, "base_settling_time_s")
            lines.append(f"\n{vib.upper()} peak active force in contact [N]:\n")
            lines += _gain_map(vib, d, "peak_active_force_contact_N")
    elif name == "noise":
        for kind in ("accel", "force"):
            d = s[kind]
            lines.append(f"\n{kind} noise levels {d['levels']}:\n")
            lines.append("| metric | controller | " + " | ".join(f"σ={x:g}" for x in d["levels"]) + " |")
            lines.append("|---" * (len(d["levels"]) + 2) + "|")
            for metric in ("base_settling_time_s", "contact_force_settling_time_s", "ee_tangential_rms_error_m",
                           "contact_force_std_steady_N", "base_std_steady_m", "active_force_rms_steady_N"):
                for vib in VIBS:
                    vals = d["table"][vib][metric]
                    lines.append(f"| {metric} | {vib} | " + " | ".join(_fmt(v) for v in vals) + " |")
    elif name == "robustness":
        lines.append("\n| controller | runs | diverged | stable | within ±10 % F_d | median base settling [s] | "
                     "worst stable force error [N] | runs with bounces | peak force / F_d: median, worst |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for vib in VIBS:
            d = s[vib]
            lines.append(f"| {vib} | {d['runs']} | {d['diverged']} | {d['stable_fraction']:.0%} | "
                         f"{d['within_tolerance_fraction']:.0%} | {_fmt(d['median_base_settling_s'])} | "
                         f"{_fmt(d['worst_force_error_N'])} | {d['bounce_fraction']:.0%} | "
                         f"{_fmt(d['median_peak_force_ratio'])}, {_fmt(d['worst_peak_force_ratio'])} |")
    return "\n".join(lines)


STUDIES: dict[str, Callable[..., dict[str, Any]]] = {"gain-maps": gain_maps, "noise": noise,
                                                      "robustness": robustness}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sims.studies NAME``: run a study (resumable), write its figures, print JSON + Markdown."""
    ap = argparse.ArgumentParser(prog="python -m sims.studies", description=__doc__.split("\n")[0])
    ap.add_argument("study", choices=[*STUDIES, "all"])
    ap.add_argument("--out", default="results/studies", help="folder of the studies' results.csv tables")
    ap.add_argument("--img", default="docs/img", help="folder of the figures")
    ap.add_argument("--workers", type=int, default=2,
                    help="runs at once, on threads of this process (1: one at a time)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--size", type=int, default=4, help="gain-maps: grid size per axis")
    ap.add_argument("--samples", type=int, default=30, help="robustness: Monte-Carlo samples per controller")
    ap.add_argument("--seed", type=int, default=0, help="robustness: seed of the samples")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    names = list(STUDIES) if args.study == "all" else [args.study]
    try:
        check_integer("--workers", args.workers, 1, "an integer >= 1 (runs at once)")  # before any study runs
        for name in names:
            kw: dict[str, Any] = {"out": args.out, "img": args.img, "workers": args.workers,
                                  "duration": args.duration, "progress": not args.quiet}
            if name == "gain-maps":
                kw["size"] = args.size
            if name == "robustness":
                kw.update(samples=args.samples, seed=args.seed)
            s = STUDIES[name](**kw)
            path = Path(args.out) / f"{name}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(s, indent=2, default=float) + "\n")
            print(f"## {name}\n{markdown(name, s)}\n\n(summary: {path})")
    except FbmmError as exc:
        print(f"fbmm: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
