"""Environment steps per second of the Gymnasium environments (sims.gym): single, native vector, AsyncVectorEnv.

single
    one environment (``FbmmEnv(name, "force")``, SMIC + the agent's AVEE force, zero action) stepped ``--steps``
    times after a reset, in this process; beside it the same environment on its Python reference path
    (``native_step=False``: the agent's part called back in Python, the reward from Pinocchio's Python bindings,
    a Result recorded per step: the single environment's step before the native vector environment), and the same
    closed loop stepped by the simulator alone (``sim.step(state, 1)`` on the environment's own simulator and
    state), so ``env_over_simulator`` is the cost of the environment layer.
native_vector
    ``FbmmVectorEnv`` (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``) of ``n`` planar
    environments on ``threads`` native threads, ``--steps`` steps of all of them after a reset: environment steps
    per second = ``n · steps / elapsed``; against the single environment (``speedup``, and ``speedup_vs_python``
    against its Python reference path) and against ``fbmm.rollout`` of ``n`` states of the same simulator by
    ``steps`` steps at the same thread count (``vs_batch``: the closed-loop batch's steps per second, no
    observation, reward or Python per step). ``stepper_steps_per_s``: the native call alone
    (``fbmm.vector.VectorStepper.step`` in a Python loop, no action check, no copies), which splits the time
    between the native step and the Python around it.
vectorised
    ``gymnasium.vector.AsyncVectorEnv`` of ``n`` planar environments (one process each), ``--steps`` steps of
    all of them after a reset; ``speedup`` over the single planar environment. On a 2-core machine more than 2
    workers share the cores.

Every time is wall time (``time.perf_counter``); the single-environment figures are also given in process CPU
time (``time.process_time``; the vectorised work runs in other processes or threads, so only wall time means
something there). Best of ``--repeats``. Every ratio is of one run.

Usage::

    python benchmarks/bench_gym.py [--quick] [--json PATH] [--steps N] [--repeats N]

JSON keys: ``benchmark, quick, steps, repeats, single, native_vector, vectorised, versions, machine, source``;
``single[name]``: ``env_steps_per_s, env_steps_per_cpu_s, env_step_us, env_step_cpu_us, python_env_steps_per_s,
python_env_step_us, native_over_python, simulator_steps_per_s, simulator_step_us, simulator_step_cpu_us,
env_over_simulator, env_over_simulator_cpu, control_period_s``; ``native_vector[str(threads)][str(n)]``:
``n_envs, threads, steps_per_s, env_step_us, stepper_steps_per_s, batch_steps_per_s, vs_batch, speedup,
speedup_vs_python``; ``vectorised[str(n)]``: ``n_envs, steps_per_s, elapsed_s, speedup``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import fbmm

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script's versions/machine/source/best_time

from sims.gym import FbmmEnv, FbmmVectorEnv  # noqa: E402

ROBOTS = ("planar", "spatial")
VECTOR_SIZES = (2, 4)
NATIVE_SIZES = (1, 4, 16, 64)
NATIVE_THREADS = (1, 2)


def loop_times(cases: Sequence[tuple[Callable[[], Any], Callable[[], Any]]], repeats: int) -> list[tuple[float, float]]:
    """Best wall and CPU time [s] of each case's ``loop()``, its ``setup()`` (a reset) run untimed before each call.

    The cases alternate (case 0, case 1, …, then again), so that a burst of load hits them alike.
    """
    best = [[float("inf"), float("inf")] for _ in cases]
    for _ in range(repeats):
        for b, (setup, loop) in zip(best, cases, strict=True):
            setup()
            c0, t0 = time.process_time(), time.perf_counter()
            loop()
            b[0], b[1] = min(b[0], time.perf_counter() - t0), min(b[1], time.process_time() - c0)
    return [(w, c) for w, c in best]


def single(name: str, steps: int, repeats: int) -> dict[str, Any]:
    """Steps per second of one environment, of its Python reference path and of its simulator alone."""
    env = FbmmEnv(name, "force", duration=(steps + 2) * 1e-3)
    py_env = FbmmEnv(name, "force", duration=(steps + 2) * 1e-3, native_step=False)
    action = np.zeros(1)

    def env_steps() -> None:
        for _ in range(steps):
            env.step(action)

    def py_env_steps() -> None:
        for _ in range(steps):
            py_env.step(action)

    def sim_steps() -> None:
        sim, state = env.simulator, env.state
        assert sim is not None and state is not None
        for _ in range(steps):
            sim.step(state, 1)

    (wall, cpu), (py_wall, _), (sim_wall, sim_cpu) = loop_times(
        [(lambda: env.reset(seed=0), env_steps), (lambda: py_env.reset(seed=0), py_env_steps),
         (lambda: env.reset(seed=0), sim_steps)], repeats)
    env.close()
    py_env.close()
    return {"env_steps_per_s": steps / wall, "env_steps_per_cpu_s": steps / cpu, "env_step_us": wall / steps * 1e6,
            "env_step_cpu_us": cpu / steps * 1e6, "python_env_steps_per_s": steps / py_wall,
            "python_env_step_us": py_wall / steps * 1e6, "native_over_python": py_wall / wall,
            "simulator_steps_per_s": steps / sim_wall,
            "simulator_step_us": sim_wall / steps * 1e6, "simulator_step_cpu_us": sim_cpu / steps * 1e6,
            "env_over_simulator": wall / sim_wall, "env_over_simulator_cpu": cpu / sim_cpu,
            "control_period_s": env.control_period}


def native_vector(n: int, threads: int, steps: int, repeats: int) -> dict[str, Any]:
    """Environment steps per second of the native vector environment, its native call alone, and the batch."""
    envs = FbmmVectorEnv(n, "planar", "force", threads=threads, duration=(steps + 2) * 1e-3)
    actions = np.zeros((n, 1))
    stepper = envs.stepper  # the native call alone
    sim, sc = stepper.sim, envs.scenario
    states: list[Any] = []

    def env_steps() -> None:
        for _ in range(steps):
            envs.step(actions)

    def stepper_steps() -> None:
        for _ in range(steps):
            stepper.step()

    def new_states() -> None:
        states[:] = [sim.reset(sc.q0, sc.v0) for _ in range(n)]

    new_states()
    fbmm.rollout(sim, states, 1, threads=threads)  # builds the simulator's engine pool once, untimed
    (wall, _), (st_wall, _), (b_wall, _) = loop_times(
        [(lambda: envs.reset(seed=0), env_steps), (lambda: envs.reset(seed=0), stepper_steps),
         (new_states, lambda: fbmm.rollout(sim, states, steps, threads=threads))], repeats)
    envs.close()
    rate, batch_rate = n * steps / wall, n * steps / b_wall
    return {"n_envs": n, "threads": envs.threads, "steps_per_s": rate, "env_step_us": wall / (n * steps) * 1e6,
            "stepper_steps_per_s": n * steps / st_wall, "batch_steps_per_s": batch_rate, "vs_batch": rate / batch_rate}


def vectorised(n: int, steps: int, repeats: int) -> dict[str, Any]:
    """Environment steps per second of an AsyncVectorEnv of ``n`` planar environments."""
    duration = (steps + 2) * 1e-3
    envs = gymnasium.vector.AsyncVectorEnv([lambda: FbmmEnv("planar", "force", duration=duration)] * n)
    actions = np.zeros((n, 1))
    try:
        def run() -> None:
            for _ in range(steps):
                envs.step(actions)

        [(wall, _)] = loop_times([(lambda: envs.reset(seed=list(range(n))), run)], repeats)
    finally:
        envs.close()
    return {"n_envs": n, "steps_per_s": n * steps / wall, "elapsed_s": wall}


def run(quick: bool = False, steps: int | None = None, repeats: int | None = None) -> dict[str, Any]:
    """Measure; returns the JSON-ready report."""
    steps = steps or (50 if quick else 2000)
    repeats = repeats or (1 if quick else 3)
    out_single = {name: single(name, steps, repeats) for name in ROBOTS}
    planar = out_single["planar"]
    out_native: dict[str, dict[str, Any]] = {}
    for threads in NATIVE_THREADS:
        table = out_native.setdefault(str(threads), {})
        for n in NATIVE_SIZES:
            if n < threads:
                continue
            entry = native_vector(n, threads, steps, repeats)
            entry["speedup"] = entry["steps_per_s"] / planar["env_steps_per_s"]
            entry["speedup_vs_python"] = entry["steps_per_s"] / planar["python_env_steps_per_s"]
            table[str(n)] = entry
    out_vec = {}
    for n in VECTOR_SIZES:
        entry = vectorised(n, steps, repeats)
        entry["speedup"] = entry["steps_per_s"] / planar["env_steps_per_s"]
        out_vec[str(n)] = entry
    return {"benchmark": "bench_gym", "quick": quick, "steps": steps, "repeats": repeats, "single": out_single,
            "native_vector": out_native, "vectorised": out_vec,
            "versions": {**bs.versions(), "gymnasium": gymnasium.__version__}, "machine": bs.machine(),
            "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [f"environment steps per second ({report['steps']} steps after a reset, best of {report['repeats']}; "
             "one step = one control period)"]
    for name, r in report["single"].items():
        lines.append(f"  {name:<8} single env {r['env_steps_per_s']:8.0f} /s ({r['env_step_us']:.0f} µs; CPU "
                     f"{r['env_steps_per_cpu_s']:.0f} /s)  simulator alone {r['simulator_steps_per_s']:8.0f} /s  "
                     f"env/sim {r['env_over_simulator']:.2f} (CPU {r['env_over_simulator_cpu']:.2f})")
    for name, r in report["single"].items():
        lines.append(f"  {name:<8} single env, Python reference path (native_step=False) "
                     f"{r['python_env_steps_per_s']:8.0f} /s ({r['python_env_step_us']:.0f} µs): native "
                     f"{r['native_over_python']:.1f}x")
    for threads, table in report["native_vector"].items():
        for v in table.values():
            lines.append(f"  planar   FbmmVectorEnv x{v['n_envs']:<3} {threads} thread(s) {v['steps_per_s']:9.0f} /s "
                         f"({v['env_step_us']:.2f} µs/env step)  native call alone {v['stepper_steps_per_s']:9.0f} /s"
                         f"  batch {v['batch_steps_per_s']:9.0f} /s  vs batch {v['vs_batch']:.2f}  vs single "
                         f"{v['speedup']:.1f}x (vs Python path {v['speedup_vs_python']:.1f}x)")
    for v in report["vectorised"].values():
        lines.append(f"  planar   AsyncVectorEnv x{v['n_envs']} {v['steps_per_s']:8.0f} /s  speedup {v['speedup']:.2f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = bs.parser(__doc__, "tiny sizes (a smoke test, not a measurement)", "best of N (default 3, quick 1)")
    ap.add_argument("--steps", type=int, default=None, help="steps per measurement (default 2000, quick 50)")
    args = bs.parse(ap, argv, "steps", "repeats")
    return bs.publish(run(quick=args.quick, steps=args.steps, repeats=args.repeats), format_table, args.json)

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
