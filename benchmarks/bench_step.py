"""Step time of the built-in robots, passive and closed-loop, against Pinocchio's kernel floor; memory of a long run.

passive step
    one fbmm integrator step with no controller and no surface (kinematics, force elements, sensors, ABA,
    logging), from the robot's default start.
closed-loop step
    one step of the sims scenario (``planar`` / ``spatial``) with ``vibration="avee"``: SMIC + AVEE, the
    suspension (planar) or the four tyres (spatial), and the wall or roof contact with Coulomb friction
    (``mu`` set explicitly for both scenarios, see ``CLOSED_LOOP``). The run lengths are chosen so that the
    contact is made before the shorter run ends (the JSON gives the contact onset and the fraction of the
    measured window spent in contact).
step time
    measured as the difference of two runs of different length divided by the difference of their step
    counts, so loading, allocation, controller reset and result assembly cancel. Best of ``--repeats`` for
    each length, the two lengths' runs alternating (short, long, short, ...), so that a burst of load on the
    shared machine falls on both instead of inflating every run of one length (which once made the
    difference, and so the step, come out less than half of what it is).
kernel floor
    the Pinocchio calls one closed-loop step cannot avoid, back to back on the same model and data with no
    Python around them but the loop (``FLOOR_CALLS``: kinematics with ``v`` and ``a``, frame placements,
    joint Jacobians and their time variation, ``crba``, ``nonLinearEffects``, ``aba``). The passive floor
    (``PASSIVE_FLOOR_CALLS``) is the subset a passive step needs.
real-time factor
    simulated seconds per wall second at ``--dt`` (``dt / step time``).
memory
    one closed-loop ``spatial`` run (10 DOF) of ``--memory-duration`` seconds (60 s; 2 s with ``--quick``)
    under ``tracemalloc`` (peak of the traced Python and NumPy allocations) while a thread samples the
    process RSS with psutil every 20 ms (peak RSS minus RSS before the run). tracemalloc slows the run
    several times, so its wall time is reported but is not a speed figure.

Usage::

    python benchmarks/bench_step.py [--quick] [--json PATH] [--repeats N] [--dt DT] [--memory-duration S]
                                    [--profile PATH]

Every time is measured twice, as wall time (``time.perf_counter``) and as the process CPU time
(``time.process_time``, which leaves out the time the process waits for a core on a shared machine); keys
ending in ``cpu`` are the CPU-time figures.

JSON keys: ``benchmark, quick, dt, repeats, floor, passive, closed_loop, robots, memory, versions, machine,
source``. ``robots[name]``: ``nq, nv, floor, passive_floor`` (each ``us, cpu_us`` per iteration) and
``passive, closed_loop``, each with ``step_us, step_cpu_us, rtf, rtf_cpu, over_floor, over_floor_cpu,
runs_s, runs_cpu_s, steps`` (passive also ``over_passive_floor[_cpu]``; closed loop also ``durations_s,
contact_onset_s, contact_fraction_in_window, status``). ``memory``: ``tracemalloc_peak_MiB,
rss_growth_peak_MiB, rss_before_MiB, rss_peak_MiB, result_arrays_MiB, duration_s, steps, samples, ...``.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import threading
import time
import tracemalloc
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm

ROBOTS = ("planar", "spatial")

#: The Pinocchio calls of the kernel floor (one closed-loop step), in order.
FLOOR_CALLS = ["forwardKinematics(q, v, a)", "updateFramePlacements", "computeJointJacobians",
               "computeJointJacobiansTimeVariation", "crba", "nonLinearEffects", "aba"]
#: The subset a passive step needs.
PASSIVE_FLOOR_CALLS = ["forwardKinematics(q, v)", "updateFramePlacements", "computeJointJacobians", "aba"]

#: Closed-loop cases: scenario, the two run lengths [s] (contact made before the shorter ends), overrides.
CLOSED_LOOP: dict[str, dict[str, Any]] = {
    "planar": {"durations_s": (2.0, 3.0), "quick_durations_s": (1.75, 1.85), "vibration": "avee",
               "overrides": {"mu": 0.3}},
    "spatial": {"durations_s": (3.0, 4.0), "quick_durations_s": (2.45, 2.55), "vibration": "avee",
                "overrides": {"mu": 0.3}},
}


def best_time(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Best wall time and best process CPU time [s] of ``fn()`` over ``repeats`` calls, and its last value."""
    wall = cpu = float("inf")
    out = None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu, out


def best_times(fns: Sequence[Callable[[], Any]], repeats: int) -> list[tuple[float, float, Any]]:
    """:func:`best_time` of each of ``fns``, their calls alternating: ``fns[0]``, ``fns[1]``, ..., then again."""
    best = [[float("inf"), float("inf"), None] for _ in fns]
    for _ in range(repeats):
        for b, fn in zip(best, fns, strict=True):
            wall, cpu, b[2] = best_time(fn, 1)
            b[0], b[1] = min(b[0], wall), min(b[1], cpu)
    return [(b[0], b[1], b[2]) for b in best]


def per_step(runs: Sequence[tuple[float, float]], steps: Sequence[int], dt: float) -> dict[str, Any]:
    """Step time from two runs' ``(wall, cpu)`` times and step counts; RTF = ``dt / step``."""
    (w0, c0), (w1, c1) = runs
    wall, cpu = (w1 - w0) / (steps[1] - steps[0]), (c1 - c0) / (steps[1] - steps[0])
    return {"step_us": wall * 1e6, "step_cpu_us": cpu * 1e6,
            "rtf": dt / wall if wall > 0 else None, "rtf_cpu": dt / cpu if cpu > 0 else None,
            "runs_s": [w0, w1], "runs_cpu_s": [c0, c1], "steps": list(steps)}


def passive_step(robot: fbmm.Robot, durations: tuple[float, float], dt: float, repeats: int,
                 engine: str = "native") -> dict[str, Any]:
    """Per-step time of a passive run as the difference of two run lengths (after a short warm-up)."""
    fbmm.simulate(robot, duration=10 * dt, dt=dt, engine=engine)  # warm-up (imports, caches)
    n = [int(round(d / dt)) for d in durations]
    timed = best_times([lambda d=d: fbmm.simulate(robot, duration=d, dt=dt, engine=engine) for d in durations],
                       repeats)
    return per_step([t[:2] for t in timed], n, dt)


def unrecorded_step(robot: fbmm.Robot, counts: tuple[int, int], dt: float, repeats: int) -> dict[str, Any]:
    """Per-step time of ``Simulator.step(state, n)``, passive: the difference of two step counts.

    ``step`` advances the state without a recorder (no trajectory is kept), as ``mj_step(m, d, nstep)`` does,
    so this is the like-for-like figure for MuJoCo's own loop; :func:`passive_step` times ``fbmm.simulate``,
    which also records every channel at every step. Each timing starts from a fresh ``sim.reset()``, whose cost
    the difference of the two counts cancels.
    """
    sim = fbmm.Simulator(robot, dt=dt)
    sim.step(sim.reset(), 10)  # warm-up (imports, caches)
    timed = best_times([lambda n=n: sim.step(sim.reset(), n) for n in counts], repeats)
    return per_step([t[:2] for t in timed], list(counts), dt)


def kernel_floor(robot: fbmm.Robot, iterations: int, repeats: int, passive: bool = False) -> dict[str, float]:
    """Best time per iteration [µs, wall and CPU] of :data:`FLOOR_CALLS` (``passive``: the passive subset)."""
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(0)
    q = pin.integrate(model, robot.q0, rng.uniform(-0.1, 0.1, model.nv))
    v = rng.normal(0.0, 0.1, model.nv)
    a = rng.normal(0.0, 0.1, model.nv)
    tau = np.zeros(model.nv)

    def passive_loop() -> None:
        for _ in range(iterations):
            pin.forwardKinematics(model, data, q, v)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data, q)
            pin.aba(model, data, q, v, tau)

    def closed_loop() -> None:
        for _ in range(iterations):
            pin.forwardKinematics(model, data, q, v, a)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data, q)
            pin.computeJointJacobiansTimeVariation(model, data, q, v)
            pin.crba(model, data, q)
            pin.nonLinearEffects(model, data, q, v)
            pin.aba(model, data, q, v, tau)

    wall, cpu, _ = best_time(passive_loop if passive else closed_loop, repeats)
    return {"us": wall / iterations * 1e6, "cpu_us": cpu / iterations * 1e6}


def closed_loop_step(name: str, durations: tuple[float, float], repeats: int, dt: float,
                     engine: str = "native") -> dict[str, Any]:
    """Per-step time of the closed-loop scenario ``name`` (difference of two run lengths, after a warm-up)."""
    from sims.scenario import load_scenario
    from sims.scenario import run as run_scenario

    def run(scenario: Any) -> Any:
        return run_scenario(scenario, engine=engine)

    case = CLOSED_LOOP[name]
    run(load_scenario(name, case["vibration"], duration=10 * dt, dt=dt, control_period=dt, **case["overrides"]))
    scenarios = [load_scenario(name, case["vibration"], duration=d, dt=dt, control_period=dt, **case["overrides"])
                 for d in durations]
    timed = best_times([lambda s=s: run(s) for s in scenarios], repeats)
    runs = [t[:2] for t in timed]
    n = [int(round(d / dt)) for d in durations]
    long = timed[1][2]
    fn = np.asarray(long.contact_normal_force)
    t = np.asarray(long.t)
    touching = np.flatnonzero(fn > 0.0)
    window = t > durations[0]
    return {**per_step(runs, n, dt), "durations_s": list(durations),
            "contact_onset_s": float(t[touching[0]]) if touching.size else None,
            "contact_fraction_in_window": float(np.mean(fn[window] > 0.0)) if window.any() else 0.0,
            "status": long.meta["status"]}


class _RssSampler(threading.Thread):
    """Samples the process RSS every ``period`` seconds until stopped; keeps the peak."""

    def __init__(self, period: float = 0.02) -> None:
        super().__init__(daemon=True)
        import psutil

        self.proc = psutil.Process()
        self.period = period
        self.peak = self.proc.memory_info().rss
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(self.period):
            self.peak = max(self.peak, self.proc.memory_info().rss)

    def stop(self) -> int:
        self._stop_event.set()
        self.join()
        self.peak = max(self.peak, self.proc.memory_info().rss)
        return self.peak


def memory_run(duration: float, dt: float) -> dict[str, Any]:
    """Peak memory of one closed-loop spatial run of ``duration`` seconds (tracemalloc and RSS)."""
    from sims.scenario import load_scenario, run

    case = CLOSED_LOOP["spatial"]
    scenario = load_scenario("spatial", case["vibration"], duration=duration, dt=dt, control_period=dt,
                             **case["overrides"])
    gc.collect()
    sampler = _RssSampler()
    rss_before = sampler.peak
    sampler.start()
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        result = run(scenario)
        wall = time.perf_counter() - t0
        _, traced_peak = tracemalloc.get_traced_memory()
        overhead = tracemalloc.get_tracemalloc_memory()
    finally:
        tracemalloc.stop()
        rss_peak = sampler.stop()
    rss_after = sampler.proc.memory_info().rss
    mib = 1024.0**2
    return {
        "scenario": "spatial", "vibration": case["vibration"], "overrides": case["overrides"],
        "duration_s": duration, "dt": dt, "steps": int(round(duration / dt)), "samples": len(result),
        "status": result.meta["status"],
        "tracemalloc_peak_MiB": traced_peak / mib, "tracemalloc_overhead_MiB": overhead / mib,
        "rss_before_MiB": rss_before / mib, "rss_peak_MiB": rss_peak / mib,
        "rss_growth_peak_MiB": (rss_peak - rss_before) / mib, "rss_growth_after_MiB": (rss_after - rss_before) / mib,
        "result_arrays_MiB": sum(a.nbytes for a in result.arrays.values()) / mib,
        "result_bytes_per_step": sum(a.nbytes for a in result.arrays.values()) / max(1, len(result)),
        "wall_s_under_tracemalloc": wall,
    }


def profile_closed_loop(path: Path, duration: float = 4.0, dt: float = 1e-3) -> str:
    """Write a pyinstrument profile (text) of one closed-loop spatial run to ``path``; returns the text."""
    from pyinstrument import Profiler

    from sims.scenario import load_scenario, run

    case = CLOSED_LOOP["spatial"]
    scenario = load_scenario("spatial", case["vibration"], duration=duration, dt=dt, **case["overrides"])
    run(scenario)  # warm-up
    profiler = Profiler(interval=0.0005)
    profiler.start()
    run(scenario)
    profiler.stop()
    text = profiler.output_text(unicode=True, color=False, show_all=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text


def run(quick: bool = False, repeats: int | None = None, dt: float = 1e-3,
        memory_duration: float | None = None) -> dict[str, Any]:
    """Measure every robot; returns the JSON-ready report."""
    passive_durations = (0.05, 0.15) if quick else (2.0, 6.0)
    repeats = repeats or (1 if quick else 3)
    iterations = 200 if quick else 20000
    memory_duration = memory_duration or (2.0 if quick else 60.0)
    robots: dict[str, Any] = {}
    for name in ROBOTS:
        robot = fbmm.load_robot(name)
        passive = passive_step(robot, passive_durations, dt, repeats)
        floor = kernel_floor(robot, iterations, repeats)
        passive_floor = kernel_floor(robot, iterations, repeats, passive=True)
        durations = CLOSED_LOOP[name]["quick_durations_s" if quick else "durations_s"]
        closed = closed_loop_step(name, durations, repeats, dt)
        for entry in (passive, closed):
            entry["over_floor"] = entry["step_us"] / floor["us"]
            entry["over_floor_cpu"] = entry["step_cpu_us"] / floor["cpu_us"]
        passive["over_passive_floor"] = passive["step_us"] / passive_floor["us"]
        passive["over_passive_floor_cpu"] = passive["step_cpu_us"] / passive_floor["cpu_us"]
        robots[name] = {"nq": robot.nq, "nv": robot.nv, "floor": floor, "passive_floor": passive_floor,
                        "passive": passive, "closed_loop": closed}
        if not quick:  # the reference (plain-Python) engine: the 0.1 loop restated, for the before/after ratio
            ref_passive = passive_step(robot, (passive_durations[0] / 4, passive_durations[1] / 4), dt, repeats,
                                       engine="reference")
            ref_closed = closed_loop_step(name, durations, repeats, dt, engine="reference")
            robots[name]["reference"] = {"passive": ref_passive, "closed_loop": ref_closed}
            robots[name]["native_speedup"] = {"passive": ref_passive["step_us"] / passive["step_us"],
                                              "closed_loop": ref_closed["step_us"] / closed["step_us"]}
    memory = memory_run(memory_duration, dt)
    return {
        "benchmark": "bench_step",
        "quick": quick,
        "dt": dt,
        "repeats": repeats,
        "floor": {"calls": FLOOR_CALLS, "passive_calls": PASSIVE_FLOOR_CALLS, "iterations": iterations},
        "passive": {"durations_s": list(passive_durations),
                    "steps": [int(round(d / dt)) for d in passive_durations],
                    "start": "robot.q0, v = 0, no controller, no surface"},
        "closed_loop": {name: {"scenario": name, "vibration": c["vibration"], "overrides": c["overrides"],
                               "durations_s": list(c["quick_durations_s" if quick else "durations_s"]),
                               "controller": "SMIC + AVEE (sims.scenario)"} for name, c in CLOSED_LOOP.items()},
        "robots": robots,
        "memory": memory,
        "versions": versions(),
        "machine": machine(),
        "source": source(),
    }


def versions() -> dict[str, str]:
    """Versions of Python and the libraries measured."""
    out = {"python": platform.python_version(), "pinocchio": pin.__version__, "numpy": np.__version__,
           "fbmm": fbmm.__version__}
    try:
        import mujoco

        out["mujoco"] = mujoco.__version__
    except ImportError:  # pragma: no cover - the bench extra
        pass
    return out


def machine() -> dict[str, Any]:
    """CPU count and model (``/proc/cpuinfo``), architecture."""
    import os

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:  # pragma: no cover - not Linux
        pass
    return {"arch": platform.machine(), "nproc": os.cpu_count(), "cpu": cpu, "system": platform.system()}


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (wall time; CPU time in the second block)."""
    dt = report["dt"]
    pd = report["passive"]["durations_s"]
    lines = [f"step time at dt = {dt:g} s (difference of two run lengths, best of {report['repeats']}); "
             f"passive runs {pd[0]:g}/{pd[1]:g} s; closed loop "
             + ", ".join(f"{k} {c['durations_s'][0]:g}/{c['durations_s'][1]:g} s"
                         for k, c in report["closed_loop"].items())]
    for label, suffix in (("wall", ""), ("CPU", "_cpu")):
        unit = "us" if not suffix else "cpu_us"
        lines += [f"[{label} time]",
                  f"{'robot':<9}{'nv':>3}{'floor':>9}{'p.floor':>9}{'passive':>10}{'closed':>10}"
                  f"{'pas/flr':>9}{'cl/flr':>9}{'RTF pas':>9}{'RTF cl':>8}{'contact':>9}",
                  f"{'':<9}{'':>3}{'[µs]':>9}{'[µs]':>9}{'[µs]':>10}{'[µs]':>10}{'':>9}{'':>9}{'[-]':>9}"
                  f"{'[-]':>8}{'window':>9}"]
        for name, r in report["robots"].items():
            p, c = r["passive"], r["closed_loop"]
            lines.append(f"{name:<9}{r['nv']:>3}{r['floor'][unit]:>9.2f}{r['passive_floor'][unit]:>9.2f}"
                         f"{p['step' + suffix + '_us']:>10.1f}{c['step' + suffix + '_us']:>10.1f}"
                         f"{p['over_floor' + suffix]:>9.1f}{c['over_floor' + suffix]:>9.1f}"
                         f"{_fmt(p['rtf' + suffix], '.1f'):>9}{_fmt(c['rtf' + suffix], '.2f'):>8}"
                         f"{c['contact_fraction_in_window']:>9.2f}")
    lines.append("floor = " + " + ".join(report["floor"]["calls"]) + "; p.floor = "
                 + " + ".join(report["floor"]["passive_calls"]))
    for name, r in report["robots"].items():
        if "reference" in r:
            ref, sp = r["reference"], r["native_speedup"]
            lines.append(f"{name}: reference engine passive {ref['passive']['step_us']:.1f} µs, closed loop "
                         f"{ref['closed_loop']['step_us']:.1f} µs; native is {sp['passive']:.0f}x / "
                         f"{sp['closed_loop']:.0f}x faster (wall)")
    m = report["memory"]
    lines.append(f"memory, {m['duration_s']:g} s closed-loop spatial run ({m['steps']} steps, {m['samples']} "
                 f"samples): tracemalloc peak {m['tracemalloc_peak_MiB']:.1f} MiB, RSS growth (peak) "
                 f"{m['rss_growth_peak_MiB']:.1f} MiB, result arrays {m['result_arrays_MiB']:.1f} MiB "
                 f"({m['wall_s_under_tracemalloc']:.1f} s wall under tracemalloc)")
    return "\n".join(lines)


def source() -> dict[str, Any]:
    """The git commit measured and the uncommitted files of the measured packages (if any)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "fbmm", "controllers", "sims"], cwd=root,
                               capture_output=True, text=True, check=True, timeout=10).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "uncommitted": None}
    return {"commit": commit, "uncommitted": [line[3:] for line in dirty if line.strip()]}


def parser(doc: str, quick: str, repeats: str) -> argparse.ArgumentParser:
    """A script's parser with the options every benchmark takes: ``--quick``, ``--json PATH``, ``--repeats N``.

    Args:
        doc: The script's docstring; its first paragraph is the description.
        quick: What ``--quick`` shortens (its help).
        repeats: What ``--repeats`` repeats and its defaults (its help).
    """
    out = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    out.add_argument("--quick", action="store_true", help=quick)
    out.add_argument("--json", type=Path, metavar="PATH", help="write the report as JSON")
    out.add_argument("--repeats", type=int, default=None, help=repeats)
    return out


def parse(ap: argparse.ArgumentParser, argv: Sequence[str] | None, *counts: str) -> argparse.Namespace:
    """``ap.parse_args(argv)``, refusing (exit 2) a count option of ``counts`` (e.g. ``"repeats"``) given below 1."""
    args = ap.parse_args(argv)
    given = {f"--{name.replace('_', '-')}": getattr(args, name) for name in counts}
    bad = [option for option, value in given.items() if value is not None and value < 1]
    if bad:
        ap.error(f"{' and '.join(bad)} must be >= 1")
    return args


def publish(report: dict[str, Any], table: Callable[[dict[str, Any]], str], path: str | Path | None) -> int:
    """Print ``table(report)``, write ``report`` as JSON to ``path`` (:func:`write_json`); the exit code 0."""
    print(table(report))
    write_json(report, path)
    return 0


def write_json(report: dict[str, Any], path: str | Path | None) -> None:
    """Write ``report`` to ``path`` (parents created) and print ``wrote PATH``; nothing when ``path`` is None/empty.

    Every script's ``--json`` goes through here (``fbmm bench`` hides the ``wrote`` lines of its temporary files).
    """
    if not path:
        return
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = parser(__doc__, "tiny sizes (a smoke test, not a measurement)", "best of N runs (default 3, quick 1)")
    ap.add_argument("--dt", type=float, default=1e-3, help="integration step [s] (default 1e-3)")
    ap.add_argument("--memory-duration", type=float, default=None,
                    help="length of the memory run [s] (default 60, quick 2)")
    ap.add_argument("--profile", type=Path, metavar="PATH",
                    help="only write a pyinstrument profile of a 4 s closed-loop spatial run to PATH")
    args = parse(ap, argv, "repeats")
    if args.memory_duration is not None and args.memory_duration <= 0:
        ap.error("--memory-duration must be > 0")
    if args.profile is not None:
        print(profile_closed_loop(args.profile, dt=args.dt))
        print(f"wrote {args.profile}")
        return 0
    report = run(quick=args.quick, repeats=args.repeats, dt=args.dt, memory_duration=args.memory_duration)
    return publish(report, format_table, args.json)


if __name__ == "__main__":
    sys.exit(main())
