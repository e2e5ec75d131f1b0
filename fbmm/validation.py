"""Small input checks shared by every constructor; each raises :class:`~fbmm.errors.ParameterError`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fbmm.errors import ParameterError

__all__ = ["check_finite", "check_positive", "check_nonnegative", "check_range", "check_finite_vector",
           "check_unit_vector"]


def _as_float(name: str, value: Any, valid: str) -> float:
    if isinstance(value, bool):
        raise ParameterError(name, value, valid)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, valid) from None
    if not math.isfinite(x):
        raise ParameterError(name, value, valid)
    return x


def check_finite(name: str, value: Any, unit: str = "") -> float:
    """A finite real number."""
    return _as_float(name, value, f"a finite number{_u(unit)}")


def check_positive(name: str, value: Any, unit: str = "") -> float:
    """A finite number > 0."""
    valid = f"a finite number > 0{_u(unit)}"
    x = _as_float(name, value, valid)
    if not x > 0:
        raise ParameterError(name, value, valid)
    return x


def check_nonnegative(name: str, value: Any, unit: str = "") -> float:
    """A finite number >= 0."""
    valid = f"a finite number >= 0{_u(unit)}"
    x = _as_float(name, value, valid)
    if x < 0:
        raise ParameterError(name, value, valid)
    return x


def check_range(name: str, value: Any, lo: float, hi: float, unit: str = "", *, lo_open: bool = False,
                hi_open: bool = False) -> float:
    """A finite number in [lo, hi] (ends open where asked)."""
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    valid = f"a number in {lb}{lo:g}, {hi:g}{rb}{_u(unit)}"
    x = _as_float(name, value, valid)
    if x < lo or x > hi or (lo_open and x == lo) or (hi_open and x == hi):
        raise ParameterError(name, value, valid)
    return x


def check_finite_vector(name: str, value: Any, size: int | None = None, unit: str = "") -> np.ndarray:
    """A 1-D float array of finite numbers (of length ``size`` if given); returns a copy."""
    valid = f"{'a vector' if size is None else f'a vector of {size}'} finite numbers{_u(unit)}"
    try:
        arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) <= 1 else None
    except (TypeError, ValueError):
        raise ParameterError(name, value, valid) from None
    if arr is None or (size is not None and arr.shape != (size,)) or not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, valid)
    return arr


def check_unit_vector(name: str, value: Any, size: int = 3) -> np.ndarray:
    """A non-zero finite vector, returned normalised."""
    arr = check_finite_vector(name, value, size)
    n = float(np.linalg.norm(arr))
    if n < 1e-12:
        raise ParameterError(name, value, f"a non-zero vector of {size} numbers")
    return arr / n


def _u(unit: str) -> str:
    return f" [{unit}]" if unit else ""
