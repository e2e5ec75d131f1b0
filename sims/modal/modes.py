"""The modes of a scenario's closed loop about an operating point: :func:`analyse` and :class:`ModalAnalysis`.

The scenario is run to the operating time, its one-step map (:class:`sims.modal.step_map.ClosedLoopStepMap`)
linearised there (:func:`fbmm.analysis.linearise`: by default the map's exact Jacobian,
:meth:`~sims.modal.step_map.ClosedLoopStepMap.jacobian`; ``method="fd"`` central differences of the whole map)
and the eigenvalues turned into modes (:func:`fbmm.analysis.modes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fbmm.analysis import Mode, find_mode, format_modes, linearise, modes
from fbmm.core.state import State
from sims.modal.step_map import ClosedLoop, ClosedLoopStepMap
from sims.scenario import load_scenario

__all__ = ["ModalAnalysis", "analyse", "scenario_modes", "modes_at", "base_mode", "SETTLED_RESIDUAL"]

#: Largest one-step drift ``|Φ(x0) − x0|_∞`` (vehicle travel excluded) of an operating point taken as settled.
SETTLED_RESIDUAL = 1e-4


@dataclass
class ModalAnalysis:
    """Modes of a scenario's closed loop about its operating point.

    Attributes:
        modes: The modes (:func:`fbmm.analysis.modes`).
        a_d: The linearised map.
        step_map: The map.
        t_op: Time of the operating point [s].
        scenario: The scenario.
        residual: ``|Φ(x0) − x0|_∞`` of the
            state components that settle (all but vehicle travel), a measure of how close x0 is to rest.
    """

    modes: list[Mode]
    a_d: np.ndarray
    step_map: ClosedLoopStepMap
    t_op: float
    scenario: Any
    residual: float

    @property
    def trajectory_acceleration(self) -> float:
        """Norm of the desired EE acceleration at ``t_op`` [m/s²]: 0 at an equilibrium or a steady travel."""
        traj = getattr(self.scenario, "trajectory", None)
        if traj is None:
            return 0.0
        return float(np.linalg.norm(traj(self.t_op)[2]))

    def base_mode(self) -> Mode:
        """The mode with the largest base-heave participation (see :func:`base_mode`)."""
        return base_mode(self.modes)

    def table(self, max_frequency_hz: float | None = 100.0) -> str:
        """The mode table (modes above ``max_frequency_hz`` hidden)."""
        sc = self.scenario
        title = (f"closed-loop modes of {sc.name}/{sc.vibration} ({sc.controller_kind}) about t = {self.t_op:g} s, "
                 f"control period {self.step_map.dt:g} s, {len(self.a_d)} states")
        text = format_modes(self.modes, max_frequency_hz=max_frequency_hz, title=title)
        if self.residual > SETTLED_RESIDUAL:
            text += (f"\nnote: the operating point is not at rest (one-step drift {self.residual:.3g}): the run did "
                     "not settle (an unstable loop in a limit cycle?); the modes are those of a point on its orbit")
        if self.trajectory_acceleration > 1e-9:
            text += (f"\nnote: the desired trajectory accelerates at t = {self.t_op:g} s "
                     f"({self.trajectory_acceleration:.3g} m/s²): these are the modes of the frozen-time map, not of "
                     "an equilibrium (pick a --t-op where the trajectory is at rest or travels steadily)")
        return text


def base_mode(mode_list: Sequence[Mode]) -> Mode:
    """The base mode: the mode (below 100 Hz) with the largest base-heave participation."""
    return find_mode(mode_list, "base heave", max_frequency_hz=100.0)


def scenario_modes(scenario: Any, *, t_op: float | None = None, eps: float = 1e-6,
                   method: str = "auto") -> ModalAnalysis:
    """Run ``scenario`` to ``t_op`` (default: its duration) and linearise its closed loop there.

    ``eps`` and ``method`` are those of :func:`fbmm.analysis.linearise` (``"auto"``: the exact Jacobian).
    """
    loop = ClosedLoop.from_scenario(scenario)
    state = (loop.advance(loop.initial(), scenario.duration) if t_op is None
             else loop.advance(loop.initial(), float(t_op), "t_op"))
    return modes_at(loop, state, scenario, eps=eps, method=method)


def modes_at(loop: ClosedLoop, op: State, scenario: Any, *, eps: float = 1e-6, method: str = "auto") -> ModalAnalysis:
    """Linearise ``loop`` about the state ``op`` (``scenario`` only labels the result).

    ``eps`` and ``method`` are those of :func:`fbmm.analysis.linearise`.
    """
    smap = ClosedLoopStepMap(loop, op)
    x0 = smap.state()
    a_d = linearise(smap, x0, eps, method=method)
    drift = smap.step(x0) - x0
    travel = [i for i, g in enumerate(smap.groups) if g == "vehicle" and smap.names[i].startswith("dq:")]
    settle = np.delete(drift, travel)
    return ModalAnalysis(modes(a_d, smap.dt, smap.names, smap.groups), a_d, smap, op.t, scenario,
                         float(np.max(np.abs(settle))))


def analyse(name: str, vibration: str = "none", controller: str = "smic", *, t_op: float | None = None,
            eps: float = 1e-6, method: str = "auto", **overrides: Any) -> ModalAnalysis:
    """:func:`scenario_modes` of ``load_scenario(name, vibration, controller, **overrides)``."""
    return scenario_modes(load_scenario(name, vibration, controller, **overrides), t_op=t_op, eps=eps, method=method)
