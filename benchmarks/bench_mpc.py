"""Planning through the flexible base (issue 30): the cost of a node, and MPC on the planar roof strike.

node
    ``fbmm.ocp.Plant`` of the scenario's robot and surface, ``n_steps`` = 10 engine steps per node, at the state of
    the scenario's SMIC run in contact (planar 1.7 s, spatial 3.0 s: the wall's friction active): ``calc`` is the
    node's step (the native engine, ``Plant.step``) plus the running cost of ``sims.planning.task_costs``;
    ``calcDiff`` is the chained step Jacobian (``Plant.derivatives``: the native linearisation, one call a node)
    plus the cost's Gauss-Newton derivatives, and the same on ``fbmm.step_jacobian``'s Python path beside it.
    Best of ``--repeats``, wall time per node [µs].
mpc
    ``fbmm run planar --controller mpc`` in-process (``sims.planning.mpc_settings``: 10 ms nodes, 30 nodes, a
    re-plan every 50 ms, 2 BoxFDDP iterations) over the scenario's duration (quick: 2.0 s), and SMIC alone on the
    same scenario: the metrics of docs/design.md §7 (from the recorded state), the wall time of the run, and per
    re-plan the solve's wall time (median, max), its iterations and the statuses (``info.mpc_status``).
spatial (``--spatial``)
    ``fbmm run spatial --controller mpc`` (106 nodes: ``sims.planning.MPC_HORIZON_S``; ``--horizon N`` another)
    planning with the nominal model, on the nominal plant and with the tyre
    stiffness (K1, K2), the tyre damping or the wall stiffness 20 % off, and with the robustness case's encoder
    noise (planned with the plant's own model); SMIC alone on the same plant beside each.
planned
    ``fbmm run planar --controller planned``: a trajectory optimisation of the whole run (400 nodes, 30 BoxFDDP
    iterations from the SMIC run held at the plan's interval), then followed in the simulator; the solve's wall
    time, status and cost, and the run's metrics. Not in ``--quick``.
planar front (``--planar-front``)
    the planar MPC over the whole run at the vibration and force weights of ``PLANAR_FRONT`` (each alone raised,
    then both; no base-deflection term): the metrics, the wall time and the statuses of each.
robustness
    the planar MPC planning with the nominal model while the plant's suspension stiffness ``k``, damping ``c``
    or the roof's stiffness is 20 % off (each alone, both signs), and with noise on the encoders
    (``noise_q`` = 1e-4 m or rad, ``noise_v`` = 1e-3 m/s or rad/s, an assumption); SMIC alone on the same
    plant beside each. Not in ``--quick``.

Usage::

    python benchmarks/bench_mpc.py [--quick] [--spatial [--spatial-cases nominal,noise,...]] [--planar-front]
        [--effort start|static] [--json PATH] [--repeats N]

JSON keys: ``benchmark, quick, repeats, node, mpc, planned, robustness, spatial, planar_front, versions, machine,
source``; ``planar_front[case]`` has ``weights, wall_s, statuses, metrics``;
``node[scenario]`` has ``n_steps, nx, ndx, nu, friction, linearisation`` (the path ``calc_diff_us`` took: ``native``
or ``python``)``, calc_us, calc_diff_us, calc_diff_python_us`` (the same node on the Python path)``, calc_us_per_step,
calc_diff_us_per_step``; ``mpc`` has ``duration_s, settings, weights, wall_s, replans, solve_median_s, solve_max_s,
iterations_median, statuses, metrics`` (``mpc`` and ``smic``: the keys of ``METRICS``); ``planned`` has ``solve_s,
status, iterations, cost, nodes, wall_s, metrics``; ``robustness[case]`` has ``overrides, wall_s, statuses, metrics``
(``mpc``, ``smic``); ``spatial[case]`` has ``overrides, settings, weights, wall_s, statuses, solve_median_s,
solve_max_s, mpc, smic`` (each the keys of ``SPATIAL_METRICS``, or ``diverged``: the divergence's message).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script's versions/machine/source/best_time

import fbmm  # noqa: E402
import sims  # noqa: E402
from controllers.planned import MPC_STATUS  # noqa: E402
from fbmm.ocp import Plant  # noqa: E402
from fbmm.step_jacobian import StepLinearisation  # noqa: E402
from sims.planning import (  # noqa: E402
    EFFORT_REFERENCES,
    MPC_SETTINGS,
    PLAN_SETTINGS,
    WEIGHTS,
    build_mpc,
    drive_reference,
    mpc_settings,
    task_costs,
)

#: The metrics compared (docs/design.md §7).
METRICS = ("contact_onset_s", "base_vibration_rms_after_contact_m", "base_vibration_max_after_contact_m",
           "contact_force_settling_time_s", "contact_force_steady_N", "contact_force_steady_error_N",
           "ee_tangential_rms_error_m", "peak_joint_torque_contact_Nm", "peak_contact_force_N")
#: Where each scenario's node is timed: its SMIC run at this time [s] (in contact).
NODE_AT = {"planar": 1.7, "spatial": 3.0}


def node(name: str, repeats: int, n_steps: int = 10) -> dict[str, Any]:
    """Time ``calc`` and ``calcDiff`` of one node of ``name``'s plant at its SMIC run's contact state."""
    sc = sims.load_scenario(name)
    sim = sims.simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, int(round(NODE_AT[name] / sc.dt)))
    plant = Plant(sc.robot, sc.surface, sc.dt, n_steps)
    running, _ = task_costs(sc, plant)
    x = plant.state(state.q, state.v)
    u = np.asarray(state.to_dict()["tau_cmd"])[plant.joints]

    def calc() -> None:
        plant.step(x, u)
        running.evaluate(x, u, NODE_AT[name])

    def calc_diff() -> Any:
        running.evaluate(x, u, NODE_AT[name], derivatives=True)
        return plant.derivatives(x, u)

    calc()
    d = calc_diff()
    wall_calc = bs.best_time(calc, repeats)[0]
    engine = plant.linearisation.engine
    wall_diff = bs.best_time(calc_diff, repeats)[0]
    plant.linearisation = StepLinearisation(plant.sim.setup, engine="python")  # the same node on the Python path
    wall_py = bs.best_time(calc_diff, repeats)[0]
    return {"n_steps": n_steps, "nx": plant.nx, "ndx": plant.ndx, "nu": plant.nu, "friction": bool(d.friction_fd),
            "linearisation": engine, "calc_us": wall_calc * 1e6, "calc_diff_us": wall_diff * 1e6,
            "calc_diff_python_us": wall_py * 1e6, "calc_us_per_step": wall_calc * 1e6 / n_steps,
            "calc_diff_us_per_step": wall_diff * 1e6 / n_steps}


def _metrics(result: Any, force: float, scenario: Any) -> dict[str, Any]:
    m = result.metrics(force_desired=force)
    return {**{k: m.get(k) for k in METRICS}, "drive_excursion": drive_excursion(result, scenario)}


def drive_excursion(result: Any, scenario: Any) -> dict[str, float]:
    """The largest excursion of each drive coordinate from the vehicle's path over the run (``x_b`` [m], ...).

    The path is :func:`sims.planning.drive_reference` (the scenario's ``base_path``, else the start pose); the
    excursion is the tangent ``q_ref(t) ⊖ q(t)`` on ``robot.base``.
    """
    model, base = scenario.robot.model, list(scenario.robot.base)
    worst = np.zeros(len(base))
    for t, q in zip(result.t, result.q, strict=True):
        worst = np.maximum(worst, np.abs(pin.difference(model, drive_reference(scenario, float(t)), q)[base]))
    return {scenario.robot.q_names[i]: float(w) for i, w in zip(base, worst, strict=True)}


def mpc(duration: float) -> dict[str, Any]:
    """The planar MPC run against SMIC alone (module docstring)."""
    smic = sims.load_scenario("planar", duration=duration)
    force = float(smic.params["F_d"])
    ref = sims.run(smic)
    sc = sims.load_scenario("planar", controller="mpc", duration=duration)
    t0 = time.perf_counter()
    res = sims.run(sc)
    wall = time.perf_counter() - t0
    solve_s = np.asarray(getattr(res, "info.mpc_solve_s"))
    iters = np.asarray(getattr(res, "info.mpc_iterations"))
    replans = solve_s > 0.0
    return {"duration_s": duration, "settings": mpc_settings(sc), "weights": WEIGHTS, "wall_s": wall,
            "replans": int(np.sum(replans)), "solve_median_s": float(np.median(solve_s[replans])),
            "solve_max_s": float(np.max(solve_s[replans])), "iterations_median": float(np.median(iters[replans])),
            "statuses": _statuses(res),
            "metrics": {"mpc": _metrics(res, force, sc), "smic": _metrics(ref, force, smic)}}


#: The plant's deviations from the model the MPC plans with (scenario parameters), and the noise case.
ROBUSTNESS: dict[str, dict[str, Any]] = {
    "k+20%": {"robot_k": 2400.0}, "k-20%": {"robot_k": 1600.0}, "c+20%": {"robot_c": 120.0},
    "c-20%": {"robot_c": 80.0}, "roof+20%": {"wall_stiffness": 1200.0}, "roof-20%": {"wall_stiffness": 800.0},
    "noise": {"noise_q": 1e-4, "noise_v": 1e-3}}


def _statuses(res: Any) -> dict[str, int]:
    status = np.asarray(getattr(res, "info.mpc_status"))
    replans = np.asarray(getattr(res, "info.mpc_solve_s")) > 0.0
    names = {v: k for k, v in MPC_STATUS.items()}
    return {names[float(s)]: int(np.sum(status[replans] == s)) for s in np.unique(status[replans])}


def _mpc_on(plant: Any, nominal: Any, overrides: dict[str, Any], weights: dict[str, float] | None = None,
            **settings: Any) -> Any:
    """The scenario MPC for ``plant``: planned with ``nominal``'s model, or the plant's own in the noise case.

    ``settings`` override :func:`sims.planning.mpc_settings` (``--horizon``).
    """
    noise = "noise_q" in overrides  # the noise case plans with the plant's own (exact) model
    return build_mpc(plant, model=None if noise else nominal.robot, surface=None if noise else nominal.surface,
                     weights=weights, **settings)


#: The planar MPC's (vibration, force) weights of ``--planar-front``, without the base-deflection term: each weight
#: alone at 1, 3, 10 (and the vibration's 30) times its value before 0.3 (1e2, 1), then both raised together.
PLANAR_FRONT = ((1e2, 1.0), (3e2, 1.0), (1e3, 1.0), (3e3, 1.0), (1e2, 3.0), (1e2, 10.0), (3e2, 3.0), (3e2, 10.0),
                (1e3, 10.0), (1e3, 30.0))


def planar_front(pairs: Sequence[tuple[float, float]] = PLANAR_FRONT) -> dict[str, Any]:
    """The planar MPC (4 s) at other vibration and force weights: what its two targets trade (module docstring)."""
    out: dict[str, Any] = {}
    for vibration, force in pairs:
        sc = sims.load_scenario("planar")
        weights = {"vibration": vibration, "force": force, "deflection": 0.0}
        ctrl = build_mpc(sc, weights=weights)
        t0 = time.perf_counter()
        res = sims.run(dataclasses.replace(sc, controller=ctrl, controller_kind="mpc"))
        out[f"vibration={vibration:g},force={force:g}"] = {"weights": weights, "wall_s": time.perf_counter() - t0,
                                                             "statuses": _statuses(res),
                                                             "metrics": _metrics(res, float(sc.params["F_d"]), sc)}
    return out


def robustness(duration: float) -> dict[str, Any]:
    """The planar MPC with the nominal model on perturbed plants (module docstring)."""
    nominal = sims.load_scenario("planar", duration=duration)
    out: dict[str, Any] = {}
    for name, overrides in ROBUSTNESS.items():
        plant = sims.load_scenario("planar", duration=duration, **overrides)
        force = float(plant.params["F_d"])
        ref = sims.run(plant)
        mpc = _mpc_on(plant, nominal, overrides)
        t0 = time.perf_counter()
        res = sims.run(dataclasses.replace(plant, controller=mpc))
        out[name] = {"overrides": overrides, "wall_s": time.perf_counter() - t0, "statuses": _statuses(res),
                     "metrics": {"mpc": _metrics(res, force, plant), "smic": _metrics(ref, force, plant)}}
    return out


#: The spatial plant's deviations from the model (``--spatial``): tyre stiffness (K1 and K2 together), tyre damping,
#: wall stiffness, each 20 % off; and the planar case's encoder noise, planned with the plant's own model.
SPATIAL_ROBUSTNESS: dict[str, dict[str, Any]] = {
    "tyre+20%": {"robot_K1": 1200.0, "robot_K2": 12000.0}, "tyre-20%": {"robot_K1": 800.0, "robot_K2": 8000.0},
    "c_t+20%": {"robot_c_t": 240.0}, "c_t-20%": {"robot_c_t": 160.0}, "wall+20%": {"wall_stiffness": 1200.0},
    "wall-20%": {"wall_stiffness": 800.0}, "noise": ROBUSTNESS["noise"]}
#: The spatial metrics of the issue's targets (docs/design.md §7).
SPATIAL_METRICS = ("contact_onset_s", "ee_path_rms_error_m", "ee_path_max_error_m", "ee_tangential_rms_error_m",
                   "base_vibration_rms_after_contact_m", "base_vibration_max_after_contact_m",
                   "contact_force_steady_error_N", "peak_joint_torque_contact_Nm")


def spatial(cases: Sequence[str] = ("nominal", *SPATIAL_ROBUSTNESS), weights: dict[str, float] | None = None,
            **settings: Any) -> dict[str, Any]:
    """The spatial circle with MPC (nominal model) on the nominal and perturbed plants, SMIC alone beside each.

    ``weights`` override :data:`sims.planning.WEIGHTS`, ``settings`` :func:`sims.planning.mpc_settings`
    (``horizon``, ``force_integral``, ...).
    """
    nominal = sims.load_scenario("spatial")
    out: dict[str, Any] = {}
    for name in cases:
        overrides = {} if name == "nominal" else SPATIAL_ROBUSTNESS[name]
        plant = sims.load_scenario("spatial", **overrides)
        ref = _run_or_diverged(plant)
        mpc = _mpc_on(plant, nominal, overrides, weights, **settings)
        t0 = time.perf_counter()
        res = _run_or_diverged(dataclasses.replace(plant, controller=mpc))
        wall = time.perf_counter() - t0
        entry: dict[str, Any] = {"overrides": overrides, "settings": mpc_settings(plant, **settings),
                                 "weights": {**WEIGHTS, **(weights or {})}, "wall_s": wall}
        for key, r in (("mpc", res), ("smic", ref)):
            if isinstance(r, str):
                entry[key] = {"diverged": r}
                continue
            m = r.metrics()
            entry[key] = {**{k: m.get(k) for k in SPATIAL_METRICS}, "drive_excursion": drive_excursion(r, plant)}
            if key == "mpc":
                solve_s = np.asarray(getattr(r, "info.mpc_solve_s"))
                entry.update(statuses=_statuses(r), solve_median_s=float(np.median(solve_s[solve_s > 0])),
                             solve_max_s=float(solve_s.max()))
        out[name] = entry
        print(name, entry, flush=True)
    return out


def _run_or_diverged(scenario: Any) -> Any:
    """The scenario's result, or the divergence's message (a plant 20 % off can throw SMIC out)."""
    try:
        return sims.run(scenario)
    except fbmm.SimulationDiverged as exc:
        return str(exc)


def planned(duration: float) -> dict[str, Any]:
    """The planar trajectory optimisation followed in the simulator (module docstring)."""
    sc = sims.load_scenario("planar", controller="planned", duration=duration)
    t0 = time.perf_counter()
    res = sims.run(sc)
    wall = time.perf_counter() - t0
    plan = sc.controller.plan  # fbmm.simulate steps the object it is given: its plan was solved at the reset
    return {"solve_s": plan.seconds, "status": plan.status, "iterations": plan.iterations, "cost": plan.cost,
            "nodes": len(plan.us), "wall_s": wall, "metrics": _metrics(res, float(sc.params["F_d"]), sc)}


def run(quick: bool = False, repeats: int | None = None) -> dict[str, Any]:
    """Measure; returns the JSON-ready report."""
    measured = {"versions": bs.versions(), "machine": bs.machine(), "source": bs.source()}  # the code loaded now
    repeats = repeats or (2 if quick else 5)
    nodes = {name: node(name, repeats) for name in ("planar", "spatial")}
    duration = 2.0 if quick else float(sims.load_scenario("planar").duration)
    return {"benchmark": "bench_mpc", "quick": quick, "repeats": repeats, "node": nodes, "mpc": mpc(duration),
            "planned": None if quick else planned(duration), "robustness": None if quick else robustness(duration),
            **measured}


def format_table(report: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [f"one node of 10 engine steps (best of {report['repeats']}), wall time",
             f"{'scenario':<10}{'nx':>4}{'nu':>4}{'calc [us]':>11}{'calcDiff [us]':>15}{'(path)':>8}"
             f"{'Python path [us]':>18}  friction"]
    for name, c in report["node"].items():
        lines.append(f"{name:<10}{c['nx']:>4}{c['nu']:>4}{c['calc_us']:>11.1f}{c['calc_diff_us']:>15.1f}"
                     f"{c['linearisation']:>8}{c['calc_diff_python_us']:>18.1f}  {c['friction']}")
    if report.get("planned"):
        p = report["planned"]
        lines.append(f"planar planned: {p['nodes']} nodes solved in {p['solve_s']:.1f} s ({p['status']}, "
                     f"{p['iterations']} iterations, cost {p['cost']:.4g}); run wall {p['wall_s']:.1f} s")
    m = report["mpc"]
    lines.append(f"planar MPC, {m['duration_s']:g} s: wall {m['wall_s']:.1f} s, {m['replans']} re-plans, solve "
                 f"median {m['solve_median_s'] * 1e3:.0f} ms, max {m['solve_max_s'] * 1e3:.0f} ms, iterations "
                 f"{m['iterations_median']:g}, statuses {m['statuses']}")
    lines.append(f"{'metric':<36}{'MPC':>14}{'SMIC alone':>14}" + (f"{'planned':>14}" if report.get("planned")
                                                                        else ""))
    for key in METRICS:
        a, b = m["metrics"]["mpc"][key], m["metrics"]["smic"][key]
        lines.append(f"{key:<36}{_fmt(a):>14}{_fmt(b):>14}" + (
            f"{_fmt(report['planned']['metrics'][key]):>14}" if report.get("planned") else ""))
    for name, c in (report.get("robustness") or {}).items():
        lines.append(f"{name}: statuses {c['statuses']}, base vibration MPC "
                     f"{_fmt(c['metrics']['mpc']['base_vibration_rms_after_contact_m'])} m, SMIC "
                     f"{_fmt(c['metrics']['smic']['base_vibration_rms_after_contact_m'])} m; force steady error MPC "
                     f"{_fmt(c['metrics']['mpc']['contact_force_steady_error_N'])} N")
    for name, c in (report.get("planar_front") or {}).items():
        mm = c["metrics"]
        lines.append(f"planar MPC {name}: base vibration {_fmt(mm['base_vibration_rms_after_contact_m'])} m, force "
                     f"settling {_fmt(mm['contact_force_settling_time_s'])} s, steady error "
                     f"{_fmt(mm['contact_force_steady_error_N'])} N, peak torque "
                     f"{_fmt(mm['peak_joint_torque_contact_Nm'])} N·m")
    return "\n".join(lines)


def _fmt(x: Any) -> str:
    return "None" if x is None else f"{x:.4g}"


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = bs.parser(__doc__, "a 2 s MPC run and 2 repeats (a smoke test)", "best of N (default 5, quick 2)")
    ap.add_argument("--spatial", action="store_true", help="also the spatial circle: MPC on the nominal plant and "
                    "the six 20 %% deviations and encoder noise (about 5 min each on 2 cores)")
    ap.add_argument("--spatial-cases", metavar="NAMES", default=",".join(("nominal", *SPATIAL_ROBUSTNESS)),
                    help="with --spatial: which cases, comma-separated (default all: %(default)s)")
    ap.add_argument("--horizon", type=int, metavar="N", help="with --spatial: MPC nodes per plan (default: one "
                    "period of the slowest base mode, sims.planning.MPC_HORIZON_S)")
    ap.add_argument("--force-integral", type=float, metavar="K", help="with --spatial: the MPC's force integral "
                    "[1/s] (default MPC_SETTINGS' 0)")
    ap.add_argument("--weight", action="append", default=[], metavar="NAME=VALUE",
                    help="with --spatial: a cost weight of sims.planning.WEIGHTS (repeatable), e.g. drive=100")
    ap.add_argument("--planar-front", action="store_true", help="also the planar MPC at the vibration and force "
                    "weights of PLANAR_FRONT (ten 4 s runs, about 40 s)")
    ap.add_argument("--effort", choices=EFFORT_REFERENCES, help="the effort term's reference, every run (default "
                    "sims.planning.EFFORT)")
    args = bs.parse(ap, argv, "repeats")
    if args.effort:  # the settings every planner of this run reads (and reports)
        MPC_SETTINGS["effort"] = PLAN_SETTINGS["effort"] = args.effort
    cases = [c for c in args.spatial_cases.split(",") if c]
    unknown = [c for c in cases if c != "nominal" and c not in SPATIAL_ROBUSTNESS]
    if unknown or not cases:
        ap.error(f"--spatial-cases: {', '.join(unknown) or 'none given'} not among "
                 f"{', '.join(('nominal', *SPATIAL_ROBUSTNESS))}")
    report = run(quick=args.quick, repeats=args.repeats)
    weights = {}
    for item in args.weight:
        key, _, value = item.partition("=")
        if key not in WEIGHTS or not value:
            ap.error(f"--weight {item!r}: NAME=VALUE with NAME among {', '.join(WEIGHTS)}")
        weights[key] = float(value)
    settings = {k: v for k, v in (("horizon", args.horizon), ("force_integral", args.force_integral)) if v is not None}
    report["spatial"] = spatial(cases, weights or None, **settings) if args.spatial else None
    report["planar_front"] = planar_front() if args.planar_front else None
    return bs.publish(report, format_table, args.json)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
