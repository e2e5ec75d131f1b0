"""What a step costs when Python calls it one at a time: fbmm's ``sim.step(state, 1)`` beside MuJoCo's ``mj_step``.

per call
    ``sim.step(state, 1)`` called ``--steps`` times from a Python loop, closed loop (the sims scenario with
    ``vibration="avee"``: SMIC + AVEE as native kernels, the suspension or the four tyres, the roof or wall with
    friction), from a state advanced past the contact onset, divided by the steps.
per call with reads
    the same loop reading ``state.t``, ``state.q`` and ``state.v`` after every step (what a Python controller or
    a planner reads).
inside
    the same number of steps in one ``sim.step(state, n)``, from the same state (a copy), divided by the steps:
    the native step itself.
overhead
    per call minus inside: what calling from Python adds to a step.
MuJoCo
    ``mujoco.mj_step(m, d)`` from a Python loop and ``mujoco.mj_step(m, d, nstep=n)`` on the spatial robot's MuJoCo
    model (``bench_mujoco.build_spatial``, passive: MuJoCo has no fbmm controller), the same difference: MuJoCo's
    own Python overhead per call, the anchor.

Each figure is the best of ``--repeats`` runs, per-call and inside runs alternating; wall time
(``time.perf_counter``). The ratios are taken within one run of this script.

Usage::

    python benchmarks/bench_overhead.py [--quick] [--json PATH] [--repeats N] [--steps N]

JSON keys: ``benchmark, quick, steps, repeats, robots, mujoco, versions, machine, source``; ``robots[name]``:
``per_call_us, per_call_with_reads_us, inside_us, overhead_us, overhead_with_reads_us``; ``mujoco``:
``per_call_us, inside_us, overhead_us`` (or ``{"skipped": reason}``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import sims

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmark modules
from bench_mujoco import bench_step, build_spatial  # noqa: E402


def _best(fn: Callable[[], float], repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def fbmm_overhead(name: str, steps: int, repeats: int) -> dict[str, float]:
    """Per-call and in-loop step times of scenario ``name`` [µs] (see the module docstring)."""
    sc = sims.load_scenario(name, "avee")
    sim = sims.simulator(sc)
    start = sim.reset(sc.q0, sc.v0)
    sim.step(start, int(round(2.0 / sim.dt)))  # past the contact onset: the friction solve is in the step

    def per_call(reads: bool) -> Callable[[], float]:
        def run() -> float:
            state = start.copy()
            sim.step(state, 1)  # attach the copy (its first step takes the checked path)
            step = sim.step
            t0 = time.perf_counter()
            if reads:
                for _ in range(steps):
                    step(state, 1)
                    state.t, state.q, state.v  # noqa: B018 - the reads are what is measured
            else:
                for _ in range(steps):
                    step(state, 1)
            return (time.perf_counter() - t0) / steps * 1e6
        return run

    def inside() -> float:
        state = start.copy()
        sim.step(state, 1)
        t0 = time.perf_counter()
        sim.step(state, steps)
        return (time.perf_counter() - t0) / steps * 1e6

    calls, reads, loops = [], [], []
    for _ in range(repeats):  # alternating, so that a burst of load falls on all three
        calls.append(per_call(False)())
        loops.append(inside())
        reads.append(per_call(True)())
    out = {"per_call_us": min(calls), "per_call_with_reads_us": min(reads), "inside_us": min(loops)}
    out["overhead_us"] = out["per_call_us"] - out["inside_us"]
    out["overhead_with_reads_us"] = out["per_call_with_reads_us"] - out["inside_us"]
    return out


def mujoco_overhead(steps: int, repeats: int) -> dict[str, Any]:
    """MuJoCo's ``mj_step`` from a Python loop and in its own loop on the spatial robot [µs]."""
    try:
        import mujoco

        import fbmm
    except ImportError as exc:  # pragma: no cover - the bench extra
        return {"skipped": f"mujoco not installed ({exc})"}
    robot = fbmm.load_robot("spatial")
    model = build_spatial(robot.urdf, 1e-3)
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=100)

    def per_call() -> float:
        step = mujoco.mj_step
        t0 = time.perf_counter()
        for _ in range(steps):
            step(model, data)
        return (time.perf_counter() - t0) / steps * 1e6

    def inside() -> float:
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=steps)
        return (time.perf_counter() - t0) / steps * 1e6

    calls, loops = [], []
    for _ in range(repeats):
        calls.append(per_call())
        loops.append(inside())
    out = {"per_call_us": min(calls), "inside_us": min(loops)}
    out["overhead_us"] = out["per_call_us"] - out["inside_us"]
    return out


def run(quick: bool = False, repeats: int | None = None, steps: int | None = None) -> dict[str, Any]:
    """The report (see the module docstring)."""
    bs = bench_step()
    repeats = repeats or (3 if quick else 7)
    steps = steps or (500 if quick else 5000)
    robots = {name: fbmm_overhead(name, steps, repeats) for name in ("planar", "spatial")}
    return {"benchmark": "bench_overhead", "quick": quick, "steps": steps, "repeats": repeats, "robots": robots,
            "mujoco": mujoco_overhead(steps, repeats), "versions": bs.versions(), "machine": bs.machine(),
            "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as a text table."""
    lines = [f"{'path':<10} {'per call':>10} {'+ reads':>10} {'inside':>10} {'overhead':>10} {'+ reads':>10}"]
    for name, r in report["robots"].items():
        lines.append(f"{name:<10} {r['per_call_us']:>8.2f}us {r['per_call_with_reads_us']:>8.2f}us "
                     f"{r['inside_us']:>8.2f}us {r['overhead_us']:>8.2f}us {r['overhead_with_reads_us']:>8.2f}us")
    mj = report["mujoco"]
    if "skipped" in mj:
        lines.append(f"mujoco: {mj['skipped']}")
    else:
        lines.append(f"{'mj_step':<10} {mj['per_call_us']:>8.2f}us {'':>10} {mj['inside_us']:>8.2f}us "
                     f"{mj['overhead_us']:>8.2f}us")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    bs = bench_step()
    ap = bs.parser(__doc__, "fewer steps and repeats (a smoke run)", "best of N runs of each (default 7, quick 3)")
    ap.add_argument("--steps", type=int, help="steps per run (default 5000, quick 500)")
    args = bs.parse(ap, argv, "repeats", "steps")
    return bs.publish(run(args.quick, args.repeats, args.steps), format_table, args.json)

if __name__ == "__main__":
    raise SystemExit(main())
