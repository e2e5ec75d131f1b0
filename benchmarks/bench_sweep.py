"""Sweep throughput: runs per second with 1 worker (in process) and 2 Dask workers, and the parallel efficiency.

The cases are a grid over the AVEE damping gain of the planar scenario (``K_eD``), each a full closed-loop run of
``--duration`` seconds (contact made at ~0.5 s: the approach is moved early), run by the sweep engine
(:func:`fbmm.sweep.run_sweep` with ``sims.scenario_sweep.run_case``, writing ``results.csv`` as ``fbmm sweep`` does).

1 worker
    ``run_sweep(workers=1)``: in this process, after one warm-up run (imports, first scenario build).
2 workers
    a ``distributed.LocalCluster`` of two single-threaded worker processes on 127.0.0.1; its start-up and a
    warm-up run on each worker (imports) are timed apart, then ``run_sweep(scheduler=address)`` is timed: the
    steady-state throughput. ``cold_runs_per_s`` includes start-up and warm-up (what a one-off sweep of this
    size sees).

efficiency = (runs/s with 2 workers) / (2 × runs/s with 1 worker). On a 2-core machine the scheduler, the client
and the table writes share the cores with the workers, so 1.0 is out of reach.

baseline
    ``--baseline DIR`` also measures the 1-worker throughput of another, pure-Python fbmm tree (e.g. the 0.1.0
    release, ``git worktree add ../fbmm-0.1.0 5920ed5``; see ``baseline.py``) on the same cases, in a fresh
    interpreter, in the same run, and reports the ratio.

Usage::

    python benchmarks/bench_sweep.py [--quick] [--json PATH] [--cases N] [--duration S] [--baseline DIR]

JSON keys: ``benchmark, quick, cases, duration_s, cpu_count, one_worker, two_workers, speedup, efficiency,
baseline (null, or fbmm_version, commit, runs_per_s, elapsed_s), throughput_vs_baseline (null or a ratio),
versions, machine, source``; ``one_worker``: ``elapsed_s, runs_per_s``; ``two_workers``: ``cluster_start_s, warmup_s,
elapsed_s, runs_per_s, cold_runs_per_s``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import fbmm

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling scripts: versions/machine/source, and the baseline runner
from baseline import baseline_label, baseline_python, check_baseline, describe_baseline, run_timed  # noqa: E402

from fbmm.sweep import execute, local_cluster, run_sweep  # noqa: E402
from sims.scenario_sweep import build_cases, run_case  # noqa: E402

FAST = {"approach_start": 0.1, "approach_end": 0.6}


def cases(n: int, duration: float) -> list[dict[str, Any]]:
    """``n`` distinct planar AVEE cases (K_eD from 3.5 to 14 N·s/m)."""
    gains = [float(x) for x in np.round(np.linspace(3.5, 14.0, n), 6)]
    return build_cases("planar", "avee", base={**FAST, "duration": duration}, grid_axes={"K_eD": gains})


def bench_one(todo: list[dict[str, Any]], tmp: Path) -> dict[str, float]:
    """In-process throughput (after a warm-up run)."""
    execute(run_case, {**todo[0], "duration": 0.2})
    t0 = time.perf_counter()
    summary = run_sweep(run_case, todo, tmp / "one", workers=1, progress=False)
    elapsed = time.perf_counter() - t0
    assert summary.ran == len(todo), summary
    return {"elapsed_s": elapsed, "runs_per_s": len(todo) / elapsed}


def bench_two(todo: list[dict[str, Any]], tmp: Path) -> dict[str, float]:
    """Throughput of a 2-worker LocalCluster: start-up, warm-up and the steady state apart."""
    from distributed import Client

    t0 = time.perf_counter()
    cluster = local_cluster(2)
    client = Client(cluster)
    start = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        client.run(importlib.import_module, "sims.scenario")
        warm = [client.submit(execute, run_case, {**todo[0], "duration": 0.2}, workers=[w], pure=False)
                for w in client.scheduler_info()["workers"]]
        client.gather(warm)
        warmup = time.perf_counter() - t1
        t2 = time.perf_counter()
        summary = run_sweep(run_case, todo, tmp / "two", scheduler=cluster.scheduler_address, progress=False)
        elapsed = time.perf_counter() - t2
        assert summary.ran == len(todo), summary
    finally:
        client.close()
        cluster.close()
    return {"cluster_start_s": start, "warmup_s": warmup, "elapsed_s": elapsed, "runs_per_s": len(todo) / elapsed,
            "cold_runs_per_s": len(todo) / (start + warmup + elapsed)}


_BASELINE_CODE = """
import json, tempfile, time
from pathlib import Path
from fbmm.sweep import execute, run_sweep
try:
    from sims.scenario_sweep import build_cases, run_case
except ImportError:  # fbmm 0.1
    from sims.sweep_cli import build_cases, run_case
base, gains = {base!r}, {gains!r}
todo = build_cases("planar", "avee", base=base, grid_axes={{"K_eD": gains}})
execute(run_case, {{**todo[0], "duration": 0.2}})
with tempfile.TemporaryDirectory() as tmp:
    t0 = time.perf_counter()
    summary = run_sweep(run_case, todo, Path(tmp) / "one", workers=1, progress=False)
    elapsed = time.perf_counter() - t0
assert summary.ran == len(todo), summary
print(json.dumps({{"elapsed_s": elapsed, "runs_per_s": len(todo) / elapsed}}))
"""


def bench_baseline(checkout: Path, n: int, duration: float) -> dict[str, Any]:
    """The 1-worker throughput of another fbmm tree on the same cases (a fresh interpreter)."""
    gains = [float(x) for x in np.round(np.linspace(3.5, 14.0, n), 6)]
    code = _BASELINE_CODE.format(base={**FAST, "duration": duration}, gains=gains)
    out = run_timed(baseline_python(checkout, code))["json"]
    return {**describe_baseline(checkout), **out}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; print a table; ``--json PATH`` writes the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="4 cases of 0.8 s (checks)")
    ap.add_argument("--json", help="write the figures as JSON to this file")
    ap.add_argument("--cases", type=int, help="number of runs (default 12; 4 with --quick)")
    ap.add_argument("--duration", type=float, help="simulated seconds per run (default 3; 0.8 with --quick)")
    ap.add_argument("--baseline", metavar="DIR", help="also measure a pure-Python fbmm tree (e.g. 0.1.0) in process")
    args = ap.parse_args(argv)
    n = args.cases or (4 if args.quick else 12)
    duration = args.duration or (0.8 if args.quick else 3.0)
    if n < 2 or duration <= 0:
        ap.error("--cases >= 2 and --duration > 0")
    todo = cases(n, duration)
    base = check_baseline(args.baseline) if args.baseline else None
    with tempfile.TemporaryDirectory() as tmp:
        one = bench_one(todo, Path(tmp))
        two = bench_two(todo, Path(tmp))
    before = bench_baseline(base, n, duration) if base is not None else None
    speedup = two["runs_per_s"] / one["runs_per_s"]
    import distributed
    import pinocchio

    report = {
        "benchmark": "sweep", "quick": bool(args.quick), "cases": n, "duration_s": duration,
        "cpu_count": os.cpu_count(), "one_worker": one, "two_workers": two, "speedup": speedup,
        "efficiency": speedup / 2.0, "baseline": before,
        "throughput_vs_baseline": one["runs_per_s"] / before["runs_per_s"] if before else None,
        "machine": bs.machine(), "source": bs.source(),
        "versions": {"python": platform.python_version(), "fbmm": fbmm.__version__, "pinocchio": pinocchio.__version__,
                     "distributed": distributed.__version__, "numpy": np.__version__},
    }
    print(f"sweep throughput: {n} planar runs of {duration:g} s simulated, {os.cpu_count()} CPUs")
    print(f"  1 worker (in process) : {one['runs_per_s']:7.3f} runs/s  ({one['elapsed_s']:.2f} s)")
    print(f"  2 workers (Dask)      : {two['runs_per_s']:7.3f} runs/s  ({two['elapsed_s']:.2f} s; cluster start "
          f"{two['cluster_start_s']:.2f} s, warm-up {two['warmup_s']:.2f} s, cold {two['cold_runs_per_s']:.3f} runs/s)")
    print(f"  speedup {speedup:.2f}x, efficiency {speedup / 2:.0%}")
    if before is not None:
        print(f"  baseline, 1 worker    : {before['runs_per_s']:7.3f} runs/s  ({before['elapsed_s']:.2f} s) "
              f"{baseline_label(before)}; "
              f"this tree {one['runs_per_s'] / before['runs_per_s']:.1f}x")
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
