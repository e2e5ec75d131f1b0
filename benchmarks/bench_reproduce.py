"""Wall time of ``fbmm reproduce`` (the job ``make demo`` runs), and of a baseline checkout's, from one run.

Each measurement is a fresh interpreter running ``fbmm reproduce --out TMP`` (both studies, every case, metrics,
figures, report), timed from outside: interpreter start, imports, simulation, metrics, figures and files, what a
user waits for. ``--baseline DIR`` times the same command of another fbmm tree (pure Python, e.g. the 0.1.0
release: ``git worktree add ../fbmm-0.1.0 v0.1.0``; see ``baseline.py``) in the same run, alternating with this
tree, and reports the ratio of the medians.

Usage::

    python benchmarks/bench_reproduce.py [--quick] [--json PATH] [--repeats N] [--baseline DIR]

JSON keys: ``benchmark, quick, repeats, cpu_count, current: {runs_s, median_s}, baseline: {fbmm_version,
commit, runs_s, median_s} | null, speedup | null, phases_s, versions, machine, source``. ``phases_s``: this
tree's reproduction timed by phase in this process (``sims.reproduce.reproduce(timings=...)``: runs and
metrics, saving, figures and replays per study, report; imports excluded), to show where the time goes.
"""

from __future__ import annotations

import argparse
import os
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

from sims.reproduce import reproduce  # noqa: E402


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
    current: list[float] = []
    before: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            out = str(Path(tmp) / f"current{i}")
            current.append(run_timed([sys.executable, "-m", "sims.cli", "reproduce", "--out", out, *extra])["wall_s"])
            if base is not None:
                out = str(Path(tmp) / f"baseline{i}")
                code = f"from sims.cli import main\nsys.exit(main(['reproduce', '--out', {out!r}, *{extra!r}]))"
                before.append(run_timed(baseline_python(base, code), cwd=tmp)["wall_s"])
        split: dict[str, float] = {}
        reproduce(Path(tmp) / "phases", quick=args.quick, timings=split)
    med = statistics.median(current)
    report: dict[str, Any] = {
        "benchmark": "reproduce", "quick": bool(args.quick), "repeats": repeats, "cpu_count": os.cpu_count(),
        "current": {"runs_s": current, "median_s": med},
        "baseline": ({**describe_baseline(base), "runs_s": before, "median_s": statistics.median(before)}
                     if base else None),
        "speedup": statistics.median(before) / med if base else None,
        "phases_s": split,
        "versions": bs.versions(), "machine": bs.machine(), "source": bs.source(),
    }
    print(f"fbmm reproduce{' --quick' if args.quick else ''}: wall time of a fresh process, {repeats} run(s) each")
    print(f"  this tree : median {med:6.2f} s  ({', '.join(f'{x:.2f}' for x in current)})")
    if base is not None:
        print(f"  baseline  : median {report['baseline']['median_s']:6.2f} s  "
              f"({', '.join(f'{x:.2f}' for x in before)}) {baseline_label(report['baseline'])}")
        print(f"  speedup {report['speedup']:.1f}x")
    print("  phases (this tree, in process): " + ", ".join(f"{k} {v:.2f} s" for k, v in split.items()))
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
