"""Wall and CPU time of ``fbmm reproduce`` (the job ``make demo`` runs), and of a baseline checkout's, from one run.

Each measurement is a fresh interpreter running ``fbmm reproduce --out TMP`` (both studies, every case, metrics,
figures, report), timed from outside: interpreter start, imports, simulation, metrics, figures and files, what a
user waits for; and the CPU time of that process and its workers. ``--baseline DIR`` times the same command of
another fbmm tree (pure Python, e.g. the 0.1.0 release: ``git worktree add ../fbmm-0.1.0 5920ed5``; see
``baseline.py``) in the same run, alternating with this tree, and reports the ratio of the medians. Beside the
job, each tree's two studies alone (``sims.reproduce.compare``: the runs and their metrics, in a fresh process,
timed inside it after the imports) are timed the same way: the part of the job the native engine and kernels
compute. And this tree's job is timed a third way, *without its studies*: the same command in a fresh process whose
two studies (runs and metrics) are replaced by their results computed beforehand by this script and loaded from a
pickle (the loading timed inside the job and subtracted). That is what the job would cost if simulation and control
took no time at all, so the baseline's time over it (``speedup_without_studies``) is the most any speed-up of the
simulation or of the controllers could give the job on this machine (Amdahl's bound).

The job is bound by the CPUs: its wall time cannot go below its CPU time divided by the CPUs it may use
(``cpu_bound_s``), and ``speedup_bound`` (the baseline's wall time over that bound) is the most a job of this much
CPU work could gain on this machine.

Usage::

    python benchmarks/bench_reproduce.py [--quick] [--json PATH] [--repeats N] [--baseline DIR]

JSON keys: ``benchmark, quick, repeats, cpus, current: {runs_s, median_s, cpu_s, cpu_median_s, studies_s,
studies_median_s, without_studies_s, without_studies_median_s, results_load_s}, baseline: {fbmm_version, commit,
runs_s, median_s, cpu_s, cpu_median_s, studies_s, studies_median_s} | null, speedup | null, studies_speedup | null,
speedup_without_studies | null, cpu_bound_s, speedup_bound | null, phases_s, versions, machine, source``.
``without_studies_s``: per run, the wall time of the job without its studies less ``results_load_s`` (that run's
loading of the pickled results, measured inside it). ``studies_s``: per run, ``{"planar": s, "spatial": s}``;
``studies_median_s`` the median of their sums. ``phases_s``: this tree's reproduction timed by phase in this process
(``sims.reproduce.reproduce(timings=...)``: runs and metrics, saving, figures and replays per study, report;
imports excluded), to show where the time goes.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling scripts: versions/machine/source, and the baseline runner
from baseline import baseline_label, baseline_python, check_baseline, describe_baseline, run_timed  # noqa: E402

import sims.reproduce  # noqa: E402 - its study seam is replaced in the job without studies
from sims.background import available_cpus  # noqa: E402
from sims.reproduce import QUICK_DURATIONS, reproduce  # noqa: E402

#: Times the two studies of ``sims.reproduce.compare`` in a fresh process (after its imports); prints JSON.
_STUDIES = """
import json, time
from sims.reproduce import compare
out = {{}}
for name, overrides in {studies!r}.items():
    t0 = time.perf_counter()
    compare(name, **overrides)
    out[name] = time.perf_counter() - t0
print(json.dumps(out))
"""

#: ``fbmm reproduce`` with its studies replaced by results computed beforehand: ``sims.reproduce`` gets each study
#: (runs and metrics) through ``_compare_with_results``; here it returns the pickled ones. Prints the loading time.
_WITHOUT_STUDIES = """
import json, pickle, sys, time
import sims.reproduce
t0 = time.perf_counter()
with open({results!r}, "rb") as fh:
    done = pickle.load(fh)
load = time.perf_counter() - t0
sims.reproduce._compare_with_results = lambda name, progress, overrides: done[name]
from sims.cli.app import main
code = main(["reproduce", "--out", {out!r}, *{extra!r}])
print(json.dumps({{"load_s": load}}))
sys.exit(code)
"""


def _study_overrides(quick: bool) -> dict[str, dict[str, float]]:
    """Each study's overrides of the job (``fbmm reproduce`` or ``--quick``): its shortened duration, or none."""
    return {n: {"duration": d} if quick else {} for n, d in QUICK_DURATIONS.items()}


def save_studies(path: Path, *, quick: bool = False) -> Path:
    """Run both studies here and pickle their results (comparison and runs, per study) to ``path``; returns it."""
    with path.open("wb") as fh:
        pickle.dump({n: sims.reproduce._compare_with_results(n, None, o) for n, o in _study_overrides(quick).items()},
                    fh)
    return path


def without_studies_command(results: Path, out: Path, *, quick: bool = False) -> list[str]:
    """The command of the job without its studies: ``fbmm reproduce --out OUT`` on :func:`save_studies`' results."""
    extra = ["--quick"] if quick else []
    return [sys.executable, "-c", _WITHOUT_STUDIES.format(results=str(results), out=str(out), extra=extra)]


def _tree(runs: list[dict[str, Any]], studies: list[dict[str, float]]) -> dict[str, Any]:
    """One tree's figures: the job's wall and CPU times per run and their medians, the studies' times."""
    return {"runs_s": [r["wall_s"] for r in runs], "median_s": statistics.median(r["wall_s"] for r in runs),
            "cpu_s": [r["cpu_s"] for r in runs], "cpu_median_s": statistics.median(r["cpu_s"] for r in runs),
            "studies_s": studies, "studies_median_s": statistics.median(sum(s.values()) for s in studies)}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; print a table; ``--json PATH`` writes the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fbmm reproduce --quick (shortened runs; a check)")
    ap.add_argument("--json", help="write the figures as JSON to this file")
    ap.add_argument("--repeats", type=int, default=None, help="runs of each tree (default 3; 1 with --quick)")
    ap.add_argument("--baseline", metavar="DIR", help="also time a pure-Python fbmm tree (e.g. 0.1.0)")
    args = ap.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    if repeats < 1:
        ap.error("--repeats >= 1")
    base = check_baseline(args.baseline) if args.baseline else None
    extra = ["--quick"] if args.quick else []
    studies_code = _STUDIES.format(studies=_study_overrides(args.quick))
    runs: dict[str, list[dict[str, Any]]] = {"current": [], "baseline": []}
    studies: dict[str, list[dict[str, float]]] = {"current": [], "baseline": []}
    bare: list[dict[str, Any]] = []  # this tree's job without its studies
    with tempfile.TemporaryDirectory() as tmp:
        done = save_studies(Path(tmp) / "studies.pickle", quick=args.quick)
        for i in range(repeats):
            out = str(Path(tmp) / f"current{i}")
            runs["current"].append(run_timed([sys.executable, "-m", "sims.cli", "reproduce", "--out", out, *extra]))
            studies["current"].append(run_timed([sys.executable, "-c", studies_code], cwd=tmp)["json"])
            bare.append(run_timed(without_studies_command(done, Path(tmp) / f"bare{i}", quick=args.quick), cwd=tmp))
            if base is not None:
                out = str(Path(tmp) / f"baseline{i}")
                code = f"from sims.cli import main\nsys.exit(main(['reproduce', '--out', {out!r}, *{extra!r}]))"
                runs["baseline"].append(run_timed(baseline_python(base, code), cwd=tmp))
                studies["baseline"].append(run_timed(baseline_python(base, studies_code), cwd=tmp)["json"])
        split: dict[str, float] = {}
        reproduce(Path(tmp) / "phases", quick=args.quick, timings=split)
    cur = _tree(runs["current"], studies["current"])
    cur["results_load_s"] = [b["json"]["load_s"] for b in bare]
    cur["without_studies_s"] = [b["wall_s"] - b["json"]["load_s"] for b in bare]
    cur["without_studies_median_s"] = statistics.median(cur["without_studies_s"])
    old = {**describe_baseline(base), **_tree(runs["baseline"], studies["baseline"])} if base else None
    cpus = available_cpus()
    bound = cur["cpu_median_s"] / cpus
    report: dict[str, Any] = {
        "benchmark": "reproduce", "quick": bool(args.quick), "repeats": repeats, "cpus": cpus,
        "current": cur, "baseline": old,
        "speedup": old["median_s"] / cur["median_s"] if old else None,
        "studies_speedup": old["studies_median_s"] / cur["studies_median_s"] if old else None,
        "speedup_without_studies": old["median_s"] / cur["without_studies_median_s"] if old else None,
        "cpu_bound_s": bound, "speedup_bound": old["median_s"] / bound if old else None,
        "phases_s": split,
        "versions": bs.versions(), "machine": bs.machine(), "source": bs.source(),
    }

    def line(label: str, tree: dict[str, Any]) -> str:
        return (f"  {label}: median {tree['median_s']:6.2f} s ({', '.join(f'{x:.2f}' for x in tree['runs_s'])}), "
                f"CPU {tree['cpu_median_s']:.2f} s; the studies alone {tree['studies_median_s']:.2f} s")

    print(f"fbmm reproduce{' --quick' if args.quick else ''}: wall time of a fresh process, {repeats} run(s) each")
    print(line("this tree", cur))
    print(f"  this tree without its studies (their results loaded): median {cur['without_studies_median_s']:6.2f} s "
          f"({', '.join(f'{x:.2f}' for x in cur['without_studies_s'])})")
    if old is not None:
        print(line(f"baseline {baseline_label(old)}", old))
        print(f"  speedup {report['speedup']:.1f}x (the studies alone {report['studies_speedup']:.1f}x); with "
              f"{cpus} CPU(s) this tree's CPU time allows at best {bound:.2f} s, {report['speedup_bound']:.1f}x")
        print(f"  with simulation and control taking no time the job would be at most "
              f"{report['speedup_without_studies']:.1f}x the baseline's")
    else:
        print(f"  with {cpus} CPU(s) this tree's CPU time allows at best {bound:.2f} s")
    print("  phases (this tree, in process): " + ", ".join(f"{k} {v:.2f} s" for k, v in split.items()))
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
