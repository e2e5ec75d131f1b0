"""A Maxwell element: a spring in series with a damper between two points of the robot (or a point and the world).

The worked example of a force element with memory (docs/design.md §4, "Force elements"): the damper's extension is
the element's memory, kept in ``State.element_memory``, so that every state of a simulator relaxes on its own and a
snapshot continues bit for bit. This file, its native twin (``fbmm/native/include/fbmm/elements/maxwell.hpp``,
``fbmm/native/src/maxwell.cpp``, ``fbmm/native/bindings/maxwell.cpp``) and its tests (``tests/test_maxwell.py``)
are the element's own files; outside them it takes two exports (``fbmm/forces/__init__.py``, ``fbmm/__init__.py``)
and its row in design §4's table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from fbmm.forces.base import TAG_POINTS, ElementWithMemory, line_between, tag_points, two_points, urdf_tag
from fbmm.validation import check_finite, check_nonnegative, check_positive

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["Maxwell"]


class Maxwell(ElementWithMemory):
    """A spring ``k`` in series with a damper ``c`` along the line between two points; memory: the damper's extension.

    With ``L`` the points' distance, ``e = L − rest`` the element's extension and ``x`` the damper's (its memory),
    the spring carries ``f = −k (e − x)`` [N] along ``u = (p_b − p_a)/L`` (``f u`` on b, ``−f u`` on a: ``f < 0``
    pulls them together, as :class:`~fbmm.forces.SpringDamper`), and the damper creeps by ``c ẋ = k (e − x)``. Over
    a step the extension is held and the damper relaxes exactly: ``x⁺ = e + (x − e) exp(−dt k/c)`` (unconditionally
    stable, whatever the relaxation time ``c/k`` against ``dt``). At a held extension the force relaxes as
    ``f(t) = f(0) exp(−t k/c)``; at ``L = 0`` no force acts.

    Args:
        link_a, point_a, link_b, point_b: The two points (as :class:`~fbmm.forces.SpringDamper`; ``"universe"`` for a
            point fixed in the world).
        k: Spring stiffness [N/m], > 0.
        c: Damping [N·s/m], > 0 (the relaxation time is ``c/k``).
        rest: Rest length [m], >= 0.
        x0: The damper's extension in a fresh State [m] (default 0: the spring carries the whole start extension).
        name: Element name; operational frames ``<name>_a`` and ``<name>_b`` are added at the points.
    """

    native_class = "Maxwell"

    def __init__(self, link_a: str, point_a: npt.ArrayLike, link_b: str, point_b: npt.ArrayLike, k: float,
                 c: float, rest: float = 0.0, x0: float = 0.0, name: str = "maxwell") -> None:
        super().__init__(name)
        self.link_a, self.point_a, self.link_b, self.point_b = two_points(link_a, point_a, link_b, point_b)
        self.k = check_positive("k", k, "N/m")
        self.c = check_positive("c", c, "N·s/m")
        self.rest = check_nonnegative("rest", rest, "m")
        self.x0 = check_finite("x0", x0, "m")
        self.frame_a = self.frame_b = -1
        self.values = {"force": np.zeros(1), "length": np.zeros(1), "damper_extension": np.zeros(1)}

    def bind(self, robot: Robot) -> None:
        """Use (or add) the operational frames at the two points."""
        self.frame_a = robot.ensure_point_frame(f"{self.name}_a", self.link_a, self.point_a)
        self.frame_b = robot.ensure_point_frame(f"{self.name}_b", self.link_b, self.point_b)

    def memory_names(self) -> tuple[str, ...]:
        """``("damper_extension",)`` [m]."""
        return ("damper_extension",)

    def initial_memory(self) -> np.ndarray:
        """``[x0]``."""
        return np.array([self.x0])

    def compute_with_memory(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                            dt: float, tau: np.ndarray, memory: np.ndarray, memory_next: np.ndarray) -> None:
        """Add ``(J_b − J_a)ᵀ f u`` with the damper at ``memory[0]``; ``memory_next[0]`` its exact relaxation."""
        jac, u, length = line_between(model, data, self.frame_a, self.frame_b)
        x = float(memory[0])
        extension = length - self.rest
        f = -self.k * (extension - x)
        tau += jac.T @ (f * u)
        memory_next[0] = extension + (x - extension) * math.exp(-dt * self.k / self.c)
        self.values["force"][0] = f
        self.values["length"][0] = length
        self.values["damper_extension"][0] = x

    def potential_energy(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> float:
        """``k (L − rest − x0)² / 2`` [J]: the spring's energy with the damper at its initial extension."""
        d = data.oMf[self.frame_b].translation - data.oMf[self.frame_a].translation
        return 0.5 * self.k * (float(np.linalg.norm(d)) - self.rest - self.x0) ** 2

    def native_args(self, nv: int) -> tuple[Any, ...]:
        """``fbmm._engine.Maxwell(name, frame_a, frame_b, k, c, rest, x0, nv)``."""
        return self.name, self.frame_a, self.frame_b, self.k, self.c, self.rest, self.x0, nv

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Along the line (``(J_b − J_a)ᵀ u``), stiffness ``k`` (the spring, faster than the damper relaxes)."""
        jac, u, length = line_between(model, data, self.frame_a, self.frame_b)
        return [(jac.T @ u, self.k)] if length > 0.0 else []

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        return (f"Maxwell {self.name!r} from {self.link_a!r} to {self.link_b!r}: k = {self.k:g} N/m in series with "
                f"c = {self.c:g} N·s/m (relaxation time {self.c / self.k:g} s), rest = {self.rest:g} m")


@urdf_tag("maxwell", numbers=(*TAG_POINTS, "k", "c", "rest", "x0"))
def _from_tag(tag: Mapping[str, str]) -> Maxwell:
    """``<fbmm_maxwell name= link_a= xa= ya= za= link_b= xb= yb= zb= k= c= [rest=] [x0=]/>``."""
    return Maxwell(*tag_points(tag), float(tag["k"]), float(tag["c"]), float(tag.get("rest", "0")),
                   float(tag.get("x0", "0")), name=tag.get("name", "maxwell"))
