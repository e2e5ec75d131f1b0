"""Environment steps per second of the Gymnasium environments (sims.gym), single and vectorised.

single
    one environment (``FbmmEnv(name, "force")``, SMIC + the agent's AVEE force, zero action) stepped ``--steps``
    times after a reset, in this process; against it, the same closed loop stepped by the simulator alone
    (``sim.step(state, 1)`` on the environment's own simulator and state, same number of steps), so
    ``env_over_simulator`` is the cost of the environment layer (observation, true-state sampling, reward).
vectorised
    ``gymnasium.vector.AsyncVectorEnv`` of ``n`` planar environments (one process each), ``--steps`` steps of
    all of them after a reset: environment steps per second = ``n · steps / elapsed``; ``speedup`` over the
    single planar environment. On a 2-core machine more than 2 workers share the cores.

Every time is wall time (``time.perf_counter``); the single-environment figures are also given in process CPU
time (``time.process_time``; the vectorised work runs in other processes, so only wall time means something
there). Best of ``--repeats``.

Usage::

    python benchmarks/bench_gym.py [--quick] [--json PATH] [--steps N] [--repeats N]

JSON keys: ``benchmark, quick, steps, repeats, single, vectorised, versions, machine, source``;
``single[name]``: ``env_steps_per_s, env_steps_per_cpu_s, env_step_us, env_step_cpu_us,
simulator_steps_per_s, simulator_step_us, simulator_step_cpu_us, env_over_simulator, env_over_simulator_cpu,
control_period_s``; ``vectorised[str(n)]``: ``n_envs, steps_per_s, elapsed_s, speedup``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script's versions/machine/source/best_time

from sims.gym import FbmmEnv  # noqa: E402

ROBOTS = ("planar", "spatial")
VECTOR_SIZES = (2, 4)


def single(name: str, steps: int, repeats: int) -> dict[str, Any]:
    """Steps per second of one environment and of its simulator alone on the same closed loop."""
    env = FbmmEnv(name, "force", duration=(steps + 2) * 1e-3)
    action = np.zeros(1)

    def env_steps() -> None:
        env.reset(seed=0)
        for _ in range(steps):
            env.step(action)

    def sim_steps() -> None:
        env.reset(seed=0)
        sim, state = env.simulator, env.state
        assert sim is not None and state is not None
        for _ in range(steps):
            sim.step(state, 1)

    # A reset is inside each timed call: time it alone and take it out.
    reset_wall, reset_cpu, _ = bs.best_time(lambda: env.reset(seed=0), repeats)
    wall, cpu, _ = bs.best_time(env_steps, repeats)
    sim_wall, sim_cpu, _ = bs.best_time(sim_steps, repeats)
    wall, cpu = wall - reset_wall, cpu - reset_cpu
    sim_wall, sim_cpu = sim_wall - reset_wall, sim_cpu - reset_cpu
    env.close()
    return {"env_steps_per_s": steps / wall, "env_steps_per_cpu_s": steps / cpu, "env_step_us": wall / steps * 1e6,
            "env_step_cpu_us": cpu / steps * 1e6, "simulator_steps_per_s": steps / sim_wall,
            "simulator_step_us": sim_wall / steps * 1e6, "simulator_step_cpu_us": sim_cpu / steps * 1e6,
            "env_over_simulator": wall / sim_wall, "env_over_simulator_cpu": cpu / sim_cpu,
            "control_period_s": env.control_period}


def vectorised(n: int, steps: int, repeats: int) -> dict[str, Any]:
    """Environment steps per second of an AsyncVectorEnv of ``n`` planar environments."""
    duration = (steps + 2) * 1e-3
    envs = gymnasium.vector.AsyncVectorEnv([lambda: FbmmEnv("planar", "force", duration=duration)] * n)
    actions = np.zeros((n, 1))
    try:
        def run() -> None:
            envs.reset(seed=list(range(n)))
            for _ in range(steps):
                envs.step(actions)

        reset_wall, _, _ = bs.best_time(lambda: envs.reset(seed=list(range(n))), repeats)
        wall, _, _ = bs.best_time(run, repeats)
        wall -= reset_wall
    finally:
        envs.close()
    return {"n_envs": n, "steps_per_s": n * steps / wall, "elapsed_s": wall}


def run(quick: bool = False, steps: int | None = None, repeats: int | None = None) -> dict[str, Any]:
    """Measure; returns the JSON-ready report."""
    steps = steps or (50 if quick else 2000)
    repeats = repeats or (1 if quick else 3)
    out_single = {name: single(name, steps, repeats) for name in ROBOTS}
    out_vec = {}
    for n in VECTOR_SIZES:
        entry = vectorised(n, steps, repeats)
        entry["speedup"] = entry["steps_per_s"] / out_single["planar"]["env_steps_per_s"]
        out_vec[str(n)] = entry
    return {"benchmark": "bench_gym", "quick": quick, "steps": steps, "repeats": repeats, "single": out_single,
            "vectorised": out_vec, "versions": {**bs.versions(), "gymnasium": gymnasium.__version__},
            "machine": bs.machine(), "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [f"environment steps per second ({report['steps']} steps after a reset, best of {report['repeats']}; "
             "one step = one control period)"]
    for name, r in report["single"].items():
        lines.append(f"  {name:<8} single env {r['env_steps_per_s']:8.0f} /s ({r['env_step_us']:.0f} µs; CPU "
                     f"{r['env_steps_per_cpu_s']:.0f} /s)  simulator alone {r['simulator_steps_per_s']:8.0f} /s  "
                     f"env/sim {r['env_over_simulator']:.2f} (CPU {r['env_over_simulator_cpu']:.2f})")
    for v in report["vectorised"].values():
        lines.append(f"  planar   AsyncVectorEnv x{v['n_envs']} {v['steps_per_s']:8.0f} /s  speedup {v['speedup']:.2f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test, not a measurement)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the report as JSON")
    parser.add_argument("--steps", type=int, default=None, help="steps per measurement (default 2000, quick 50)")
    parser.add_argument("--repeats", type=int, default=None, help="best of N (default 3, quick 1)")
    args = parser.parse_args(argv)
    if (args.steps is not None and args.steps < 1) or (args.repeats is not None and args.repeats < 1):
        parser.error("--steps and --repeats must be >= 1")
    report = run(quick=args.quick, steps=args.steps, repeats=args.repeats)
    print(format_table(report))
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
