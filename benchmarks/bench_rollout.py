"""Closed-loop batches on native threads (``fbmm.rollout``): throughput and efficiency at 1, 2, … ``nproc`` threads.

batch
    ``--members`` states of the sims scenario (``planar`` / ``spatial``, ``vibration="avee"``: SMIC + AVEE as
    native kernels, friction in contact once it is made) sharing one simulator, each advanced ``--steps`` steps
    by ``fbmm.rollout(sim, states, steps, threads=T)`` from the scenario's start (the approach and the strike).
passive
    the same on the passive robot (no controller, no surface), beside ``mujoco.rollout.rollout`` of the spatial
    robot's MuJoCo model (``bench_mujoco.build_spatial``) at the same thread counts, with zero controls.
throughput
    member steps per wall second (members × steps / wall time); best of ``--repeats``.
efficiency at T threads
    throughput(T) / (T × throughput(1)), from the same run.

Usage::

    python benchmarks/bench_rollout.py [--quick] [--json PATH] [--repeats N] [--members N] [--steps N]

JSON keys: ``benchmark, quick, members, steps, repeats, threads, closed_loop, passive, mujoco, versions, machine,
source``; ``closed_loop[robot][T]`` and ``passive[robot][T]``: ``wall_s, steps_per_s, efficiency``;
``mujoco[T]`` the same (or ``{"skipped": reason}``).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import fbmm
import sims

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmark modules
from bench_mujoco import bench_step, build_spatial  # noqa: E402


def _table(times: dict[int, float], work: int) -> dict[str, dict[str, float]]:
    one = work / times[1]
    return {str(t): {"wall_s": w, "steps_per_s": work / w, "efficiency": (work / w) / (t * one)}
            for t, w in times.items()}


def fbmm_batch(sim: fbmm.Simulator, q0: np.ndarray, v0: np.ndarray, members: int, steps: int,
               threads: list[int], repeats: int) -> dict[str, dict[str, float]]:
    """Best wall time of a batch at each thread count (fresh states each repeat), as a throughput table."""
    best = {t: float("inf") for t in threads}
    for _ in range(repeats):
        for t in threads:  # the thread counts alternate within each repeat
            states = [sim.reset(q0, v0) for _ in range(members)]
            t0 = time.perf_counter()
            fbmm.rollout(sim, states, steps, threads=t)
            best[t] = min(best[t], time.perf_counter() - t0)
    return _table(best, members * steps)


def mujoco_batch(members: int, steps: int, threads: list[int], repeats: int) -> dict[str, Any]:
    """``mujoco.rollout.rollout`` of the passive spatial robot, the same sizes."""
    try:
        import mujoco
        from mujoco import rollout as mj_rollout
    except ImportError as exc:  # pragma: no cover - the bench extra
        return {"skipped": f"mujoco.rollout not available ({exc})"}
    robot = fbmm.load_robot("spatial")
    model = build_spatial(robot.urdf, 1e-3)
    data = [mujoco.MjData(model) for _ in range(max(threads))]
    state0 = np.zeros(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data[0], state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    initial = np.tile(state0, (members, 1))
    best = {t: float("inf") for t in threads}
    with mj_rollout.Rollout(nthread=max(threads)) as pool:
        for _ in range(repeats):
            for t in threads:
                t0 = time.perf_counter()
                if t == 1:
                    mj_rollout.rollout(model, data[0], initial, nstep=steps)
                else:
                    pool.rollout([model] * members, data[:t], initial, nstep=steps)
                best[t] = min(best[t], time.perf_counter() - t0)
    return _table(best, members * steps)


def run(quick: bool = False, repeats: int | None = None, members: int | None = None,
        steps: int | None = None) -> dict[str, Any]:
    """The report (see the module docstring)."""
    bs = bench_step()
    repeats = repeats or (1 if quick else 3)
    members = members or (4 if quick else 64)
    steps = steps or (200 if quick else 3000)
    threads = list(range(1, (os.cpu_count() or 1) + 1))
    closed, passive = {}, {}
    for name in ("planar", "spatial"):
        sc = sims.load_scenario(name, "avee")
        closed[name] = fbmm_batch(sims.simulator(sc), sc.q0, sc.v0, members, steps, threads, repeats)
        robot = fbmm.load_robot(name)
        passive[name] = fbmm_batch(fbmm.Simulator(robot), robot.q0, robot.v0, members, steps, threads, repeats)
    return {"benchmark": "bench_rollout", "quick": quick, "members": members, "steps": steps, "repeats": repeats,
            "threads": threads, "closed_loop": closed, "passive": passive,
            "mujoco": mujoco_batch(members, steps, threads, repeats), "versions": bs.versions(),
            "machine": bs.machine(), "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as a text table."""
    lines = [f"{'case':<22} {'threads':>7} {'steps/s':>12} {'efficiency':>10}"]
    rows = [(f"closed loop {n}", t) for n, t in report["closed_loop"].items()]
    rows += [(f"passive {n}", t) for n, t in report["passive"].items()]
    if "skipped" not in report["mujoco"]:
        rows.append(("mujoco.rollout spatial", report["mujoco"]))
    for label, table in rows:
        for t, r in table.items():
            lines.append(f"{label:<22} {t:>7} {r['steps_per_s']:>12.0f} {100 * r['efficiency']:>9.0f}%")
    if "skipped" in report["mujoco"]:
        lines.append(f"mujoco: {report['mujoco']['skipped']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    bs = bench_step()
    ap = bs.parser(__doc__, "a few small batches (a smoke run)", "best of N (default 3, quick 1)")
    ap.add_argument("--members", type=int, help="states per batch (default 64, quick 4)")
    ap.add_argument("--steps", type=int, help="steps per member (default 3000, quick 200)")
    args = bs.parse(ap, argv, "repeats", "members", "steps")
    return bs.publish(run(args.quick, args.repeats, args.members, args.steps), format_table, args.json)

if __name__ == "__main__":
    raise SystemExit(main())
