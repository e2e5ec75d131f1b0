"""The gain studies: the base mode as the AVCB/AVEE gains scale (root loci, smallest scale, stability limit).

Every gain (K_I, K_D, K_P) of the controller is the paper's (:data:`controllers.PAPER_GAINS`) times the scale; each
scale is a fresh run to the operating point and a linearisation there (:func:`sims.modal.modes.scenario_modes`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

import fbmm
from controllers import AVCB, AVEE, PAPER_GAINS
from fbmm.analysis import LINEARISE_METHODS, Mode
from fbmm.core.state import State
from fbmm.errors import ParameterError
from fbmm.validation import check_choice, check_real
from sims.modal.modes import SETTLED_RESIDUAL, ModalAnalysis, modes_at, scenario_modes
from sims.modal.step_map import ClosedLoop
from sims.scenario import load_scenario

__all__ = ["LocusPoint", "ScaleSearch", "first_scale", "root_locus", "smallest_scale", "smallest_gain_scale",
           "stability_limit", "format_locus", "ProgressHook"]


@dataclass(frozen=True)
class LocusPoint:
    """One point of a root locus: the gain scale, the base mode there, and how the operating point was found.

    ``settled`` is True when the operating point is the end of a nonlinear run at this scale that came to rest
    (one-step drift below :data:`SETTLED_RESIDUAL`); False when that run diverged or never settled (an unstable
    closed loop has no state to run to) and the operating point is the one of the controller switched off
    (scale 0) with this scale's gains swapped in — exact up to the small change of the equilibrium with the
    K_P term.
    """

    scale: float
    mode: Mode
    settled: bool = True
    stable: bool = True

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"scale": self.scale, "settled": self.settled, "stable": self.stable, **self.mode.to_dict()}


def _scaled(vibration: str, scale: float) -> dict[str, float]:
    if vibration not in PAPER_GAINS:
        raise ParameterError("vibration", vibration, f"one of {sorted(PAPER_GAINS)} (the controllers with gains)")
    check_real("scale", scale, "a gain scale >= 0", lambda s: s >= 0)
    return PAPER_GAINS[vibration].params(scale)


class _GainStudy:
    """Modal analyses of one scenario as the AVCB/AVEE gains scale (shared fallback operating point)."""

    def __init__(self, scenario: str, vibration: str, controller: str, t_op: float | None,
                 overrides: dict[str, Any], method: str = "auto") -> None:
        _scaled(vibration, 1.0)
        check_choice("method", method, LINEARISE_METHODS)
        for key in PAPER_GAINS[vibration].names:
            if key in overrides:
                raise ParameterError(key, overrides[key], f"not set: the study scales {PAPER_GAINS[vibration].names}")
        self.load = lambda s: load_scenario(scenario, vibration, controller, **{**overrides, **_scaled(vibration, s)})
        self.load(0.0)  # validate the names before any run
        self.vibration, self.t_op, self.method = vibration, t_op, method
        self._ref: tuple[ClosedLoop, State] | None = None
        self._memo: dict[float, tuple[ModalAnalysis, bool]] = {}

    def at(self, scale: float) -> tuple[ModalAnalysis, bool]:
        """The modes at ``scale`` and whether their operating point settled (each scale computed once)."""
        if scale not in self._memo:
            self._memo[scale] = self._at(scale)
        return self._memo[scale]

    def _at(self, scale: float) -> tuple[ModalAnalysis, bool]:
        sc = self.load(scale)
        try:
            ma = scenario_modes(sc, t_op=self.t_op, method=self.method)
            if ma.residual <= SETTLED_RESIDUAL:
                return ma, True
        except fbmm.SimulationDiverged:
            pass
        # No settled state at this scale (divergence, or a limit cycle that never comes to rest).
        if self._ref is None:
            ref = self.load(0.0)
            loop = ClosedLoop.from_scenario(ref)
            start = loop.initial()
            op = loop.advance(start, ref.duration) if self.t_op is None else loop.advance(start, self.t_op, "t_op")
            self._ref = (loop, op)
        _, op = self._ref
        op = op.copy()
        gains = PAPER_GAINS[self.vibration].gains.scaled(scale)
        cls = AVCB if self.vibration == "avcb" else AVEE
        for part in getattr(op.controller, "parts", [op.controller]):
            if isinstance(part, cls):
                part.gains = gains  # the state's Python controller (reference engine, Python parts)
        loop = ClosedLoop.from_scenario(sc)  # this scale's gains (a native kernel is built from them)
        return modes_at(loop, op, sc, method=self.method), False


#: A progress hook: called with the fraction (0..1) of a study done.
ProgressHook = Callable[[float], None]


@dataclass(frozen=True)
class ScaleSearch:
    """Where a measure of the gain scale first reaches a threshold in [0, ``hi``], or that it does not.

    "Not reached" is an answer, not an error: ``scale`` is None and :attr:`best` says how close the scan came.

    Attributes:
        scale: the smallest scale with ``measure >= threshold`` (a scan, then brentq to ``xtol``), or None when no
            scanned scale up to ``hi`` reaches it.
        threshold: the threshold (e.g. the target damping ratio).
        hi: the largest scale searched.
        scanned: the ``(scale, measure)`` pairs of the scan, in order.
    """

    scale: float | None
    threshold: float
    hi: float
    scanned: tuple[tuple[float, float], ...]

    @property
    def reached(self) -> bool:
        """Whether the threshold is reached at some scale up to ``hi``."""
        return self.scale is not None

    @property
    def best(self) -> tuple[float, float]:
        """The scanned ``(scale, measure)`` with the largest measure (the smallest such scale on a tie)."""
        return max(self.scanned, key=lambda sm: (sm[1], -sm[0]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        best_scale, best_value = self.best
        return {"scale": self.scale, "reached": self.reached, "threshold": self.threshold, "hi": self.hi,
                "best_scale": best_scale, "best_value": best_value}


def first_scale(measure: Callable[[float], float], threshold: float, *, hi: float = 10.0, n_scan: int = 10,
                xtol: float = 1e-3, progress: ProgressHook | None = None) -> ScaleSearch:
    """The smallest ``s`` in [0, ``hi``] with ``measure(s) >= threshold``: a scan in ``n_scan`` steps, then brentq.

    ``scipy.optimize.brentq`` on ``measure − threshold`` between the last scanned scale below the threshold and
    the first one at or above it, so the root is the smallest one up to the scan's resolution of non-monotone
    stretches. ``progress`` gets the fraction done after each evaluation (the scan as 80 %, the refinement as the
    rest, halving what is left at each evaluation).
    """
    scanned: list[tuple[float, float]] = []
    done = [0]

    def report(fraction: float) -> None:
        if progress is not None:
            progress(min(1.0, fraction))

    def scan(s: float) -> float:
        value = float(measure(s))
        scanned.append((s, value))
        report(0.8 * len(scanned) / (n_scan + 1))
        return value

    def refine(s: float) -> float:
        done[0] += 1
        report(1.0 - 0.2 * 0.5 ** done[0])
        return float(measure(s)) - threshold

    lo = 0.0
    if scan(lo) >= threshold:
        report(1.0)
        return ScaleSearch(0.0, threshold, hi, tuple(scanned))
    for s in np.linspace(0.0, hi, n_scan + 1)[1:]:
        if scan(float(s)) >= threshold:
            root = float(optimize.brentq(refine, lo, float(s), xtol=xtol))
            report(1.0)
            return ScaleSearch(root, threshold, hi, tuple(scanned))
        lo = float(s)
    report(1.0)
    return ScaleSearch(None, threshold, hi, tuple(scanned))


def root_locus(scenario: str, vibration: str, scales: Sequence[float], *, controller: str = "smic",
               t_op: float | None = None, method: str = "auto", progress: ProgressHook | None = None,
               **overrides: Any) -> list[LocusPoint]:
    """Base-mode eigenvalue as the ``vibration`` (AVCB / AVEE) gains scale from the paper's.

    Every gain (K_I, K_D, K_P) of the controller is multiplied by the scale (0 = the controller off; 1 = the
    paper's). Each point is a fresh run to the operating point and a linearisation there (see
    :class:`LocusPoint` for scales whose closed loop diverges). ``method``: how each point is linearised
    (:func:`fbmm.analysis.linearise`); ``progress`` gets the fraction of the scales done.
    """
    study = _GainStudy(scenario, vibration, controller, t_op, overrides, method)
    out = []
    for i, s in enumerate(scales):
        ma, settled = study.at(float(s))
        out.append(LocusPoint(float(s), ma.base_mode(), settled, all(m.stable for m in ma.modes)))
        if progress is not None:
            progress((i + 1) / len(scales))
    return out


def smallest_scale(zeta: Callable[[float], float], zeta_target: float, *, hi: float = 10.0, n_scan: int = 10,
                   xtol: float = 1e-3, progress: ProgressHook | None = None) -> ScaleSearch:
    """Smallest ``s`` in [0, ``hi``] with ``zeta(s) >= zeta_target`` (:func:`first_scale`).

    Returns:
        the :class:`ScaleSearch`: ``scale`` None when the target is not reached up to ``hi`` (an answer, with the
        best damping ratio of the scan in ``best``).

    Raises:
        ParameterError: a target outside (0, 1].
    """
    if not 0.0 < zeta_target <= 1.0:
        raise ParameterError("zeta_target", zeta_target, "a damping ratio in (0, 1]")
    return first_scale(zeta, zeta_target, hi=hi, n_scan=n_scan, xtol=xtol, progress=progress)


def smallest_gain_scale(scenario: str, vibration: str, zeta_target: float, *, controller: str = "smic",
                        hi: float = 10.0, xtol: float = 1e-3, t_op: float | None = None, method: str = "auto",
                        progress: ProgressHook | None = None, **overrides: Any) -> ScaleSearch:
    """The smallest gain scale in [0, ``hi``] at which the base mode reaches damping ratio ``zeta_target``.

    :func:`smallest_scale` on the base mode's damping ratio at each scale (a fresh run and linearisation per
    evaluation): a coarse scan in steps of ``hi``/10, then brentq. ``method``: how each point is linearised
    (:func:`fbmm.analysis.linearise`).

    Returns:
        the :class:`ScaleSearch` (``scale`` None: not reached up to ``hi``; ``best``: the largest ζ scanned).

    Raises:
        ParameterError: a bad target or study (before any run).
    """
    if not 0.0 < zeta_target <= 1.0:
        raise ParameterError("zeta_target", zeta_target, "a damping ratio in (0, 1]")
    study = _GainStudy(scenario, vibration, controller, t_op, overrides, method)
    return smallest_scale(lambda s: study.at(s)[0].base_mode().damping_ratio, zeta_target, hi=hi, xtol=xtol,
                          progress=progress)


def stability_limit(scenario: str, vibration: str, *, controller: str = "smic", hi: float = 10.0,
                    xtol: float = 1e-3, t_op: float | None = None, method: str = "auto",
                    progress: ProgressHook | None = None, **overrides: Any) -> float | None:
    """The smallest gain scale in [0, ``hi``] at which the closed loop loses stability (spectral radius 1).

    :func:`first_scale` on ``max|μ| − 1`` (continuous in the gains): a scan in steps of ``hi``/10, then brentq;
    None when the loop is stable up to ``hi``. Raises ParameterError if it is unstable already at scale 0.
    ``method``: how each point is linearised (:func:`fbmm.analysis.linearise`).
    """
    study = _GainStudy(scenario, vibration, controller, t_op, overrides, method)

    def margin(s: float) -> float:
        ma = study.at(s)[0]
        return max(abs(m.multiplier) for m in ma.modes) - 1.0

    if margin(0.0) >= 0:
        raise ParameterError("scenario", scenario, "a closed loop that is stable with the controller off")
    return first_scale(margin, 0.0, hi=hi, n_scan=10, xtol=xtol, progress=progress).scale


def format_locus(points: Sequence[LocusPoint]) -> str:
    """A text table of a root locus."""
    lines = [f"{'scale':>6} {'Re(lam) 1/s':>12} {'Im(lam) rad/s':>13} {'f_n [Hz]':>9} {'zeta':>7}  label"]
    for p in points:
        m = p.mode
        lines.append(f"{p.scale:6.2f} {m.eigenvalue.real:12.3f} {m.eigenvalue.imag:13.3f} {m.frequency_hz:9.3f} "
                     f"{m.damping_ratio:7.3f}  {m.label}")
    return "\n".join(lines)
