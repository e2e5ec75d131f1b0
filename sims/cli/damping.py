"""``fbmm compare-damping``: SMIC alone, with AVCB, AVEE and arm damping, side by side (:mod:`sims.damping`).

With ``--tune N`` every controller's gains are first chosen by the same procedure (:func:`sims.damping.tune`: the
best of ``N`` log-uniform samples on the same objective, seed and budget); the study then shows the scenario
defaults (the paper's AVCB and AVEE gains) and the tuned gains as separate columns (``<case> tuned``).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from fbmm.errors import ParameterError
from fbmm.files import output_folder
from fbmm.validation import check_integer
from sims.cli.common import Progress, parse_set
from sims.damping import (
    CASES,
    PLANNER_CASES,
    SCENARIOS,
    compare_damping,
    cutoff_study,
    format_table,
    merge,
    tune,
    write_study,
)
from sims.scenario import scenario_names

__all__ = ["register", "cmd_compare_damping"]


def _cases(text: str) -> list[str]:
    cases = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES + PLANNER_CASES]
    if not cases or bad:
        raise ParameterError("--cases", text, f"a comma-separated list of {list(CASES + PLANNER_CASES)}")
    return cases


def _cutoffs(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or any(not v > 0 for v in values):
        raise ParameterError("--cutoffs", text, "comma-separated cut-off frequencies > 0 [Hz]")
    return values


def cmd_compare_damping(args: argparse.Namespace) -> int:
    """Handler of ``fbmm compare-damping``."""
    scenarios = args.scenarios or list(SCENARIOS)
    unknown = [s for s in scenarios if s not in scenario_names()]
    if unknown:
        raise ParameterError("SCENARIO", unknown, f"names among {scenario_names()}")
    cases = _cases(args.cases)
    if args.tune < 0:
        raise ParameterError("--tune", args.tune, "an integer >= 0 (evaluations per controller; 0: no tuning)")
    check_integer("--workers", args.workers, 1, "an integer >= 1 (tuning runs at once)")  # before the study's runs
    overrides: dict[str, Any] = parse_set(args.set)
    if args.duration is not None:
        overrides["duration"] = args.duration
    out = output_folder(args.out, "--out", create=False)  # before the study's runs
    progress = Progress("compare-damping")
    study = compare_damping(scenarios, cases, progress=progress, **overrides)
    tuning: dict[str, dict[str, Any]] = {}
    if args.tune:
        gains: dict[str, dict[str, dict[str, Any]]] = {}
        for name in scenarios:
            for case in study.metrics[name]:
                if case == "none":
                    continue
                res = tune(name, case, args.tune, out / "tune", seed=args.seed, workers=args.workers,
                           progress=True, **overrides)
                tuning.setdefault(name, {})[case] = res
                if res["gains"]:
                    gains.setdefault(name, {})[case] = res["gains"]
        tuned_cases = sorted({c for g in gains.values() for c in g}, key=cases.index)
        if tuned_cases:
            tuned = compare_damping(scenarios, tuned_cases, gains=gains, progress=progress, **overrides)
            study = merge(study, tuned, suffix=" tuned", only=gains)
    study.settings["tuning"] = {"budget": args.tune, "seed": args.seed, "results": tuning}
    if args.cutoffs:
        name = "spatial" if "spatial" in scenarios else scenarios[0]
        arm_gains = tuning.get(name, {}).get("arm+epc", {}).get("gains") or {}
        rows = cutoff_study(name, _cutoffs(args.cutoffs), gains=arm_gains, **overrides)
        study.settings["cutoff_study"] = {"scenario": name, "gains": arm_gains, "rows": rows}
    paths = write_study(study, out)
    if args.json:
        print(json.dumps(study.to_dict(), indent=2, default=str))
    else:
        for name in study.metrics:
            print(f"## {name}\n\n{format_table(study, name)}\n")
        print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def register(subparsers: Any) -> None:
    """Add ``compare-damping`` to the ``fbmm`` sub-parsers."""
    s = subparsers.add_parser(
        "compare-damping", help="SMIC alone, with AVCB, AVEE and arm damping: base vibration, tracking, effort",
        description="Run SMIC alone, SMIC/AVCB, SMIC/AVEE, SMIC/arm damping (and arm damping with end-point "
        "correction where SMIC uses slow feedback) on each scenario; measure the base vibration about the "
        "quasi-static equilibrium, the tracking in the world and the effort; write DIR/damping.json, damping.md and "
        "a base-vibration figure per scenario.")
    s.add_argument("scenarios", nargs="*", help="scenarios (default: planar spatial ur5-wall)")
    s.add_argument("--cases", default="none,avcb,avee,arm,arm+epc",
                   help="comma-separated cases; also mpc and planned (issue 30, extra ocp; not by default)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="a scenario parameter for every run")
    s.add_argument("--duration", type=float, help="simulated time of every run [s]")
    s.add_argument("--tune", type=int, default=0, metavar="N",
                   help="choose every controller's gains from N samples first (0: the scenario defaults only)")
    s.add_argument("--seed", type=int, default=0, help="seed of the tuning samples")
    s.add_argument("--workers", type=int, default=1, help="tuning runs at once (threads of this process)")
    s.add_argument("--cutoffs", metavar="HZ,...", help="also run arm+epc at these end-point correction cut-offs "
                   "(on spatial, with its tuned arm gains when --tune is given)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--json", action="store_true", help="print the study as one JSON object")
    s.set_defaults(func=cmd_compare_damping)
