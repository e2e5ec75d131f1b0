"""Sweep throughput: runs per second in one thread, on 2 threads (``fbmm sweep --workers 2``) and on 2 Dask workers.

The cases are a grid over the AVEE damping gain of the planar scenario (``K_eD``), each a full closed-loop run of
``--duration`` seconds (contact made at ~0.5 s: the approach is moved early), run by the sweep engine
(:func:`fbmm.sweep.run_sweep` with ``sims.scenario_sweep.run_case``, writing ``results.csv`` as ``fbmm sweep`` does).

1 worker
    ``run_sweep(workers=1)``: in this process, one case after the other, after one warm-up run (imports, first
    scenario build), ``--repeats`` times (each sweep into a folder of its own).
2 threads
    ``run_sweep(workers=2)``: the same cases on two threads of this process, what ``fbmm sweep --workers 2`` does;
    ``cpu_s_each`` is the process's CPU time of each sweep, ``busy`` the median's share of 2 CPUs × wall time.
    Both here and with 1 worker every case is timed in the thread that runs it: ``case_wall_s``, ``case_cpu_s``
    (thread CPU) and their difference ``case_wait_s``, the mean time a case waits (for the GIL, or for a CPU).
2 Dask workers
    a ``distributed.LocalCluster`` of two single-threaded worker processes on 127.0.0.1; its start-up and a
    warm-up run on each worker (imports) are timed apart, then ``run_sweep(scheduler=address)`` is timed
    ``--repeats`` times on that cluster: the steady-state throughput (``fbmm sweep --scheduler ADDRESS`` on a
    cluster of this machine). ``cold_runs_per_s`` includes start-up, warm-up and the first sweep.
rollout chunks (the design not taken)
    every case's scenario and simulator built in this thread, the states advanced by ``fbmm.rollout`` on 2 threads
    in chunks of ``2 × threads`` cases (a kill would lose one chunk), the metrics computed in this thread, each row
    appended to a table: the stepping is parallel, everything else serial. ``rows_identical``: its rows equal
    ``run_case``'s, bit for bit (elapsed time aside).
time split
    where a case's time goes, in one thread, per case (thread CPU time, mean over the cases): ``build_s`` (scenario,
    simulator, reset: Python), ``step_s`` (the native run, GIL released), ``metrics_s`` (``case_metrics``), of which
    ``fft_s`` in NumPy's FFT (GIL released); ``python_s`` = build + metrics − FFT holds the GIL.
    ``threads_bound`` = total / (2 × max(python, total / 2)): the most 2 threads can reach when only the GIL-holding
    part is serial.

Each throughput is that of the median sweep. A sweep of the default size lasts well under a second, so a single
one is at the mercy of whatever else the machine runs for that second; the median of several, and the spread
beside it, is the figure to quote.

efficiency = (runs/s with 2) / (2 × runs/s with 1 worker), for each way of running 2.

two processes (the machine's own ceiling)
    two fresh interpreters, each running the 1-worker sweep ``--repeats`` times in process, started together (each
    waits, after its imports and warm-up, until both are ready). ``two_processes.efficiency``: the 1-worker median
    over the median of the slower of each pair of simultaneous sweeps: what two CPUs give two independent
    processes that share nothing. On a virtual machine whose two CPUs are shared with other guests it can be well
    below 1.0.

baseline
    ``--baseline DIR`` also measures the 1-worker throughput of another, pure-Python fbmm tree (e.g. the 0.1.0
    release, ``git worktree add ../fbmm-0.1.0 5920ed5``; see ``baseline.py``) on the same cases, in a fresh
    interpreter, in the same run, and reports the ratio.

Usage::

    python benchmarks/bench_sweep.py [--quick] [--json PATH] [--cases N] [--duration S] [--repeats N] [--baseline DIR]

JSON keys: ``benchmark, quick, cases, duration_s, repeats, cpu_count, one_worker, two_threads, two_workers,
rollout_chunks, time_split, speedup, efficiency, efficiency_range, two_processes (elapsed_each_s: per process,
every sweep; efficiency), baseline (null, or fbmm_version, commit, runs_per_s, elapsed_s), throughput_vs_baseline
(null or a ratio), versions, machine, source``; ``one_worker``: ``elapsed_s`` (the median sweep),
``elapsed_each_s`` (every sweep), ``runs_per_s``, ``cpu_s_each`` (the process's CPU time of each sweep) and
``case_wall_s, case_cpu_s, case_wait_s``; ``two_threads``: the same and ``busy, speedup, efficiency,
efficiency_range``; ``rollout_chunks``: the same as ``one_worker`` and ``chunk, speedup, efficiency,
rows_identical``; ``two_workers`` (Dask): the same as ``one_worker`` and ``cluster_start_s, warmup_s,
cold_runs_per_s``; the top-level ``speedup, efficiency, efficiency_range`` are Dask's (as in earlier runs);
``time_split``: ``build_s, step_s, metrics_s, fft_s, python_s, total_s, threads_bound``. An
``efficiency_range``: the lowest and highest efficiency of the i-th 1-worker and i-th other sweeps paired in order.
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

from fbmm.sweep import PARAM_PREFIX, ResultsTable, execute, flatten, local_cluster, run_id, run_sweep  # noqa: E402
from sims.scenario import load_scenario, simulator  # noqa: E402
from sims.scenario_sweep import build_cases, case_metrics, run_case  # noqa: E402

FAST = {"approach_start": 0.1, "approach_end": 0.6}


#: (wall, thread CPU) of every case :func:`timed_case` ran, in the thread that ran it.
CASE_TIMES: list[tuple[float, float]] = []


def timed_case(params: dict[str, Any]) -> dict[str, Any]:
    """``run_case``, its wall and thread CPU time kept in :data:`CASE_TIMES`.

    Wall − CPU is waiting, for the GIL or a CPU.
    """
    w0, c0 = time.perf_counter(), time.thread_time()
    try:
        return run_case(params)
    finally:
        CASE_TIMES.append((time.perf_counter() - w0, time.thread_time() - c0))


def _case_times() -> dict[str, float]:
    """Mean wall and thread CPU time of the cases run since the last call, and their difference."""
    wall = sum(w for w, _ in CASE_TIMES) / max(1, len(CASE_TIMES))
    cpu = sum(c for _, c in CASE_TIMES) / max(1, len(CASE_TIMES))
    CASE_TIMES.clear()
    return {"case_wall_s": wall, "case_cpu_s": cpu, "case_wait_s": wall - cpu}


def cases(n: int, duration: float) -> list[dict[str, Any]]:
    """``n`` distinct planar AVEE cases (K_eD from 3.5 to 14 N·s/m)."""
    gains = [float(x) for x in np.round(np.linspace(3.5, 14.0, n), 6)]
    return build_cases("planar", "avee", base={**FAST, "duration": duration}, grid_axes={"K_eD": gains})


def _sweeps(todo: list[dict[str, Any]], out: Path, repeats: int, case: Any = run_case, **how: Any) -> dict[str, Any]:
    """``repeats`` sweeps of ``todo`` (``run_sweep(case, ..., **how)``, each into a folder of its own), timed."""
    each, cpu = [], []
    for i in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        summary = run_sweep(case, todo, out / str(i), progress=False, **how)
        each.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        assert summary.ran == len(todo), summary
    median = statistics.median(each)
    return {"elapsed_s": median, "elapsed_each_s": each, "runs_per_s": len(todo) / median, "cpu_s_each": cpu}


def bench_one(todo: list[dict[str, Any]], tmp: Path, repeats: int = 1) -> dict[str, Any]:
    """In-process throughput (after a warm-up run): the median of ``repeats`` sweeps."""
    execute(run_case, {**todo[0], "duration": 0.2})
    CASE_TIMES.clear()
    return {**_sweeps(todo, tmp / "one", repeats, timed_case, workers=1), **_case_times()}


def bench_threads(todo: list[dict[str, Any]], tmp: Path, repeats: int = 1, threads: int = 2) -> dict[str, Any]:
    """``run_sweep(workers=threads)``: the sweeps on a thread pool of this process, with their CPU time."""
    out = _sweeps(todo, tmp / "threads", repeats, timed_case, workers=threads)
    out["busy"] = out["cpu_s_each"][out["elapsed_each_s"].index(out["elapsed_s"])] / (threads * out["elapsed_s"])
    return {**out, **_case_times()}


def _build(case: dict[str, Any]) -> tuple[Any, Any, int]:
    """The simulator, start state and step count of a scenario case (what ``run_case`` builds before it runs)."""
    p = dict(case)
    sc = load_scenario(p.pop("scenario"), p.pop("vibration", "none"), p.pop("controller", "smic"), **p)
    sim = simulator(sc)
    return sim, sim.reset(sc.q0, sc.v0), int(round(sc.duration / sc.dt))


def _rollout_sweep(todo: list[dict[str, Any]], out: Path, threads: int, chunk: int) -> list[dict[str, Any]]:
    """The alternative design: build in this thread, ``fbmm.rollout`` per chunk, metrics here; rows appended."""
    table = ResultsTable(out, list(todo[0]))
    rows = []
    for i in range(0, len(todo), chunk):
        part = todo[i:i + chunk]
        built = [_build(c) for c in part]
        steps = {n for _, _, n in built}
        assert len(steps) == 1, "one run length per chunk"
        results = fbmm.rollout([b[0] for b in built], [b[1] for b in built], steps.pop(), threads=threads,
                               record_every=1)
        for case, res in zip(part, results, strict=True):
            row = {"run_id": run_id(case), "status": "ok", "error": None, "elapsed_s": 0.0,
                   **{PARAM_PREFIX + k: v for k, v in case.items()}, **flatten(case_metrics(res))}
            table.append(row)
            rows.append(row)
    return rows


def bench_rollout_chunks(todo: list[dict[str, Any]], tmp: Path, repeats: int = 1, threads: int = 2) -> dict[str, Any]:
    """The sweep with its stepping in ``fbmm.rollout`` batches and the rest in this thread (the design not taken)."""
    chunk = 2 * threads
    each = []
    rows: list[dict[str, Any]] = []
    for i in range(repeats):
        t0 = time.perf_counter()
        rows = _rollout_sweep(todo, tmp / "rollout" / str(i), threads, chunk)
        each.append(time.perf_counter() - t0)
    reference = [execute(run_case, c) for c in todo]
    same = all({k: v for k, v in a.items() if k != "elapsed_s"} == {k: v for k, v in b.items() if k != "elapsed_s"}
               for a, b in zip(rows, reference, strict=True))
    median = statistics.median(each)
    return {"elapsed_s": median, "elapsed_each_s": each, "runs_per_s": len(todo) / median, "chunk": chunk,
            "rows_identical": same}


def time_split(todo: list[dict[str, Any]]) -> dict[str, Any]:
    """Thread CPU time per case of building, stepping and measuring, in this thread (means over the cases)."""
    fft = [0.0]
    rfft = np.fft.rfft

    def timed_rfft(*args: Any, **kwargs: Any) -> Any:
        c0 = time.thread_time()
        try:
            return rfft(*args, **kwargs)
        finally:
            fft[0] += time.thread_time() - c0

    split = {"build_s": 0.0, "step_s": 0.0, "metrics_s": 0.0}
    np.fft.rfft = timed_rfft  # type: ignore[assignment] # fbmm.metrics looks it up at every call
    try:
        for case in todo:
            c0 = time.thread_time()
            sim, state, n = _build(case)
            c1 = time.thread_time()
            result = sim.run(state, n * sim.dt, 1)
            c2 = time.thread_time()
            flatten(case_metrics(result))
            c3 = time.thread_time()
            split["build_s"] += c1 - c0
            split["step_s"] += c2 - c1
            split["metrics_s"] += c3 - c2
    finally:
        np.fft.rfft = rfft  # type: ignore[assignment]
    out = {k: v / len(todo) for k, v in split.items()}
    out["fft_s"] = fft[0] / len(todo)
    out["python_s"] = out["build_s"] + out["metrics_s"] - out["fft_s"]
    out["total_s"] = out["build_s"] + out["step_s"] + out["metrics_s"]
    out["threads_bound"] = out["total_s"] / (2.0 * max(out["python_s"], out["total_s"] / 2.0))
    return out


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
        threads = bench_threads(todo, Path(tmp), repeats)
        chunks = bench_rollout_chunks(todo, Path(tmp), repeats)
        two = bench_two(todo, Path(tmp), repeats)
    split = time_split(todo)
    pair = bench_pair(n, duration, repeats, one["elapsed_s"])
    before = bench_baseline(base, n, duration) if base is not None else None
    for other in (threads, chunks):
        other["speedup"] = other["runs_per_s"] / one["runs_per_s"]
        other["efficiency"] = other["speedup"] / 2.0
        pairs = [a / (2.0 * b) for a, b in zip(one["elapsed_each_s"], other["elapsed_each_s"], strict=True)]
        other["efficiency_range"] = [min(pairs), max(pairs)]
    speedup = two["runs_per_s"] / one["runs_per_s"]
    paired = [a / (2.0 * b) for a, b in zip(one["elapsed_each_s"], two["elapsed_each_s"], strict=True)]
    import distributed
    import pinocchio

    report = {
        "benchmark": "sweep", "quick": bool(args.quick), "cases": n, "duration_s": duration, "repeats": repeats,
        "cpu_count": os.cpu_count(), "one_worker": one, "two_threads": threads, "two_workers": two,
        "rollout_chunks": chunks, "time_split": split, "speedup": speedup,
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
    print(f"  2 threads             : {threads['runs_per_s']:7.3f} runs/s  ({threads['elapsed_s']:.2f} s; "
          f"{each(threads)}; CPUs busy {threads['busy']:.0%}): efficiency {threads['efficiency']:.0%} (paired: "
          f"{threads['efficiency_range'][0]:.0%} to {threads['efficiency_range'][1]:.0%})")
    print(f"  a case on 2 threads   : wall {threads['case_wall_s'] * 1e3:.1f} ms, thread CPU "
          f"{threads['case_cpu_s'] * 1e3:.1f} ms, waiting {threads['case_wait_s'] * 1e3:.1f} ms (alone: "
          f"{one['case_wall_s'] * 1e3:.1f}, {one['case_cpu_s'] * 1e3:.1f}, {one['case_wait_s'] * 1e3:.1f} ms); "
          f"process CPU a sweep {statistics.median(threads['cpu_s_each']):.2f} s (alone "
          f"{statistics.median(one['cpu_s_each']):.2f} s)")
    print(f"  rollout chunks of {chunks['chunk']}   : {chunks['runs_per_s']:7.3f} runs/s  "
          f"({chunks['elapsed_s']:.2f} s; "
          f"{each(chunks)}): efficiency {chunks['efficiency']:.0%}, rows identical: {chunks['rows_identical']}")
    print(f"  2 workers (Dask)      : {two['runs_per_s']:7.3f} runs/s  ({two['elapsed_s']:.2f} s; {each(two)}; "
          f"cluster start {two['cluster_start_s']:.2f} s, warm-up {two['warmup_s']:.2f} s, cold "
          f"{two['cold_runs_per_s']:.3f} runs/s): efficiency {speedup / 2:.0%} (paired: {min(paired):.0%} to "
          f"{max(paired):.0%})")
    print(f"  a case, in one thread : build {split['build_s'] * 1e3:.1f} ms, step {split['step_s'] * 1e3:.1f} ms, "
          f"metrics {split['metrics_s'] * 1e3:.1f} ms (FFT {split['fft_s'] * 1e3:.1f} ms); holding the GIL "
          f"{split['python_s'] * 1e3:.1f} ms of {split['total_s'] * 1e3:.1f}: 2 threads reach at most "
          f"{split['threads_bound']:.0%}")
    print(f"  two independent in-process sweeps at once: efficiency {pair['efficiency']:.0%} (the machine's ceiling)")
    if before is not None:
        print(f"  baseline, 1 worker    : {before['runs_per_s']:7.3f} runs/s  ({before['elapsed_s']:.2f} s) "
              f"{baseline_label(before)}; "
              f"this tree {one['runs_per_s'] / before['runs_per_s']:.1f}x")
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
