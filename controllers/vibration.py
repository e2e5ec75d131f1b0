"""Shared part of the active vibration controllers: the PID-like law of eqs (14)–(15).

``F = −(K_I·ÿ + K_D·ẏ + K_P·y)``: the paper calls the acceleration gain ``K_I``; it multiplies the
measured (accelerometer) acceleration, so it acts as added mass, ``K_D`` as added damping and ``K_P``
as added stiffness about the reference.

:data:`PAPER_GAINS` is the one table of the paper's gains (Case 1 AVCB, Case 2 AVEE): the controllers' defaults,
the scenario tables' rows, the modal gain studies and the gain maps all read it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fbmm.validation import check_nonnegative

__all__ = ["VibrationGains", "PaperGains", "PAPER_GAINS"]


@dataclass(frozen=True)
class VibrationGains:
    """Gains of eq. (14)/(15): ``K_I`` [kg] (on ÿ), ``K_D`` [N·s/m] (on ẏ), ``K_P`` [N/m] (on y), each >= 0."""

    K_I: float
    K_D: float
    K_P: float

    #: Units of ``(K_I, K_D, K_P)``.
    UNITS: ClassVar[tuple[str, str, str]] = ("kg", "N·s/m", "N/m")

    def __post_init__(self) -> None:
        for name in ("K_I", "K_D", "K_P"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))

    def force(self, y: np.ndarray, y_dot: np.ndarray, y_ddot: np.ndarray) -> np.ndarray:
        """``−(K_I ÿ + K_D ẏ + K_P y)`` [N]."""
        return -(self.K_I * y_ddot + self.K_D * y_dot + self.K_P * y)

    def scaled(self, factor: float) -> VibrationGains:
        """All three gains times ``factor``."""
        f = check_nonnegative("gain scale", factor)
        return VibrationGains(self.K_I * f, self.K_D * f, self.K_P * f)

    def as_tuple(self) -> tuple[float, float, float]:
        """``(K_I, K_D, K_P)``."""
        return (self.K_I, self.K_D, self.K_P)


@dataclass(frozen=True)
class PaperGains:
    """The paper's gains of one active vibration controller.

    Attributes:
        case: where the paper gives them (``"Case 1 AVCB"``).
        names: the scenario parameters that hold ``(K_I, K_D, K_P)`` (``("K_bI", "K_bD", "K_bP")``): a gain's
            name from the scenario table to the kernel (docs/design.md §5). The kernel gets the gains from the
            controller's :class:`VibrationGains` in this order; these names are written nowhere else in code.
        gains: the values.
    """

    case: str
    names: tuple[str, str, str]
    gains: VibrationGains

    def params(self, scale: float = 1.0) -> dict[str, float]:
        """``{name: value × scale}``: scenario overrides that set these gains times ``scale`` (>= 0)."""
        return dict(zip(self.names, self.gains.scaled(scale).as_tuple(), strict=True))

    def gains_of(self, params: Mapping[str, Any]) -> VibrationGains:
        """The gains that the scenario parameters ``params`` hold under :attr:`names` (``K_eD`` is the D gain)."""
        return VibrationGains(*(params[name] for name in self.names))

    def named(self, gains: VibrationGains) -> dict[str, float]:
        """``gains`` under :attr:`names`: ``{"K_eI": ..., "K_eD": ..., "K_eP": ...}``."""
        return dict(zip(self.names, gains.as_tuple(), strict=True))

    def describe(self, gains: VibrationGains) -> str:
        """``"K_eI=0.6, K_eD=7, K_eP=1"``: ``gains`` under their names, for a controller's ``repr``."""
        return ", ".join(f"{name}={value:g}" for name, value in self.named(gains).items())

    def labels(self) -> list[str]:
        """``["K_eI [kg]", "K_eD [N·s/m]", "K_eP [N/m]"]``: the names with their units."""
        return [f"{name} [{unit}]" for name, unit in zip(self.names, VibrationGains.UNITS, strict=True)]

    def text(self) -> str:
        """``"(K_I, K_D, K_P)"`` as the paper writes them, e.g. ``"(8, 80, 8)"``."""
        return "(" + ", ".join(f"{g:g}" for g in self.gains.as_tuple()) + ")"


#: The paper's gains by vibration controller: AVCB (Case 1) (K_bI, K_bD, K_bP) = (8, 80, 8) and AVEE (Case 2)
#: (K_eI, K_eD, K_eP) = (0.6, 7, 1).
PAPER_GAINS: dict[str, PaperGains] = {
    "avcb": PaperGains("Case 1 AVCB", ("K_bI", "K_bD", "K_bP"), VibrationGains(8.0, 80.0, 8.0)),
    "avee": PaperGains("Case 2 AVEE", ("K_eI", "K_eD", "K_eP"), VibrationGains(0.6, 7.0, 1.0)),
}
