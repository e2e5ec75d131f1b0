"""``fbmm sweep``: gain grids and Monte-Carlo samples of a scenario (:mod:`sims.scenario_sweep`), resumable.

Every run's metrics go to ``DIR/results.csv`` as it finishes; rerunning the same command skips the runs
already in the table. ``--workers N`` runs N cases at once on threads of this process, ``--scheduler ADDRESS`` on a
Dask cluster (:func:`fbmm.sweep.run_sweep`). Every name and value is checked before any run, so a typo stops the
sweep with one line and exit code 2 and no results file.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from fbmm.errors import ParameterError
from fbmm.files import output_folder
from fbmm.validation import check_integer
from sims.cli.common import add_scenario_arguments, parse_value, scenario_overrides
from sims.scenario_sweep import sweep

__all__ = ["register", "cmd_sweep", "parse_grid", "parse_vary"]


def parse_grid(items: Sequence[str] | None) -> dict[str, list[Any]]:
    """``["K_bD=40,80", ...]`` → ``{"K_bD": [40, 80]}`` (a name may appear once)."""
    out: dict[str, list[Any]] = {}
    for item in items or []:
        key, sep, values = item.partition("=")
        key = key.strip()
        vals = [v for v in values.split(",") if v.strip()]
        if not sep or not key or not vals:
            raise ParameterError("--grid", item, "PARAM=v1,v2,...")
        if key in out:
            raise ParameterError("--grid", item, f"each parameter once ({key!r} is repeated)")
        out[key] = [parse_value(v) for v in vals]
    return out


def parse_vary(items: Sequence[str] | None) -> dict[str, tuple[float, float, str]]:
    """``["wall_stiffness=100:10000:log", "mu=0:0.6"]`` → ranges for :func:`fbmm.sweep.random_samples`."""
    out: dict[str, tuple[float, float, str]] = {}
    for item in items or []:
        key, sep, spec = item.partition("=")
        key = key.strip()
        parts = spec.split(":")
        if not sep or not key or len(parts) not in (2, 3):
            raise ParameterError("--vary", item, "PARAM=lo:hi or PARAM=lo:hi:log")
        try:
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError as exc:
            raise ParameterError("--vary", item, "PARAM=lo:hi with numbers lo <= hi") from exc
        kind = parts[2] if len(parts) == 3 else "uniform"
        if kind not in ("log", "uniform") or not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ParameterError("--vary", item, "PARAM=lo:hi[:log] with finite lo <= hi (and 0 < lo for log)")
        if key in out:
            raise ParameterError("--vary", item, f"each parameter once ({key!r} is repeated)")
        out[key] = (lo, hi, kind)
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    """Handler of ``fbmm sweep``."""
    base = scenario_overrides(args)
    if args.samples is not None and not args.vary:
        raise ParameterError("--vary", None, "at least one --vary PARAM=lo:hi[:log]",
                             f"--samples {args.samples} needs the ranges to sample: at least one "
                             "--vary PARAM=lo:hi[:log] (e.g. --vary wall_stiffness=100:10000:log)")
    if args.vary and args.samples is None:
        raise ParameterError("--samples", None, "a number of samples >= 1",
                             "--vary needs --samples N, the number of random samples to draw")
    if not args.grid and not args.vary:
        raise ParameterError("--grid", None, "--grid or --samples with --vary",
                             "nothing to sweep: give --grid PARAM=v1,v2,... (repeatable) and/or --samples N with "
                             "--vary PARAM=lo:hi[:log]")
    check_integer("--workers", args.workers, 1, "an integer >= 1 (runs at once)")
    output_folder(args.out, "--out", create=False)  # before any run
    summary = sweep(args.scenario, args.out, args.vibration, args.controller, base=base,
                    grid_axes=parse_grid(args.grid), vary=parse_vary(args.vary), samples=args.samples,
                    seed=args.seed, workers=args.workers, scheduler=args.scheduler, progress=not args.quiet)
    print(summary)
    return 0


def register(sub: Any) -> None:
    """Add ``fbmm sweep`` to the sub-parsers."""
    s = sub.add_parser("sweep", help="gain grids / Monte-Carlo samples of a scenario (resumable; threads, or Dask)",
                       description="Run a grid (--grid, repeatable) and/or random samples (--samples N --vary, "
                       "repeatable) of scenario parameters; each run's metrics go to DIR/results.csv as it "
                       "finishes. Rerunning the same command skips the runs already in the table.")
    add_scenario_arguments(s)  # --set: fixed parameters; --duration: of every run
    s.add_argument("--grid", action="append", metavar="PARAM=v1,v2,...", help="grid axis; repeatable")
    s.add_argument("--samples", type=int, help="number of random samples of the --vary ranges")
    s.add_argument("--vary", action="append", metavar="PARAM=lo:hi[:log]",
                   help="random range (uniform, or log-uniform with :log); repeatable")
    s.add_argument("--seed", type=int, default=0, help="seed of the random samples (default 0)")
    s.add_argument("--out", required=True, help="sweep folder (results.csv inside)")
    s.add_argument("--workers", type=int, default=1,
                   help="1: one run at a time; N: N runs at once on threads of this process (default 1)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS instead (a sweep larger than this machine)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)
