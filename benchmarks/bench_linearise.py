"""Time per closed-loop Jacobian: exact (``ClosedLoopStepMap.jacobian``) against central differences of the map.

cases
    a scenario's closed loop (``sims.modal.ClosedLoop.from_scenario``) run to its operating time ``t_op`` (the
    scenario's duration, as ``fbmm modes`` does; in contact), then its one-step map linearised there by
    ``fbmm.analysis.linearise(method="fd")`` (central differences of the whole map: two simulator evaluations
    per state component) and ``method="exact"`` (the plant from Pinocchio's analytical derivatives, the
    controller by central differences of its own outputs). ``avee`` is SMIC + AVEE (native kernels; the spatial
    wall has friction, mu = 0.3: its solve is differenced); ``arm`` is SMIC with arm damping, a native kernel too;
    ``arm-python`` the same closed loop with the controller's Python class (``native_controller=False``: how
    ``arm`` ran before its kernel, every controller evaluation a Python call on a copy of the controller).
time per Jacobian
    best of ``--repeats`` calls after one warm-up call, wall time (``time.perf_counter``) and process CPU time
    (``time.process_time``); ``fd_over_exact`` is the ratio of the two. ``rel_error`` is
    ``‖A_exact − A_fd‖_F / ‖A_fd‖_F`` at the same point.
modes command
    wall time of ``fbmm modes planar --vibration avee --zeta-target 0.5 --stability-limit`` (about thirty runs
    to an operating point and a linearisation at each) as a subprocess, with ``--linearise fd`` (what the
    command did before) and ``--linearise exact``, best of ``--repeats``; ``--quick`` times ``fbmm modes planar
    --vibration avee --duration 2.5`` once instead (one run, one linearisation). The command's time includes
    starting Python and importing fbmm.

Usage::

    python benchmarks/bench_linearise.py [--quick] [--json PATH] [--repeats N]

JSON keys: ``benchmark, quick, repeats, cases, modes_command, versions, machine, source``; ``cases[name]``
(``planar-avee``, ``spatial-avee``, ``planar-arm``, ``spatial-arm``, ``planar-arm-python``,
``spatial-arm-python``; quick: the two ``avee`` cases) has ``scenario, vibration, native_controller, t_op_s,
states, in_contact, friction, fd_ms, fd_cpu_ms, exact_ms, exact_cpu_ms, fd_over_exact, fd_over_exact_cpu,
rel_error``; ``modes_command`` has ``argv, fd_s, exact_s, fd_over_exact``.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script's versions/machine/source/best_time

from fbmm.analysis import linearise  # noqa: E402
from sims.modal import ClosedLoop, ClosedLoopStepMap  # noqa: E402
from sims.scenario import load_scenario  # noqa: E402

#: (scenario, vibration, native controller kernel)
CASES = (("planar", "avee", True), ("spatial", "avee", True), ("planar", "arm", True), ("spatial", "arm", True),
         ("planar", "arm", False), ("spatial", "arm", False))
MODES_ARGV = ["modes", "planar", "--vibration", "avee", "--zeta-target", "0.5", "--stability-limit"]
QUICK_MODES_ARGV = ["modes", "planar", "--vibration", "avee", "--duration", "2.5"]


def case(name: str, vibration: str, repeats: int, t_op: float | None = None, native: bool = True) -> dict[str, Any]:
    """Time both methods on one scenario's operating point (``native``: the controller's kernel, else its class)."""
    sc = load_scenario(name, vibration)
    t_op = sc.duration if t_op is None else t_op
    loop = ClosedLoop.from_scenario(sc, native_controller=native)
    op = loop.advance(loop.initial(), t_op)
    res, _ = loop.run(op, loop.dt)
    surface = loop.sim.surfaces[0].name
    smap = ClosedLoopStepMap(loop, op)
    x0 = smap.state()
    out: dict[str, Any] = {"scenario": name, "vibration": vibration, "native_controller": native,
                           "t_op_s": t_op, "states": int(x0.size),
                           "in_contact": bool(res.arrays[f"contact.{surface}.normal_force"][0] > 0),
                           "friction": bool(np.any(res.arrays[f"contact.{surface}.friction"][0] != 0))}
    a = {}
    for method in ("fd", "exact"):
        linearise(smap, x0, method=method)  # warm-up (the exact map builds its plant linearisation once)
        wall, cpu, a[method] = bs.best_time(lambda m=method: linearise(smap, x0, method=m), repeats)
        out[f"{method}_ms"], out[f"{method}_cpu_ms"] = wall * 1e3, cpu * 1e3
    out["fd_over_exact"] = out["fd_ms"] / out["exact_ms"]
    out["fd_over_exact_cpu"] = out["fd_cpu_ms"] / out["exact_cpu_ms"]
    out["rel_error"] = float(np.linalg.norm(a["exact"] - a["fd"]) / np.linalg.norm(a["fd"]))
    return out


def modes_command(argv: list[str], repeats: int) -> dict[str, Any]:
    """Wall time of the ``fbmm`` command with each ``--linearise`` (a subprocess each)."""
    out: dict[str, Any] = {"argv": ["fbmm", *argv]}
    for method in ("fd", "exact"):
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "sims.cli", *argv, "--linearise", method], check=True,
                           capture_output=True, timeout=600)
            best = min(best, time.perf_counter() - t0)
        out[f"{method}_s"] = best
    out["fd_over_exact"] = out["fd_s"] / out["exact_s"]
    return out


def run(quick: bool = False, repeats: int | None = None) -> dict[str, Any]:
    """Measure; returns the JSON-ready report."""
    repeats = repeats or (1 if quick else 5)
    cases = CASES[:2] if quick else CASES
    out_cases = {f"{name}-{vib}" + ("" if native else "-python"):
                 case(name, vib, repeats, t_op=3.0 if quick and name == "spatial" else None, native=native)
                 for name, vib, native in cases}
    command = modes_command(QUICK_MODES_ARGV if quick else MODES_ARGV, 1 if quick else 3)
    return {"benchmark": "bench_linearise", "quick": quick, "repeats": repeats, "cases": out_cases,
            "modes_command": command, "versions": bs.versions(), "machine": bs.machine(), "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [f"time per closed-loop Jacobian (best of {report['repeats']}), central differences of the map (fd) "
             "against exact", f"{'case':<20}{'t_op':>6}{'states':>7}{'fd [ms]':>9}{'exact [ms]':>11}{'fd/exact':>9}"
             f"{'CPU fd/ex':>10}{'rel. error':>11}  contact"]
    for key, c in report["cases"].items():
        contact = ("in contact" + (", friction" if c["friction"] else "")) if c["in_contact"] else "free"
        lines.append(f"{key:<20}{c['t_op_s']:>6g}{c['states']:>7}{c['fd_ms']:>9.2f}{c['exact_ms']:>11.2f}"
                     f"{c['fd_over_exact']:>9.2f}{c['fd_over_exact_cpu']:>10.2f}{c['rel_error']:>11.1e}  {contact}")
    m = report["modes_command"]
    lines.append(f"{' '.join(m['argv'])}: --linearise fd {m['fd_s']:.2f} s, exact {m['exact_s']:.2f} s "
                 f"(fd/exact {m['fd_over_exact']:.2f})")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = bs.parser(__doc__, "fewer cases and repeats (a smoke test)", "best of N (default 5, quick 1)")
    args = bs.parse(ap, argv, "repeats")
    return bs.publish(run(quick=args.quick, repeats=args.repeats), format_table, args.json)

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
