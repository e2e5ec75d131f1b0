"""``fbmm modes``: the closed-loop modes of a scenario (eigenvalues, damping), root loci and gain limits.

The handler raises the library's errors (:class:`fbmm.FbmmError`), which ``fbmm`` prints as one line with exit
code 2.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from fbmm.errors import ParameterError
from fbmm.files import output_file
from sims.cli.common import Progress, add_scenario_arguments, scenario_overrides
from sims.modal import (
    ScaleSearch,
    analyse,
    format_locus,
    plot_root_locus,
    root_locus,
    smallest_gain_scale,
    stability_limit,
)

__all__ = ["register", "cmd_modes", "parse_scales", "zeta_text"]

_GAIN_STUDIES = ("avcb", "avee")


def parse_scales(text: str) -> list[float]:
    """``"0,0.5,1"`` or ``"lo:hi:n"`` (n evenly spaced points) → gain scales."""
    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            scales = [float(x) for x in np.linspace(float(lo), float(hi), int(n))]
        else:
            scales = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise ParameterError("--locus", text, "comma-separated scales or lo:hi:n") from exc
    if not scales or any(not s >= 0 for s in scales):
        raise ParameterError("--locus", text, "gain scales >= 0")
    return scales


def _gain_study(vibration: str, option: str) -> None:
    if vibration not in _GAIN_STUDIES:
        raise ParameterError("--vibration", vibration, f"avcb or avee for {option}")


def zeta_text(vibration: str, search: ScaleSearch) -> str:
    """The answer of a ``--zeta-target`` search in words, reached or not."""
    best_scale, best_zeta = search.best
    if search.reached:
        return (f"smallest {vibration} gain scale reaching zeta = {search.threshold:g}: {search.scale:.4f} x paper")
    return (f"zeta = {search.threshold:g} is not reached up to {vibration} gain scale {search.hi:g} x paper "
            f"(best zeta = {best_zeta:.3f} at {best_scale:g} x paper)")


def cmd_modes(args: argparse.Namespace) -> int:
    """Handler of ``fbmm modes``: mode table, and optionally root locus / plot / smallest gain scale.

    Every study asked for is computed and printed; a damping ratio that no scale up to 10x reaches is an answer
    (printed, exit 0), not an error.
    """
    overrides = scenario_overrides(args)
    studies = [name for name, asked in (("--locus/--plot", args.locus is not None or args.plot is not None),
                                        ("--zeta-target", args.zeta_target is not None),
                                        ("--stability-limit", args.stability_limit)) if asked]
    for option in studies:  # every option checked before any run
        _gain_study(args.vibration, option)
    if args.zeta_target is not None and not 0.0 < args.zeta_target <= 1.0:
        raise ParameterError("--zeta-target", args.zeta_target, "a damping ratio in (0, 1]")
    if args.plot:
        output_file(args.plot, "--plot", create=False)  # before the analysis
    scales = parse_scales(args.locus or "0:10:11") if "--locus/--plot" in studies else []
    label = f"modes {args.scenario}/{args.vibration}"
    progress = Progress(label)
    out: dict[str, Any] = {}
    ma = analyse(args.scenario, args.vibration, args.controller, t_op=args.t_op, method=args.linearise, **overrides)
    bm = ma.base_mode()
    out["modes"] = [m.to_dict() for m in ma.modes if args.max_frequency is None or m.frequency_hz <= args.max_frequency]
    out["base_mode"] = bm.to_dict()
    out["residual"] = ma.residual
    if not args.json:
        print(ma.table(args.max_frequency))
        print(f"base mode: f_n = {bm.frequency_hz:.3f} Hz, ringing {bm.damped_frequency_hz:.3f} Hz, "
              f"zeta = {bm.damping_ratio:.3f}, decay rate {bm.decay_rate:.3f} 1/s "
              f"(operating point drift {ma.residual:.2e})", flush=True)
    if scales:
        pts = root_locus(args.scenario, args.vibration, scales, controller=args.controller, t_op=args.t_op,
                         method=args.linearise, progress=lambda f: progress(f"{label}: root locus", f), **overrides)
        out["root_locus"] = [p.to_dict() for p in pts]
        if not args.json:
            print(f"\nbase-mode root locus, {args.vibration} gains x scale (x paper):")
            print(format_locus(pts), flush=True)
        if args.plot:
            path = plot_root_locus(pts, args.plot, title=f"{args.scenario}: base mode vs {args.vibration} gain scale")
            out["plot"] = str(path)
            if not args.json:
                print(f"wrote {path}", flush=True)
    if args.zeta_target is not None:
        search = smallest_gain_scale(args.scenario, args.vibration, args.zeta_target, controller=args.controller,
                                     t_op=args.t_op, method=args.linearise,
                                     progress=lambda f: progress(f"{label}: zeta target", f), **overrides)
        out["smallest_gain_scale"] = {"zeta_target": args.zeta_target, **search.to_dict()}
        if not args.json:
            print(zeta_text(args.vibration, search), flush=True)
    if args.stability_limit:
        lim = stability_limit(args.scenario, args.vibration, controller=args.controller, t_op=args.t_op,
                              method=args.linearise, progress=lambda f: progress(f"{label}: stability limit", f),
                              **overrides)
        out["stability_limit"] = lim
        if not args.json:
            print(f"closed loop stable for {args.vibration} gain scales up to "
                  + (f"{lim:.4f} x paper" if lim is not None else "10 x paper (no limit found)"), flush=True)
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


def register(sub: Any) -> None:
    """Add ``fbmm modes`` to the sub-parsers."""
    s = sub.add_parser("modes", help="closed-loop modes (eigenvalues, damping) of a scenario in contact",
                       description="Linearise the closed loop (simulator + controller + sensors) about the "
                       "state reached at --t-op (default: the end of the scenario) and print its modes.")
    add_scenario_arguments(s)  # --duration: the default operating time
    s.add_argument("--t-op", type=float, help="time of the operating point [s] (default: the duration)")
    s.add_argument("--max-frequency", type=float, default=100.0, help="hide modes above this [Hz] (default 100)")
    s.add_argument("--locus", metavar="SCALES", help="root locus over gain scales: 0,0.5,1 or lo:hi:n")
    s.add_argument("--plot", metavar="PATH", help="plot the root locus (default scales 0:10:11) to a PNG")
    s.add_argument("--zeta-target", type=float, help="smallest gain scale whose base mode reaches this zeta")
    s.add_argument("--stability-limit", action="store_true",
                   help="smallest gain scale (up to 10x) at which the closed loop goes unstable")
    s.add_argument("--linearise", choices=("exact", "fd"), default="exact",
                   help="exact: the one-step map's Jacobian from Pinocchio's analytical derivatives, the controller "
                   "by central differences of its own outputs (default); fd: central differences of the whole map")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_modes)
