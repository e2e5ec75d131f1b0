"""The input checks every part of fbmm calls; each raises :class:`~fbmm.errors.ParameterError`.

One place for what a valid number, integer, flag, choice, array or parameter table is, so that every check
rejects the same things (booleans as numbers, NaN, infinities, wrong shapes) and every message has the same
form: the parameter's name, the value given and the valid range (``parameter 'k' = 0 is invalid; valid: a
finite number > 0 [N/m]``). The callers phrase the valid range where it is their own (``valid=``); the checks
here decide.

* scalars: :func:`check_real` (the core: a finite real, optionally a predicate), :func:`check_finite`,
  :func:`check_positive`, :func:`check_nonnegative`, :func:`check_range`, :func:`check_integer`,
  :func:`check_bool`, :func:`check_choice`;
* arrays: :func:`check_array` (the core: finite floats of a shape), :func:`check_finite_vector`,
  :func:`check_unit_vector`;
* tables of named parameters (a robot's xacro arguments, a scenario's parameters): :func:`check_params`, and
  :func:`nearest`, the valid names suggested for an unknown one.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from fbmm.errors import ParameterError

__all__ = ["check_real", "check_finite", "check_positive", "check_nonnegative", "check_range", "check_integer",
           "check_bool", "check_choice", "check_array", "check_finite_vector", "check_unit_vector", "ParamKind",
           "check_params", "nearest", "PARAM_MAX", "DT_MIN", "DT_MAX", "check_dt", "check_control_period"]

FloatArray = npt.NDArray[np.float64]

#: Upper bound of every number in a parameter table (:func:`check_params`): far above any mobile manipulator
#: (a 1e9 kg mass, a 1e9 N/m spring) and far below where squares and products of parameters overflow a float.
PARAM_MAX = 1e9

#: The integration step's range [s], the one range of ``dt`` wherever it is given (a scenario's ``dt`` row,
#: :class:`fbmm.Simulator`, :func:`fbmm.simulate`): below 1 µs a run of seconds is 1e6+ steps for no accuracy a
#: 1 kHz controller can use; above 0.1 s the step is longer than every mode of a mobile base (docs/design.md §3.3
#: gives the explicit-stability limit, which a dt inside this range may still exceed: that is a warning).
DT_MIN, DT_MAX = 1e-6, 0.1

#: Arrays up to this size are quoted in an error message; larger ones are described by their shape.
_QUOTE_SIZE = 16


# --------------------------------------------------------------------------------------------------
# Scalars
# --------------------------------------------------------------------------------------------------
def check_real(name: str, value: Any, valid: str, ok: Callable[[float], bool] | None = None) -> float:
    """A finite real number (not a bool) for which ``ok`` holds, as a float.

    Args:
        name: The parameter's name (in the error).
        value: What was given.
        valid: The valid range as the error states it (``"a finite number > 0 [m]"``).
        ok: An extra condition on the number (default: none).
    """
    # a bool, a string ("1") or a complex number is refused, not converted: float() would parse or truncate it
    if isinstance(value, bool | str | bytes | complex | np.complexfloating):
        raise ParameterError(name, value, valid)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, valid) from None
    if not math.isfinite(x) or (ok is not None and not ok(x)):
        raise ParameterError(name, value, valid)
    return x


def check_finite(name: str, value: Any, unit: str = "") -> float:
    """A finite real number."""
    return check_real(name, value, f"a finite number{_u(unit)}")


def check_positive(name: str, value: Any, unit: str = "") -> float:
    """A finite number > 0."""
    return check_real(name, value, f"a finite number > 0{_u(unit)}", lambda x: x > 0)


def check_nonnegative(name: str, value: Any, unit: str = "") -> float:
    """A finite number >= 0."""
    return check_real(name, value, f"a finite number >= 0{_u(unit)}", lambda x: x >= 0)


def check_range(name: str, value: Any, lo: float, hi: float, unit: str = "", *, lo_open: bool = False,
                hi_open: bool = False) -> float:
    """A finite number in [lo, hi] (ends open where asked)."""
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    return check_real(name, value, f"a number in {lb}{lo:g}, {hi:g}{rb}{_u(unit)}",
                      lambda x: (lo < x if lo_open else lo <= x) and (x < hi if hi_open else x <= hi))


def check_dt(value: Any, name: str = "dt") -> float:
    """An integration step [s] in [:data:`DT_MIN`, :data:`DT_MAX`] (the only check of ``dt`` in fbmm)."""
    return check_real(name, value, f"a step in [{DT_MIN:g}, {DT_MAX:g}] s", lambda x: DT_MIN <= x <= DT_MAX)


def check_control_period(value: Any, dt: float, max_ratio: int) -> int:
    """A controller period [s] that is a whole multiple of ``dt``, at most ``max_ratio`` steps: its step count.

    The only check of ``control_period`` in fbmm (a scenario's row and :class:`fbmm.Simulator` both call it).
    """
    period = check_positive("control_period", value, "s")
    ratio = period / dt
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1 or ratio > max_ratio:
        raise ParameterError("control_period", value, f"a whole multiple of dt = {dt:g} s, at most {max_ratio:.0e} "
                             "steps")
    return int(round(ratio))


def check_integer(name: str, value: Any, minimum: int = 0, valid: str | None = None) -> int:
    """An integer (Python or numpy, not a bool) >= ``minimum``; ``valid`` rephrases the range in the error."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ParameterError(name, value, valid or f"an integer >= {minimum}")
    return int(value)


def check_bool(name: str, value: Any) -> bool:
    """``True`` or ``False`` (numpy booleans too; not 0/1 or strings)."""
    if not isinstance(value, bool | np.bool_):
        raise ParameterError(name, value, "true or false")
    return bool(value)


def check_choice(name: str, value: Any, choices: Sequence[Any]) -> Any:
    """One of ``choices``; the error lists them (``'rigid' or 'flexible'``)."""
    if value not in choices:
        raise ParameterError(name, value, " or ".join(repr(c) for c in choices))
    return value


# --------------------------------------------------------------------------------------------------
# Arrays
# --------------------------------------------------------------------------------------------------
def check_array(name: str, value: Any, valid: str, *, shape: Sequence[int | None] | None = None,
                nonempty: bool = False) -> FloatArray:
    """A new float array of finite numbers, of ``shape`` where given.

    Args:
        name: The parameter's name.
        value: What was given (anything ``numpy.array`` turns into floats).
        valid: The valid values as the error states them (``"a finite vector of length 3"``).
        shape: The required shape, ``None`` entries for any length on that axis (default: any shape).
        nonempty: Require at least one element.

    Raises:
        ParameterError: not numbers, the wrong shape (the error adds the shape it got) or a non-finite
            entry. Arrays of more than 16 elements are described by their shape in the error, not quoted.
    """
    try:
        if np.asarray(value).dtype.kind not in "biuf":  # complex, strings, objects: refused, not truncated or parsed
            raise TypeError
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, valid) from None
    wrong = shape is not None and (arr.ndim != len(shape) or any(n is not None and m != n
                                                                  for m, n in zip(arr.shape, shape, strict=True)))
    if wrong or (nonempty and arr.size == 0):
        shown = value if arr.size <= _QUOTE_SIZE else f"array of shape {arr.shape}"
        raise ParameterError(name, shown, f"{valid} (got shape {arr.shape})")
    if not np.isfinite(arr).all():
        raise ParameterError(name, value if arr.size <= _QUOTE_SIZE else "array with non-finite entries", valid)
    return arr


def check_finite_vector(name: str, value: Any, size: int | None = None, unit: str = "") -> FloatArray:
    """A 1-D float array of finite numbers (of length ``size`` if given; a scalar is a vector of one)."""
    valid = f"{'a vector' if size is None else f'a vector of {size}'} finite numbers{_u(unit)}"
    arr = check_array(name, value, valid)
    if arr.ndim > 1 or (size is not None and arr.size != size):
        raise ParameterError(name, value, f"{valid} (got shape {arr.shape})")
    return arr.reshape(-1)


def check_unit_vector(name: str, value: Any, size: int = 3) -> FloatArray:
    """A non-zero finite vector, returned normalised."""
    arr = check_finite_vector(name, value, size)
    n = float(np.linalg.norm(arr))
    if n < 1e-12:
        raise ParameterError(name, value, f"a non-zero vector of {size} numbers")
    return arr / n


# --------------------------------------------------------------------------------------------------
# Tables of named parameters
# --------------------------------------------------------------------------------------------------
class ParamKind(Protocol):
    """A row of a parameter table (``fbmm.robot.ParamSpec``, ``sims.scenario.ScenarioParam``).

    Its ``kind`` (``positive``, ``nonnegative``, ``finite``, ``step`` (an integration step, :func:`check_dt`),
    ``int``, ``bool`` or ``choice``), ``unit`` and
    ``default``.
    """

    @property
    def kind(self) -> str: ...  # noqa: D102

    @property
    def unit(self) -> str: ...  # noqa: D102

    @property
    def default(self) -> Any: ...  # noqa: D102


_BOUND = {"positive": ("> 0", lambda x: 0 < x <= PARAM_MAX), "nonnegative": (">= 0", lambda x: 0 <= x <= PARAM_MAX),
          "finite": ("with |x|", lambda x: abs(x) <= PARAM_MAX)}


def check_params(table: Mapping[str, ParamKind], values: Mapping[str, Any], owner: str, *,
                 listed: Iterable[str] | None = None, choices: Mapping[str, Sequence[Any]] | None = None
                 ) -> dict[str, Any]:
    """The table's defaults with ``values`` checked by name and kind and written in.

    Numbers are finite and at most :data:`PARAM_MAX` in magnitude (``positive``: > 0, ``nonnegative``: >= 0),
    ``step`` rows integration steps (:func:`check_dt`),
    ``int`` rows integers >= 0, ``bool`` rows booleans, ``choice`` rows one of ``choices[name]``.

    Args:
        table: The parameter rows by name.
        values: The parameters given.
        owner: What the table belongs to, for an unknown name (``"robot 'planar'"``, ``"scenario 'spatial'"``).
        listed: The names an unknown-name error lists, in that order (default: the table's order).
        choices: The valid values of the ``choice`` rows.

    Raises:
        ParameterError: an unknown name (the message suggests the nearest valid names, by
            :func:`difflib.get_close_matches`, and lists them all) or a bad value.
    """
    out = {k: p.default for k, p in table.items()}
    for key, value in values.items():
        if key not in table:
            names = list(table) if listed is None else list(listed)
            close = nearest(str(key), names)
            hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
            raise ParameterError(key, value, f"one of the parameters of {owner}",
                                 f"unknown parameter {key!r} for {owner}{hint}; valid: {', '.join(names)}")
        spec = table[key]
        if spec.kind == "bool":
            out[key] = check_bool(key, value)
        elif spec.kind == "step":
            out[key] = check_dt(value, key)
        elif spec.kind == "choice":
            out[key] = check_choice(key, value, (choices or {}).get(key, ()))
        elif spec.kind == "int":
            out[key] = check_integer(key, value)
        else:
            rng, ok = _BOUND[spec.kind]
            limit = f"{rng} and <= {PARAM_MAX:g}" if spec.kind != "finite" else f"{rng} <= {PARAM_MAX:g}"
            out[key] = check_real(key, value, f"a finite number {limit}{_u(spec.unit)}", ok)
    return out


def nearest(name: str, names: Iterable[str], n: int = 3) -> list[str]:
    """The valid names nearest to ``name``, best first: a match up to case, else :func:`difflib.get_close_matches`.

    Case is ignored in the comparison (``K_ed`` → ``K_eD``); at most ``n`` names, none when nothing is close.
    """
    by_lower: dict[str, str] = {}
    for candidate in names:
        by_lower.setdefault(candidate.lower(), candidate)
    if name.lower() in by_lower:
        return [by_lower[name.lower()]]
    return [by_lower[c] for c in difflib.get_close_matches(name.lower(), list(by_lower), n=n, cutoff=0.6)]


def _u(unit: str) -> str:
    return f" [{unit}]" if unit else ""
