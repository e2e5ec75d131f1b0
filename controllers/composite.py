"""Composition: one controller from several (SMIC + AVEE, SMIC + AVCB)."""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.kernels import composite_kernel
from fbmm.controller import Command, Controller, Measurement
from fbmm.errors import ParameterError
from fbmm.forces import Actuator, PlaneContact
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

    def actuators(self, robot: Robot, surfaces: list[PlaneContact]) -> list[Actuator]:
        """The actuators the parts declare (:class:`fbmm.controller.ActuatedController`), each name once."""
        out: dict[str, Actuator] = {}
        for p in self.parts:
            declared = getattr(p, "actuators", None)
            for act in (declared(robot, surfaces) if callable(declared) else []):
                out.setdefault(act.name, act)
        return list(out.values())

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

    def _prefix(self, i: int) -> str:
        return f"{type(self.parts[i]).__name__}[{i}]."

    def state(self) -> dict[str, np.ndarray]:
        """The parts' continuous states, keys prefixed ``<Class>[<index>].``."""
        out: dict[str, np.ndarray] = {}
        for i, p in enumerate(self.parts):
            getter = getattr(p, "state", None)
            if callable(getter):
                out.update({self._prefix(i) + k: v for k, v in getter().items()})
        return out

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Overwrite the parts' states (keys as :meth:`state` gives them)."""
        known: set[str] = set()
        for i, p in enumerate(self.parts):
            prefix = self._prefix(i)
            mine = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            known.update(prefix + k for k in mine)
            setter = getattr(p, "set_state", None)
            if callable(setter):
                setter(mine)
            elif mine:
                raise ParameterError("state", sorted(mine), f"no states for part {i} ({type(p).__name__})")
        unknown = set(state) - known
        if unknown:
            raise ParameterError("state", sorted(unknown), f"keys of {sorted(self.state())}")

    def native_kernel(self, spec: Any) -> Any:
        """One native kernel for the parts that have one, the others called back in Python (or None)."""
        return composite_kernel(self.parts, spec, prefixed=True)

    def __repr__(self) -> str:
        return " + ".join(repr(p) for p in self.parts)
