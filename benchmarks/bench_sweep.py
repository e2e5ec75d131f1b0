"""Sweep throughput: runs per second with 1 worker (in process) and 2 Dask workers, and the parallel efficiency.

The cases are a grid over the AVEE damping gain of the planar scenario (``K_eD``), each a full closed-loop run of
``--duration`` seconds (contact made at ~0.5 s: the approach is moved early), run by the sweep engine
(:func:`fbmm.sweep.run_sweep` with ``sims.scenario_sweep.run_case``, writing ``results.csv`` as ``fbmm sweep`` does).

1 worker
    ``run_sweep(workers=1)``: in this process, after one warm-up run (imports, first scenario build), ``--repeats``
    times (each sweep into a folder of its own).
2 workers
    a ``distributed.LocalCluster`` of two single-threaded worker processes on 127.0.0.1; its start-up and a
    warm-up run on each worker (imports) are timed apart, then ``run_sweep(scheduler=address)`` is timed
    ``--repeats`` times on that cluster: the steady-state throughput. ``cold_runs_per_s`` includes start-up,
    warm-up and the first sweep (what a one-off sweep of this size sees).

Each throughput is that of the median sweep. A sweep of the default size lasts well under a second, so a single
one is at the mercy of whatever else the machine runs for that second (one sweep each gave efficiencies of 67 %,
73 % and 97 % in three runs of a minute); the median of several, and the spread beside it, is the figure to quote.

efficiency = (runs/s with 2 workers) / (2 × runs/s with 1 worker). On a 2-core machine the scheduler, the client
and the table writes share the cores with the workers, so 1.0 is out of reach.

two processes (the machine's own ceiling)
    two fresh interpreters, each running the 1-worker sweep ``--repeats`` times in process, started together (each
    waits, after its imports and warm-up, until both are ready). ``two_processes.efficiency``: the 1-worker median
    over the median of the slower of each pair of simultaneous sweeps: what two CPUs give two independent
    processes that share nothing, the most any scheduler could reach here. On a virtual machine whose two CPUs
    are shared with other guests it can be well below 1.0.

baseline
    ``--baseline DIR`` also measures the 1-worker throughput of another, pure-Python fbmm tree (e.g. the 0.1.0
    release, ``git worktree add ../fbmm-0.1.0 5920ed5``; see ``baseline.py``) on the same cases, in a fresh
    interpreter, in the same run, and reports the ratio.

Usage::

    python benchmarks/bench_sweep.py [--quick] [--json PATH] [--cases N] [--duration S] [--repeats N] [--baseline DIR]

JSON keys: ``benchmark, quick, cases, duration_s, repeats, cpu_count, one_worker, two_workers, speedup,
efficiency, efficiency_range, two_processes (elapsed_each_s: per process, every sweep; efficiency), baseline
(null, or fbmm_version, commit, runs_per_s, elapsed_s), throughput_vs_baseline (null or a ratio), versions,
machine, source``; ``one_worker``: ``elapsed_s`` (the median sweep), ``elapsed_each_s`` (every sweep),
``runs_per_s``; ``two_workers``: the same and ``cluster_start_s, warmup_s, cold_runs_per_s``.
``efficiency_range``: the lowest and highest efficiency of the i-th 1-worker and i-th 2-worker sweeps paired in
order.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import statistics
import subprocess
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


def _sweeps(todo: list[dict[str, Any]], out: Path, repeats: int, **how: Any) -> dict[str, Any]:
    """``repeats`` sweeps of ``todo`` (``run_sweep(..., **how)``, each into a folder of its own), timed."""
    each = []
    for i in range(repeats):
        t0 = time.perf_counter()
        summary = run_sweep(run_case, todo, out / str(i), progress=False, **how)
        each.append(time.perf_counter() - t0)
        assert summary.ran == len(todo), summary
    median = statistics.median(each)
    return {"elapsed_s": median, "elapsed_each_s": each, "runs_per_s": len(todo) / median}


def bench_one(todo: list[dict[str, Any]], tmp: Path, repeats: int = 1) -> dict[str, Any]:
    """In-process throughput (after a warm-up run): the median of ``repeats`` sweeps."""
    execute(run_case, {**todo[0], "duration": 0.2})
    return _sweeps(todo, tmp / "one", repeats, workers=1)


def bench_two(todo: list[dict[str, Any]], tmp: Path, repeats: int = 1) -> dict[str, Any]:
    """Throughput of a 2-worker LocalCluster: start-up, warm-up and the steady state (median of ``repeats``) apart."""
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
        steady = _sweeps(todo, tmp / "two", repeats, scheduler=cluster.scheduler_address)
    finally:
        client.close()
        cluster.close()
    first = steady["elapsed_each_s"][0]
    return {"cluster_start_s": start, "warmup_s": warmup, **steady,
            "cold_runs_per_s": len(todo) / (start + warmup + first)}


#: One of the two simultaneous in-process sweeps: imports and warm-up, says "ready", waits for a line on stdin (the
#: common start), sweeps; prints the sweeps' times as JSON.
_PAIR_CODE = """
import json, sys, tempfile
from pathlib import Path
sys.path.insert(0, {benchmarks!r})
import bench_sweep
from fbmm.sweep import execute
from sims.scenario_sweep import run_case
todo = bench_sweep.cases({n!r}, {duration!r})
execute(run_case, {{**todo[0], "duration": 0.2}})
print("ready", flush=True)
sys.stdin.readline()
with tempfile.TemporaryDirectory() as tmp:
    out = bench_sweep._sweeps(todo, Path(tmp), {repeats!r}, workers=1)
print(json.dumps(out["elapsed_each_s"]), flush=True)
"""


def bench_pair(n: int, duration: float, repeats: int, one_elapsed: float) -> dict[str, Any]:
    """Two independent in-process sweeps at the same time (fresh interpreters): the machine's parallel ceiling."""
    code = _PAIR_CODE.format(benchmarks=str(Path(__file__).resolve().parent), n=n, duration=duration, repeats=repeats)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    try:
        for p in procs:  # both imported and warmed up: start them together
            if not (p.stdout and p.stdout.readline().strip() == "ready"):
                raise SystemExit("bench_sweep: a simultaneous sweep did not start")
        for p in procs:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        outs = [p.communicate(timeout=600)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    if any(p.returncode for p in procs):
        raise SystemExit(f"bench_sweep: a simultaneous sweep failed (exit codes {[p.returncode for p in procs]})")
    each = [json.loads(o.strip().splitlines()[-1]) for o in outs]
    slower = [max(a, b) for a, b in zip(*each, strict=True)]
    return {"elapsed_each_s": each, "efficiency": one_elapsed / statistics.median(slower)}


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
    ap.add_argument("--repeats", type=int, help="sweeps per configuration, the median reported (default 7; 1 with "
                                                "--quick)")
    ap.add_argument("--baseline", metavar="DIR", help="also measure a pure-Python fbmm tree (e.g. 0.1.0) in process")
    args = ap.parse_args(argv)
    n = args.cases or (4 if args.quick else 12)
    duration = args.duration or (0.8 if args.quick else 3.0)
    repeats = args.repeats or (1 if args.quick else 7)
    if n < 2 or duration <= 0 or repeats < 1:
        ap.error("--cases >= 2, --duration > 0 and --repeats >= 1")
    todo = cases(n, duration)
    base = check_baseline(args.baseline) if args.baseline else None
    with tempfile.TemporaryDirectory() as tmp:
        one = bench_one(todo, Path(tmp), repeats)
        two = bench_two(todo, Path(tmp), repeats)
    pair = bench_pair(n, duration, repeats, one["elapsed_s"])
    before = bench_baseline(base, n, duration) if base is not None else None
    speedup = two["runs_per_s"] / one["runs_per_s"]
    paired = [a / (2.0 * b) for a, b in zip(one["elapsed_each_s"], two["elapsed_each_s"], strict=True)]
    import distributed
    import pinocchio

    report = {
        "benchmark": "sweep", "quick": bool(args.quick), "cases": n, "duration_s": duration, "repeats": repeats,
        "cpu_count": os.cpu_count(), "one_worker": one, "two_workers": two, "speedup": speedup,
        "efficiency": speedup / 2.0, "efficiency_range": [min(paired), max(paired)], "two_processes": pair,
        "baseline": before,
        "throughput_vs_baseline": one["runs_per_s"] / before["runs_per_s"] if before else None,
        "machine": bs.machine(), "source": bs.source(),
        "versions": {"python": platform.python_version(), "fbmm": fbmm.__version__, "pinocchio": pinocchio.__version__,
                     "distributed": distributed.__version__, "numpy": np.__version__},
    }
    def each(tree: dict[str, Any]) -> str:
        return ", ".join(f"{x:.2f}" for x in tree["elapsed_each_s"])

    print(f"sweep throughput: {n} planar runs of {duration:g} s simulated, {os.cpu_count()} CPUs, median of "
          f"{repeats} sweep(s)")
    print(f"  1 worker (in process) : {one['runs_per_s']:7.3f} runs/s  ({one['elapsed_s']:.2f} s; {each(one)})")
    print(f"  2 workers (Dask)      : {two['runs_per_s']:7.3f} runs/s  ({two['elapsed_s']:.2f} s; {each(two)}; "
          f"cluster start {two['cluster_start_s']:.2f} s, warm-up {two['warmup_s']:.2f} s, cold "
          f"{two['cold_runs_per_s']:.3f} runs/s)")
    print(f"  speedup {speedup:.2f}x, efficiency {speedup / 2:.0%} (the i-th sweeps paired: {min(paired):.0%} to "
          f"{max(paired):.0%})")
    print(f"  two independent in-process sweeps at once: efficiency {pair['efficiency']:.0%} (the machine's ceiling)")
    if before is not None:
        print(f"  baseline, 1 worker    : {before['runs_per_s']:7.3f} runs/s  ({before['elapsed_s']:.2f} s) "
              f"{baseline_label(before)}; "
              f"this tree {one['runs_per_s'] / before['runs_per_s']:.1f}x")
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
