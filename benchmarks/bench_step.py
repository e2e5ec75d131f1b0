"""Passive simulation step time of the built-in robots against Pinocchio's kernel floor.

step time
    the cost of one fbmm integrator step (kinematics, force elements, sensors, ABA, logging), measured as the
    difference of two passive runs of different length divided by the difference of their step counts, so
    loading, allocation and result assembly cancel. Best of ``--repeats`` for each length.
kernel floor
    ``forwardKinematics`` + ``updateFramePlacements`` + ``computeJointJacobians`` + ``aba`` back to back on the
    same model and data: the Pinocchio calls a step cannot avoid, with no Python around them but the loop.

Usage::

    python benchmarks/bench_step.py [--quick] [--json PATH] [--repeats N] [--dt DT]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm

ROBOTS = ("planar", "spatial")


def time_run(robot: fbmm.Robot, duration: float, dt: float, repeats: int) -> float:
    """Best wall time [s] of a passive run of ``duration`` from the robot's default start."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fbmm.simulate(robot, duration=duration, dt=dt)
        best = min(best, time.perf_counter() - t0)
    return best


def kernel_floor(robot: fbmm.Robot, iterations: int, repeats: int) -> float:
    """Best time per iteration [s] of FK + frame placements + joint Jacobians + ABA."""
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(0)
    q = pin.integrate(model, robot.q0, rng.uniform(-0.1, 0.1, model.nv))
    v = rng.normal(0.0, 0.1, model.nv)
    tau = np.zeros(model.nv)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iterations):
            pin.forwardKinematics(model, data, q, v)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data, q)
            pin.aba(model, data, q, v, tau)
        best = min(best, (time.perf_counter() - t0) / iterations)
    return best


def run(quick: bool = False, repeats: int | None = None, dt: float = 1e-3) -> dict[str, Any]:
    """Measure every robot; returns the JSON-ready report."""
    short, long = (0.05, 0.15) if quick else (2.0, 6.0)
    repeats = repeats or (1 if quick else 3)
    iterations = 200 if quick else 20000
    n_short, n_long = int(round(short / dt)), int(round(long / dt))
    robots: dict[str, Any] = {}
    for name in ROBOTS:
        robot = fbmm.load_robot(name)
        fbmm.simulate(robot, duration=10 * dt, dt=dt)  # warm-up (imports, caches)
        t_short = time_run(robot, short, dt, repeats)
        t_long = time_run(robot, long, dt, repeats)
        step = (t_long - t_short) / (n_long - n_short)
        floor = kernel_floor(robot, iterations, repeats)
        robots[name] = {
            "nq": robot.nq, "nv": robot.nv,
            "short_run_s": t_short, "long_run_s": t_long,
            "step_us": step * 1e6, "floor_us": floor * 1e6,
            "step_over_floor": step / floor if floor > 0 else None,
        }
    return {
        "benchmark": "bench_step",
        "quick": quick,
        "dt": dt,
        "durations_s": [short, long],
        "steps": [n_short, n_long],
        "repeats": repeats,
        "floor_iterations": iterations,
        "robots": robots,
        "versions": {"python": platform.python_version(), "pinocchio": pin.__version__,
                     "numpy": np.__version__, "fbmm": fbmm.__version__},
        "machine": platform.machine(),
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table."""
    lines = [f"passive step time, dt = {report['dt']:g} s, runs of {report['durations_s'][0]:g} s and "
             f"{report['durations_s'][1]:g} s, best of {report['repeats']}",
             f"{'robot':<10}{'nv':>4}{'step [µs]':>12}{'floor [µs]':>12}{'step/floor':>12}"]
    for name, r in report["robots"].items():
        ratio = f"{r['step_over_floor']:.1f}" if r["step_over_floor"] is not None else "-"
        lines.append(f"{name:<10}{r['nv']:>4}{r['step_us']:>12.1f}{r['floor_us']:>12.2f}{ratio:>12}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test, not a measurement)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the report as JSON")
    parser.add_argument("--repeats", type=int, default=None, help="best of N runs (default 3, quick 1)")
    parser.add_argument("--dt", type=float, default=1e-3, help="integration step [s] (default 1e-3)")
    args = parser.parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        parser.error("--repeats must be >= 1")
    report = run(quick=args.quick, repeats=args.repeats, dt=args.dt)
    print(format_table(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
