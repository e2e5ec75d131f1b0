"""``fbmm identify``: fit a flexible base's parameters to a recording (issue 31, docs/design.md §12).

``fbmm identify RECORDING --robot NAME --fit K1,K2,... --out DIR`` fits and writes ``fit.json``, ``table.txt``,
``fit.png`` (measured vs fitted channels) and ``modes.txt`` (the fitted model's closed-loop modes);
``--template DIR`` writes an empty recording with its columns and units; ``--experiment DIR`` writes the
excitation experiment (the motion for hardware, a synthetic recording of it, and which parameters it
determines). The handler raises the library's errors, which ``fbmm`` prints as one line with exit code 2; a fit
stopped by Ctrl-C writes its best estimate first.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from fbmm import identify as ident
from fbmm.errors import ParameterError
from fbmm.files import output_folder
from fbmm.robot import load_robot
from sims import identify as experiment
from sims.cli.common import parse_value

__all__ = ["register", "cmd_identify", "parse_list", "parse_start"]


def parse_list(text: str | None, option: str) -> list[str]:
    """``"a,b,c"`` → ``["a", "b", "c"]`` (a named error for an empty list)."""
    items = [x.strip() for x in (text or "").split(",") if x.strip()]
    if not items:
        raise ParameterError(option, text, "a comma-separated list of names")
    return items


def parse_start(items: list[str] | None) -> dict[str, float]:
    """``["K1=500", "mu=0.2"]`` → start values."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        parsed = parse_value(value) if sep else None
        if not sep or isinstance(parsed, bool) or not isinstance(parsed, int | float):
            raise ParameterError("--start", item, "NAME=NUMBER")
        out[name.strip()] = float(parsed)
    return out


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def cmd_identify(args: argparse.Namespace) -> int:
    """Handler of ``fbmm identify``."""
    if args.template is not None:
        if not args.robot:
            raise ParameterError("--robot", None, "a robot name with --template")
        folder = output_folder(args.template, "--template")
        robot = load_robot(args.robot)
        paths = ident.write_template(folder, robot)
        print("\n".join(f"wrote {p}" for p in paths))
        return 0
    if args.experiment is not None:
        folder = output_folder(args.experiment, "--experiment")
        scenario = experiment.excitation(args.robot or "spatial")
        rec, result = experiment.synthetic_recording(scenario, noise=args.noise, seed=args.seed)
        motion = experiment.write_motion(scenario, result, folder / "motion.csv")
        saved = ident.save_recording(rec, folder / "recording.csv", scenario.robot)
        names = parse_list(args.fit, "--fit") if args.fit else experiment.FIT_DEFAULTS[scenario.name]
        _say(f"experiment design: statistics of a fit of {', '.join(names)} at the truth")
        design = experiment.design(scenario, names, noise=args.noise or 0.01, segment=args.segment)
        (folder / "design.txt").write_text(design.table() + "\n")
        print(design.table())
        print(f"wrote {motion}, {saved} (+ .json), {folder / 'design.txt'}")
        return 0
    if args.recording is None:
        raise ParameterError("RECORDING", None, "a recording (.csv or .npz), or --template / --experiment")
    if not args.fit:
        raise ParameterError("--fit", None, "the parameters to fit, e.g. --fit K1,K2,c_t")
    if args.out is None:
        raise ParameterError("--out", None, "an output folder")
    out = output_folder(args.out, "--out")
    rec = ident.load_recording(args.recording, robot=args.robot)
    held_out = None if args.held_out is None else ident.load_recording(args.held_out, robot=args.robot)
    channels = parse_list(args.channels, "--channels") if args.channels else list(ident.CHANNELS)
    fit = ident.identify(rec, parse_list(args.fit, "--fit"), start=parse_start(args.start), channels=channels,
                         segment=args.segment, max_nfev=args.max_nfev, covariance=args.covariance,
                         threads=args.threads, progress=None if args.quiet else _say)
    report: dict[str, Any] = experiment.write_report(fit, rec, out, rec.robot, figure=not args.no_figure,
                                                      modes=not args.no_modes)
    print(fit.table())
    print(f"{'converged' if fit.converged else 'NOT converged'}: {fit.message}; {fit.steps} simulated steps, "
          f"{fit.wall:.1f} s; {fit.verdict()}")
    if "modes_table" in report:
        print(report["modes_table"])
    if held_out is not None:
        val = ident.validate(held_out, fit, channels=channels, segment=args.segment, threads=args.threads,
                             progress=None if args.quiet else _say)
        print("held-out recording, prediction error over noise: "
              + ", ".join(f"{c} {r:.3g}" for c, r in val.error_over_noise.items()))
        (out / "validation.json").write_text(json.dumps({"recording": str(args.held_out),
                                                         "error_over_noise": val.error_over_noise,
                                                         "segments": val.segments, "steps": val.steps}, indent=2))
    print(f"wrote {out / 'fit.json'}")
    return 0 if fit.converged and fit.fits_noise else 1


def register(sub: Any) -> None:
    """Add ``fbmm identify`` to the sub-parsers."""
    s = sub.add_parser("identify", help="fit a flexible base's parameters to a recording of the robot's sensors",
                       description="Fit model parameters (tyre K1, K2, c_t; suspension k, c; a surface's "
                       "stiffness, damping, mu; the EE payload [kg]) to what the robot's encoders, base IMU and "
                       "force sensor recorded, by least squares on the model's response to the recorded commands.")
    s.add_argument("recording", nargs="?", help="a .csv recording (fbmm identify --template) or an fbmm .npz result")
    s.add_argument("--robot", help="robot name (default: the recording's)")
    s.add_argument("--fit", help="parameters to fit, comma-separated (e.g. K1,K2,c_t,wall_stiffness,mu)")
    s.add_argument("--channels", help=f"measured channels to fit (default: {','.join(ident.CHANNELS)})")
    s.add_argument("--start", action="append", metavar="NAME=VALUE", help="start value of a parameter (repeatable)")
    s.add_argument("--segment", type=float, default=0.5, help="segment length [s] (default 0.5)")
    s.add_argument("--max-nfev", type=int, default=60, help="most evaluations per stage (default 60)")
    s.add_argument("--threads", type=int, help="threads for the segments' simulations (default: the cores; the "
                   "same result on any count)")
    s.add_argument("--covariance", choices=ident.COVARIANCES, default="hac",
                   help="error model of the standard errors (default hac: Newey-West; iid)")
    s.add_argument("--held-out", metavar="RECORDING", help="another recording the fitted model predicts "
                   "(start states fitted, parameters held): its error over the noise per channel")
    s.add_argument("--out", help="output folder")
    s.add_argument("--template", metavar="DIR", help="write an empty recording (columns, units) for --robot")
    s.add_argument("--experiment", metavar="DIR", help="write the excitation experiment of --robot: motion.csv, "
                   "a synthetic recording and the parameters it determines")
    s.add_argument("--noise", type=float, default=0.01, help="--experiment: noise, fraction of each channel's RMS")
    s.add_argument("--seed", type=int, default=0, help="--experiment: noise seed")
    s.add_argument("--no-figure", action="store_true", help="skip fit.png")
    s.add_argument("--no-modes", action="store_true", help="skip the fitted model's modes")
    s.add_argument("--quiet", action="store_true", help="no progress lines")
    s.set_defaults(func=cmd_identify)
