"""The library's exceptions: one base, :class:`FbmmError`, a ``ValueError`` subclass.

Every error raised on purpose by fbmm derives from :class:`FbmmError`, so callers (and the CLI, which turns it
into a one-line message and exit code 2) can catch the library's own failures without catching bugs.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "FbmmError",
    "ModelError",
    "ParameterError",
    "SimulationError",
    "SimulationDiverged",
    "StateError",
    "ConcurrentUseError",
    "RolloutError",
    "ResultFileError",
    "ControllerError",
]


class FbmmError(ValueError):
    """Base class of every error fbmm raises on purpose."""


class ModelError(FbmmError):
    """A robot description (URDF/xacro, frame, joint) is missing or malformed."""


class ParameterError(FbmmError):
    """A parameter has a bad name or a value outside its valid range.

    Attributes:
        name: the parameter's name.
        value: the value that was given.
        valid: a human-readable description of the valid range or the valid names.
    """

    def __init__(self, name: str, value: Any, valid: str, message: str | None = None) -> None:
        self.name = name
        self.value = value
        self.valid = valid
        if message is None:
            message = f"parameter {name!r} = {value!r} is invalid; valid: {valid}"
        super().__init__(message)


class SimulationError(FbmmError):
    """A simulation could not be started or continued."""


class SimulationDiverged(SimulationError):
    """The state became non-finite, the energy blew up or a penetration exceeded its bound.

    Attributes:
        time: simulation time of the failing step [s].
        step: index of the failing step.
        coordinate: name of the offending coordinate (or element), if known.
        result: the partial :class:`fbmm.Result` up to the last good step (may be ``None``).
        partial_result: the same (the name :meth:`fbmm.Simulator.run` gives it on any exception that stops a run).
    """

    def __init__(self, message: str, *, time: float, step: int, coordinate: str | None = None,
                 result: Any = None) -> None:
        self.time = time
        self.step = step
        self.coordinate = coordinate
        self.result = result
        self.partial_result = result
        super().__init__(message)


class StateError(SimulationError):
    """A :class:`fbmm.State`'s numbers do not fit the simulator that steps it, or are not a state at all.

    Raised before anything is stepped: an array of the wrong shape or dtype (a pickle edited by hand, a write
    through ``state.core``), a non-finite ``q``/``v``/held command, a non-unit quaternion, a negative step index,
    a noise generator with all-zero words, a native controller's run state of another size. Also raised by the
    native helpers with array arguments (``Robot.static_equilibria``) for arrays whose shapes disagree.
    """


class ConcurrentUseError(SimulationError):
    """A :class:`fbmm.State` stepped by two threads at once, or a simulator stepped from a callback of its own step.

    A State is stepped by one thread at a time (copy it for another thread); one Simulator may be shared by
    threads (their steps take turns; docs/design.md, "Threads"), but a controller, force element, observer or
    progress hook must not step the simulator that is calling it.
    """


class RolloutError(SimulationError):
    """Some members of a batch (:func:`fbmm.rollout`) failed; the others finished.

    Attributes:
        errors: member index -> the exception that stopped it (a :class:`SimulationDiverged`, a callback's own
            exception, ...), each with its member's partial result as ``partial_result`` when the batch recorded.
        results: every member's :class:`fbmm.Result` in order (partial for the failed ones), or None when the batch
            did not record.
    """

    def __init__(self, errors: dict[int, BaseException], results: list[Any] | None = None) -> None:
        self.errors = dict(errors)
        self.results = results
        first = min(self.errors)
        more = f" (and {len(self.errors) - 1} more)" if len(self.errors) > 1 else ""
        super().__init__(f"{len(self.errors)} member(s) of the batch failed: members {sorted(self.errors)}; member "
                         f"{first}: {type(self.errors[first]).__name__}: {self.errors[first]}{more}")


class ResultFileError(FbmmError):
    """A saved result (or table) is missing, truncated, corrupted or of another schema version."""


class ControllerError(ParameterError, SimulationError):
    """A controller does not follow the protocol (docs/design.md §5): a missing method, or a bad command.

    Raised when a run is set up (an object without ``reset``/``__call__``) or at the controller's first call (a
    return value that is not a :class:`fbmm.Command`, a ``tau`` of the wrong length, an unknown actuator). It is
    a :class:`ParameterError` about the parameter ``controller`` (``value`` is the controller's description) and a
    :class:`SimulationError`, so code catching either keeps working.

    Attributes:
        controller: how the controller is named (its ``repr``, or its class and fields).
        problem: what is wrong (``"lacks reset(robot, measurement)"``, ``"returned list [0, 0]"``).
        expected: what the protocol expects instead.
    """

    def __init__(self, controller: str, problem: str, expected: str) -> None:
        self.controller = controller
        self.problem = problem
        self.expected = expected
        super().__init__("controller", controller, expected,
                         f"controller {controller} {problem}; expected {expected}")
