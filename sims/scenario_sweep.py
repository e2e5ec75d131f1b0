"""Sweeps of scenarios: a case is a dict of scenario parameters, run by the sweep engine (:mod:`fbmm.sweep`).

A case is a dict: ``scenario``, ``vibration``, ``controller`` and scenario parameters (the table of
``sims.scenario.SCENARIO_PARAMS``). :func:`run_case` — the picklable, thread-safe function the engine runs, on
threads of this process or on Dask workers — builds the scenario with ``load_scenario`` and returns
:func:`case_metrics`: ``Result.metrics()`` without the ``gains`` block (which is in the parameters already) and
with each active-control window as two columns (``active_window_contact_start_s``/``active_window_contact_end_s``,
the same for ``_whole_run``).

Every parameter name, and every value on its own, is checked against the scenario's table *before* any run
(:func:`validate`), so a typo stops the sweep with one error and no results file. Values are coerced to the kind
of their table entry (numbers to float, ``int`` to int), so ``K_bD=80`` and ``K_bD=80.0`` are the same case with
the same run id. ``fbmm sweep`` (:mod:`sims.cli.sweep`) and the studies (:mod:`sims.studies`) are built on it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fbmm.errors import ParameterError
from fbmm.result import Result
from fbmm.sweep import SweepSummary, grid, random_samples, run_sweep
from sims.scenario import SCENARIO_PARAMS, load_scenario, resolve_names, run

__all__ = ["CONTEXT", "run_case", "case_metrics", "validate", "build_cases", "sweep"]

#: The keys of a case that choose the scenario and its controllers (the rest are scenario parameters).
CONTEXT = ("scenario", "vibration", "controller")

_NUMERIC = ("positive", "nonnegative", "finite")


def run_case(params: Mapping[str, Any]) -> dict[str, Any]:
    """Run one case (see the module docstring) and return its metrics."""
    p = dict(params)
    name = p.pop("scenario")
    vibration = p.pop("vibration", "none")
    controller = p.pop("controller", "smic")
    return case_metrics(run(load_scenario(name, vibration, controller, **p), record_every=1))


def case_metrics(result: Result) -> dict[str, Any]:
    """``result.metrics()`` as a table row: no ``gains``, each ``active_window_*_s`` as start and end columns."""
    metrics = dict(result.metrics())
    metrics.pop("gains", None)
    # Fixed columns whether or not the actuator acted (the table's schema should not depend on the run).
    for key in [k for k in metrics if k.startswith("active_window_")]:
        window = metrics.pop(key)
        stem = key.removesuffix("_s")
        metrics[f"{stem}_start_s"], metrics[f"{stem}_end_s"] = window if window else (None, None)
    return metrics


def _coerce(scenario: str, key: str, value: Any) -> Any:
    spec = SCENARIO_PARAMS[scenario].get(key)
    if spec is None:
        return value
    if spec.kind in _NUMERIC and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value


def _resolved(scenario: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` keyed by the scenario's names, the context keys (``vibration``, ...) left as they are."""
    if scenario not in SCENARIO_PARAMS:
        load_scenario(scenario)  # the library's message, with the names
    context = {k: v for k, v in values.items() if k in CONTEXT}
    return {**resolve_names(scenario, {k: v for k, v in values.items() if k not in CONTEXT}), **context}


def validate(scenario: str, vibration: str, controller: str, base: Mapping[str, Any],
             grid_axes: Mapping[str, Sequence[Any]], vary: Mapping[str, tuple[float, float, str]]) -> None:
    """Check every parameter name against the scenario's table and every value on its own (no run).

    Raises:
        ParameterError: an unknown scenario, vibration, controller or parameter name, or a bad value.
    """
    load_scenario(scenario, vibration, controller, **base)  # names of the scenario, vibration, controller, base
    clash = set(grid_axes) & set(vary)
    if clash:
        raise ParameterError("--vary", sorted(clash), "parameters not also in --grid")
    table = SCENARIO_PARAMS[scenario]
    for key in [*grid_axes, *vary]:
        if key in CONTEXT:
            raise ParameterError(key, None, "a scenario parameter (vary the vibration with --vibration)")
        if key not in table:
            load_scenario(scenario, vibration, controller, **{key: 0.0})  # the library's message, with the names
    for key, values in grid_axes.items():
        for val in values:
            load_scenario(scenario, vibration, controller, **{**base, key: _coerce(scenario, key, val)})
    for key, (lo, hi, _) in vary.items():
        if table[key].kind not in _NUMERIC:
            raise ParameterError(key, f"{lo}:{hi}", "a numeric parameter to vary in a range")
        for val in (lo, hi):
            load_scenario(scenario, vibration, controller, **{**base, key: val})


def build_cases(scenario: str, vibration: str = "none", controller: str = "smic", *,
                base: Mapping[str, Any] | None = None, grid_axes: Mapping[str, Sequence[Any]] | None = None,
                vary: Mapping[str, tuple[float, float, str]] | None = None, samples: int | None = None,
                seed: int = 0) -> list[dict[str, Any]]:
    """Validated cases: the grid (× ``samples`` random draws of the ``vary`` ranges, when given).

    Parameter names are the scenario's (a robot's own name, ``k``, becomes ``robot_k``: :func:`resolve_names`), so a
    column of ``results.csv`` has one name. A grid axis or range of a parameter that acts in no part of the case
    (an AVEE gain in a sweep without ``vibration="avee"``) is an error before any run: it would run identical cases.
    """
    base = {k: _coerce(scenario, k, v) for k, v in _resolved(scenario, base or {}).items()}
    grid_axes = {k: [_coerce(scenario, k, v) for v in vals] for k, vals in _resolved(scenario, grid_axes or {}).items()}
    vary = _resolved(scenario, vary or {})
    if vary and not samples:
        raise ParameterError("--samples", samples, "a number of samples >= 1 with --vary")
    if samples and not vary:
        raise ParameterError("--vary", None, "at least one PARAM=lo:hi with --samples")
    validate(scenario, vibration, controller, base, grid_axes, vary)
    context = {"scenario": scenario, "vibration": vibration, "controller": controller, **base}
    cases = grid(grid_axes, context)
    if vary:
        draws = random_samples(vary, int(samples or 0), seed)
        cases = [{**c, **d} for c in cases for d in draws]
    return cases


def sweep(scenario: str, out: str | Path, vibration: str = "none", controller: str = "smic", *,
          base: Mapping[str, Any] | None = None, grid_axes: Mapping[str, Sequence[Any]] | None = None,
          vary: Mapping[str, tuple[float, float, str]] | None = None, samples: int | None = None, seed: int = 0,
          workers: int = 1, scheduler: str | None = None, progress: bool = True) -> SweepSummary:
    """Build, validate and run a scenario sweep into ``out/results.csv`` (resumable).

    ``workers`` cases at once on threads of this process, or on the Dask scheduler at ``scheduler``
    (:func:`fbmm.sweep.run_sweep`).
    """
    cases = build_cases(scenario, vibration, controller, base=base, grid_axes=grid_axes, vary=vary, samples=samples,
                        seed=seed)
    return run_sweep(run_case, cases, out, workers=workers, scheduler=scheduler, progress=progress,
                     label=f"{scenario}/{vibration}")
