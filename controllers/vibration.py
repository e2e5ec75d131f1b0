"""Shared part of the active vibration controllers: the PID-like law of eqs (14)–(15).

``F = −(K_I·ÿ + K_D·ẏ + K_P·y)``: the paper calls the acceleration gain ``K_I``; it multiplies the
measured (accelerometer) acceleration, so it acts as added mass, ``K_D`` as added damping and ``K_P``
as added stiffness about the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbmm.validation import check_nonnegative

__all__ = ["VibrationGains"]


@dataclass(frozen=True)
class VibrationGains:
    """Gains of eq. (14)/(15): ``K_I`` [kg] (on ÿ), ``K_D`` [N·s/m] (on ẏ), ``K_P`` [N/m] (on y), each >= 0."""

    K_I: float
    K_D: float
    K_P: float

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
