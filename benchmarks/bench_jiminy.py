"""Jiminy (a C++ simulator built on Pinocchio) on the spatial robot, against fbmm's passive step.

``jiminy_py`` bundles a Pinocchio build of its own and, when imported, installs it as the process's
``pinocchio`` module, so it cannot share a process (or, sensibly, an environment) with the ``pin`` wheel fbmm is
built against. The Jiminy side therefore runs in another interpreter, ``--python
PATH`` (a venv with ``pip install jiminy_py``); this script, in fbmm's environment, writes the model, measures
fbmm's passive step the way ``bench_step.py`` does and compares. Without ``--python`` (or when that interpreter
cannot import ``jiminy_py``) the report says so and measures nothing else.

The Jiminy model is the generated ``urdf/spatial.urdf`` without fbmm's ``<fbmm_*>`` tags, on a free-flyer base
(``has_freeflyer=True``). Each tyre is Jiminy's viscoelastic directional coupling force between the tyre point
on the base and a frame fixed in the world :data:`ANCHOR_HEIGHT` above it, with stiffness ``K2``, damping ``c``
and rest length :data:`ANCHOR_HEIGHT`: zero force at the unloaded height and, for small lateral motion, a vertical
spring, as in ``bench_mujoco.py``'s MuJoCo model. The tyre's ``K1·δ²`` term is omitted (0.1 % of the force at
the static load). Stepper ``euler_explicit`` at a fixed ``dtMax = dt`` (Jiminy's fixed-step Euler; fbmm's is
semi-implicit), sensors and controller off, every telemetry flag off.

Timing, both the same way: the difference of two run lengths (1 s and 3 s; best of ``--repeats`` each) divided
by the difference of their step counts; Jiminy through ``engine.simulate`` (its own C++ loop), fbmm through
``fbmm.simulate`` (which also records every channel). Check: the largest difference of the configurations
after :data:`TRACK_S` seconds of the passive run from the robot's start, Jiminy against fbmm with ``K1 = 0``
at ``dt`` and at ``dt / 10`` (different integrators: both are first order, so the difference must shrink
about tenfold with the step if the two engines simulate the same model).

Usage::

    python benchmarks/bench_jiminy.py --python /path/to/jiminy-venv/bin/python [--json PATH] [--repeats N]

JSON keys: ``benchmark, quick, dt, repeats, available, reason, jiminy: {version, step_us, runs_s, q_track},
fbmm_passive_step_us, fbmm_passive_step_cpu_us, fbmm_over_jiminy, track_s, track_dts, track_max_abs_diff,
versions, machine, source``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm
from fbmm.description import URDF_DIR, parse_force_tags, strip_force_tags

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script: the fbmm passive step, versions, machine, JSON

#: Height of the tyres' world anchors above the tyre points [m].
ANCHOR_HEIGHT = 100.0
#: Length of the trajectory check [s].
TRACK_S = 0.5

_JIMINY_CODE = r"""
import json, sys, time
import numpy as np
import jiminy_py
import jiminy_py.core as jiminy
spec = json.loads(sys.argv[1])
robot = jiminy.Robot()
robot.initialize(spec["urdf"], has_freeflyer=True, mesh_package_dirs=[], load_visual_meshes=False)
SE3 = jiminy.pinocchio.SE3 if hasattr(jiminy, "pinocchio") else __import__("pinocchio").SE3
for t in spec["tyres"]:
    robot.add_frame(t["name"], t["link"], SE3(np.eye(3), np.array(t["point"])))
    robot.add_frame(t["name"] + "_anchor", "universe",
                    SE3(np.eye(3), np.array(t["point"]) + np.array([0.0, 0.0, spec["anchor"]])))
engine = jiminy.Engine()
engine.add_robot(robot)
for t in spec["tyres"]:
    engine.register_viscoelastic_directional_coupling_force(robot.name, robot.name, t["name"], t["name"] + "_anchor",
                                                            t["K2"], t["c"], spec["anchor"])
opts = engine.get_options()
opts["stepper"]["odeSolver"] = "euler_explicit"
opts["stepper"]["dtMax"] = spec["dt"]
opts["stepper"]["sensorsUpdatePeriod"] = 0.0
opts["stepper"]["controllerUpdatePeriod"] = 0.0
for key in list(opts["telemetry"]):
    opts["telemetry"][key] = False
engine.set_options(opts)
q0 = np.array(spec["q0"])
v0 = np.zeros(robot.pinocchio_model.nv)
def run(duration):
    t0 = time.perf_counter()
    engine.simulate(duration, q0, v0)
    return time.perf_counter() - t0
run(0.1)
runs = [min(run(d) for _ in range(spec["repeats"])) for d in spec["durations"]]
q_track = []
for dt_track in spec["track_dts"]:
    opts["stepper"]["dtMax"] = dt_track
    engine.set_options(opts)
    engine.simulate(spec["track_s"], q0, v0)
    q_track.append(engine.robot_states[0].q.tolist())
print(json.dumps({"version": jiminy_py.__version__, "runs_s": runs, "q_track": q_track}))
"""


def _spec(dt: float, repeats: int, durations: tuple[float, float], urdf_path: Path) -> dict[str, Any]:
    urdf = (URDF_DIR / "spatial.urdf").read_text()
    robot = fbmm.load_robot("spatial")
    tyres = [{"name": tag.get("name"), "link": tag.get("link"),
              "point": [float(tag.get(k) or 0.0) for k in ("x", "y", "z")],
              "K2": float(tag.get("K2") or 0.0), "c": float(tag.get("c") or 0.0)}
             for tag in parse_force_tags(urdf) if tag.kind == "tyre"]
    urdf_path.write_text(strip_force_tags(urdf))
    return {"urdf": str(urdf_path), "tyres": tyres, "anchor": ANCHOR_HEIGHT, "dt": dt, "repeats": repeats,
            "durations": list(durations), "track_s": TRACK_S, "track_dts": [dt, dt / 10], "q0": robot.q0.tolist()}


def run(python: str | None, quick: bool = False, repeats: int | None = None, dt: float = 1e-3) -> dict[str, Any]:
    """Measure Jiminy (in ``python``) and fbmm (here) on the spatial robot; the JSON-ready report."""
    repeats = repeats or (1 if quick else 5)
    durations = (0.05, 0.15) if quick else (1.0, 3.0)
    report: dict[str, Any] = {"benchmark": "bench_jiminy", "quick": quick, "dt": dt, "repeats": repeats,
                              "available": False, "reason": None, "versions": bs.versions(), "machine": bs.machine(),
                              "source": bs.source()}
    if not python:
        report["reason"] = "no --python interpreter with jiminy_py given"
        return report
    with tempfile.TemporaryDirectory() as tmp:
        spec = _spec(dt, repeats, durations, Path(tmp) / "spatial_jiminy.urdf")
        proc = subprocess.run([python, "-c", _JIMINY_CODE, json.dumps(spec)], capture_output=True, text=True,
                              timeout=600)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        report["reason"] = f"the Jiminy interpreter failed: {last}"
        return report
    jim = json.loads(proc.stdout.strip().splitlines()[-1])
    steps = [int(round(d / dt)) for d in durations]
    jim["step_us"] = (jim["runs_s"][1] - jim["runs_s"][0]) / (steps[1] - steps[0]) * 1e6
    robot = fbmm.load_robot("spatial")
    passive = bs.passive_step(robot, durations, dt, repeats)
    ref = fbmm.load_robot("spatial", K1=0.0)
    track = []
    for dt_track, q_jim in zip(spec["track_dts"], jim["q_track"], strict=True):
        q_fbmm = np.asarray(fbmm.simulate(ref, duration=TRACK_S, dt=dt_track).q)[-1]
        track.append(float(np.max(np.abs(pin.difference(ref.model, q_fbmm, np.asarray(q_jim))))))
    report.update({"available": True, "jiminy": jim, "fbmm_passive_step_us": passive["step_us"],
                   "fbmm_passive_step_cpu_us": passive["step_cpu_us"],
                   "fbmm_over_jiminy": passive["step_us"] / jim["step_us"], "track_s": TRACK_S,
                   "track_dts": spec["track_dts"], "track_max_abs_diff": track})
    return report


def format_table(report: dict[str, Any]) -> str:
    """The human-readable summary."""
    if not report["available"]:
        return f"Jiminy not measured: {report['reason']}"
    j = report["jiminy"]
    return (f"spatial passive step, dt = {report['dt']:g} s (difference of two run lengths, best of "
            f"{report['repeats']}):\n"
            f"  Jiminy {j['version']} engine.simulate (euler_explicit): {j['step_us']:.2f} µs\n"
            f"  fbmm fbmm.simulate (records every channel):        {report['fbmm_passive_step_us']:.2f} µs\n"
            f"  fbmm / Jiminy {report['fbmm_over_jiminy']:.2f}\n"
            f"  configurations after {report['track_s']:g} s (fbmm with K1 = 0) differ by at most "
            + ", ".join(f"{d:.1e} at dt = {h:g} s" for d, h in zip(report["track_max_abs_diff"], report["track_dts"],
                                                                   strict=True)))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", help="an interpreter that can import jiminy_py (its own venv)")
    ap.add_argument("--quick", action="store_true", help="short runs (a check)")
    ap.add_argument("--json", type=Path, help="write the figures as JSON to this file")
    ap.add_argument("--repeats", type=int, help="best of N for each run length (default 5; 1 with --quick)")
    args = ap.parse_args(argv)
    report = run(args.python, quick=args.quick, repeats=args.repeats)
    print(format_table(report))
    bs.write_json(report, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
