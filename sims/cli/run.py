"""``fbmm run``: one case of a scenario, written as ``run.npz`` and ``metrics.json``.

On request also the figures and a replay; ``--view`` shows it live: it waits until a browser shows the page (or
Enter is pressed, or ``--wait`` seconds have passed), runs, writes the files, then keeps the viewer replaying the
run until Ctrl-C (or ``--keep`` seconds). A run that diverges saves what it computed before the error is reported.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from fbmm.errors import ParameterError, SimulationDiverged
from fbmm.files import output_folder
from fbmm.result import Result
from fbmm.run_metrics import rounded
from fbmm.viz.live import LiveView
from fbmm.viz.result_replay import replay_from_result
from sims.cli.common import Progress, add_scenario_arguments, scenario_overrides
from sims.scenario import load_scenario, run, simulator

__all__ = ["register", "cmd_run", "PRINTED"]

#: The metrics ``fbmm run`` prints (all of them go to ``metrics.json``).
PRINTED = ("contact_onset_s", "peak_active_force_contact_N", "active_window_contact_s", "base_settling_time_s",
           "base_settled", "contact_force_steady_N")


def _write_run(result: Result, out: Path, *, plot: bool, replay: bool) -> dict[str, Any]:
    result.save(out / "run.npz")
    metrics: dict[str, Any] = result.metrics()
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if plot:
        from fbmm.plots import save_run_figures  # matplotlib (extra "plot"): imported only when asked for

        save_run_figures(result, out)
    if replay:
        replay_from_result(result, out / "replay.html", progress=Progress(f"replay {out / 'replay.html'}"))
    return metrics


def cmd_run(args: argparse.Namespace) -> int:
    """Run one scenario case and write run.npz, metrics.json (and figures / replay)."""
    scenario = load_scenario(args.scenario, args.vibration, args.controller, **scenario_overrides(args))
    out = output_folder(args.out, "--out")
    if not args.view and (args.wait is not None or args.keep is not None or args.realtime):
        raise ParameterError("--view", False, "--view with --wait, --keep or --realtime",
                             "--wait, --keep and --realtime are options of the live view: add --view")
    view = None
    if args.view:
        view = LiveView(scenario.robot, surfaces=[scenario.surface], realtime=args.realtime)
    try:
        progress = Progress(f"{args.scenario}/{args.vibration}")
        if view is None:
            result = run(scenario, progress=progress)
        else:  # the view steps the simulator itself and redraws between slices of the run
            view.wait_for_browser(args.wait)
            sim = simulator(scenario)
            result = view.run(sim, sim.reset(scenario.q0, scenario.v0), scenario.duration, progress=progress)
        metrics = _write_run(result, out, plot=args.plot, replay=args.replay)
        m = rounded(metrics)  # printed to the digits the measurement supports; metrics.json keeps them all
        print(json.dumps({k: m[k] for k in PRINTED}, indent=None))
        print(f"wrote {out}/run.npz, {out}/metrics.json" + (", figures" if args.plot else "")
              + (f", {out}/replay.html" if args.replay else ""), flush=True)
        if view is not None and args.keep != 0:
            view.keep(result, timeout=args.keep)
    except SimulationDiverged as exc:
        if exc.result is not None:
            exc.result.save(out / "run.npz")
            print(f"fbmm: simulation diverged; partial result saved to {out / 'run.npz'}", file=sys.stderr)
        raise
    finally:
        if view is not None:
            view.close()
    return 0


def register(sub: Any) -> None:
    """Add ``fbmm run`` to the sub-parsers."""
    s = sub.add_parser("run", help="run one case of a scenario")
    add_scenario_arguments(s)
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--plot", action="store_true", help="write the standard figures")
    s.add_argument("--replay", action="store_true", help="write DIR/replay.html (standalone meshcat replay)")
    s.add_argument("--view", action="store_true", help="show the run live in meshcat (127.0.0.1): waits for a "
                   "browser (or Enter) before the run, then replays it until Ctrl-C")
    s.add_argument("--realtime", action="store_true", help="with --view: pace the run to real time")
    s.add_argument("--wait", type=float, metavar="S", help="with --view: wait at most S seconds for a browser "
                   "(default: until one connects or Enter is pressed; 0: start at once)")
    s.add_argument("--keep", type=float, metavar="S", help="with --view: keep the viewer replaying the run for S "
                   "seconds (default: until Ctrl-C; 0: close when the run is done)")
    s.set_defaults(func=cmd_run)
