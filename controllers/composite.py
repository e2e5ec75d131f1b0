"""Composition: one controller from several (SMIC + AVEE, SMIC + AVCB)."""

from __future__ import annotations

import numpy as np

from fbmm.controller import Command, Controller, Measurement
from fbmm.errors import ParameterError
from fbmm.robot import Robot

__all__ = ["Composite"]


class Composite:
    """Sum of controllers: torques add, active-actuator commands merge (a name may appear once).

    ``info`` keys of the parts are kept; a key two parts share is prefixed with the part's index.
    """

    def __init__(self, *parts: Controller) -> None:
        if not parts:
            raise ParameterError("parts", parts, "at least one controller")
        for p in parts:
            if not (callable(p) and hasattr(p, "reset")):
                raise ParameterError("parts", p, "objects with reset(robot, measurement) and __call__(t, m)")
        self.parts = list(parts)

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Reset every part."""
        for p in self.parts:
            p.reset(robot, measurement)

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The summed command."""
        cmds = [p(t, measurement) for p in self.parts]
        tau: np.ndarray = np.sum([c.tau for c in cmds], axis=0)
        active: dict[str, np.ndarray] = {}
        info: dict[str, np.ndarray | float] = {}
        for i, c in enumerate(cmds):
            for name, val in c.active.items():
                if name in active:
                    raise ParameterError("parts", self.parts, f"controllers commanding distinct actuators "
                                         f"({name!r} is commanded twice)")
                active[name] = val
            for key, item in c.info.items():
                info[f"{i}.{key}" if key in info else key] = item
        return Command(tau=tau, active=active, info=info)

    def __repr__(self) -> str:
        return " + ".join(repr(p) for p in self.parts)
