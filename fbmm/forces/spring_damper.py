"""A linear spring-damper between two points of the robot (or a point of the robot and a fixed point).

The worked example of adding a force element (docs/design.md §4, "Adding a force element"): this file, its
native twin (``fbmm/native/include/fbmm/elements/spring_damper.hpp``, ``fbmm/native/src/spring_damper.cpp``,
``fbmm/native/bindings/spring_damper.cpp``) and its tests (``tests/test_spring_damper.py``) are the element's own
files; outside them it takes two exports (``fbmm/forces/__init__.py``, ``fbmm/__init__.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from fbmm.forces.base import (
    TAG_POINTS,
    ForceElement,
    line_between,
    point_jacobians,
    tag_points,
    two_points,
    urdf_tag,
)
from fbmm.validation import check_nonnegative, check_positive

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["SpringDamper"]


class SpringDamper(ForceElement):
    """Force ``f = −k (L − rest) − c L̇`` [N] along the line between two points, ``L`` their distance.

    With ``u = (p_b − p_a)/L`` the force ``f u`` acts on point b and ``−f u`` on point a (``f < 0``: the spring is
    stretched and pulls them together), so ``τ = (J_b − J_a)ᵀ f u`` with ``J`` the points' translational
    Jacobians. At ``L = 0`` the direction is undefined and no force acts (``f`` is still reported).

    Args:
        link_a: Link (or any frame) carrying point a; ``"universe"`` for a point fixed in the world.
        point_a: Point a in ``link_a``'s frame [m], shape (3,).
        link_b: Link carrying point b.
        point_b: Point b in ``link_b``'s frame [m].
        k: Stiffness [N/m], > 0.
        c: Damping [N·s/m], >= 0.
        rest: Rest length [m], >= 0.
        name: Element name; operational frames ``<name>_a`` and ``<name>_b`` are added at the points.
    """

    native_class = "SpringDamper"

    def __init__(self, link_a: str, point_a: npt.ArrayLike, link_b: str, point_b: npt.ArrayLike, k: float,
                 c: float = 0.0, rest: float = 0.0, name: str = "spring") -> None:
        super().__init__(name)
        self.link_a, self.point_a, self.link_b, self.point_b = two_points(link_a, point_a, link_b, point_b)
        self.k = check_positive("k", k, "N/m")
        self.c = check_nonnegative("c", c, "N·s/m")
        self.rest = check_nonnegative("rest", rest, "m")
        self.frame_a = self.frame_b = -1
        self.values = {"force": np.zeros(1), "length": np.zeros(1)}

    def bind(self, robot: Robot) -> None:
        """Use (or add) the operational frames at the two points."""
        self.frame_a = robot.ensure_point_frame(f"{self.name}_a", self.link_a, self.point_a)
        self.frame_b = robot.ensure_point_frame(f"{self.name}_b", self.link_b, self.point_b)

    def _geometry(self, model: pin.Model, data: pin.Data) -> tuple[np.ndarray, np.ndarray, float]:
        """``D = J_b − J_a`` (3, nv), ``u`` and ``L`` at the kinematics in ``data`` (``u = 0`` at ``L = 0``)."""
        return line_between(model, data, self.frame_a, self.frame_b)

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add ``(J_b − J_a)ᵀ f u``."""
        jac, u, length = self._geometry(model, data)
        f = -self.k * (length - self.rest) - self.c * float(u @ (jac @ v))
        tau += jac.T @ (f * u)
        self.values["force"][0] = f
        self.values["length"][0] = length

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Derivatives of ``τ = Dᵀ f u`` (see :meth:`ForceElement.tau_derivatives`).

        With ``D = J_b − J_a`` and ``H = H_b − H_a`` its derivative (:func:`~fbmm.forces.base.point_jacobians`):
        ``∂L/∂q = uᵀD``, ``∂u/∂q = (I − u uᵀ) D / L``, ``∂L̇/∂q = (D v)ᵀ ∂u/∂q + uᵀ Σ_i H[:, i, :] v_i``,
        ``∂f/∂q = −k ∂L/∂q − c ∂L̇/∂q``; ``∂τ/∂q = Σ_a (f u)_a H[a] + Dᵀ (u ∂f/∂q + f ∂u/∂q)`` and
        ``∂τ/∂v = −c Dᵀ u uᵀ D``. At ``L = 0`` (no force, no direction) both are zero.
        """
        jac_a, hess_a = point_jacobians(model, data, self.frame_a)
        jac_b, hess_b = point_jacobians(model, data, self.frame_b)
        jac, hess = jac_b - jac_a, hess_b - hess_a
        d = data.oMf[self.frame_b].translation - data.oMf[self.frame_a].translation
        length = float(np.linalg.norm(d))
        if length == 0.0:
            zeros = np.zeros((model.nv, model.nv))
            return zeros, zeros.copy()
        u = d / length
        rate = jac @ v
        f = -self.k * (length - self.rest) - self.c * float(u @ rate)
        du_dq = (np.eye(3) - np.outer(u, u)) @ jac / length
        drate_dq = np.einsum("aik,i->ak", hess, v)  # ∂(D v)/∂q
        dldot_dq = rate @ du_dq + u @ drate_dq
        df_dq = -self.k * (u @ jac) - self.c * dldot_dq
        force = f * u
        d_tau_dq = np.einsum("a,aik->ik", force, hess) + jac.T @ (np.outer(u, df_dq) + f * du_dq)
        d_tau_dv = -self.c * np.outer(jac.T @ u, u @ jac)
        return d_tau_dq, d_tau_dv

    def potential_energy(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> float:
        """``k (L − rest)² / 2`` [J]."""
        d = data.oMf[self.frame_b].translation - data.oMf[self.frame_a].translation
        return 0.5 * self.k * (float(np.linalg.norm(d)) - self.rest) ** 2

    def native_args(self, nv: int) -> tuple[Any, ...]:
        """``fbmm._engine.SpringDamper(name, frame_a, frame_b, k, c, rest, nv)``."""
        return self.name, self.frame_a, self.frame_b, self.k, self.c, self.rest, nv

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Along the spring (``Dᵀ u``), stiffness ``k``; none while the points coincide."""
        jac, u, length = self._geometry(model, data)
        return [(jac.T @ u, self.k)] if length > 0.0 else []

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        return (f"SpringDamper {self.name!r} from {self.link_a!r} to {self.link_b!r}: k = {self.k:g} N/m, "
                f"c = {self.c:g} N·s/m, rest = {self.rest:g} m")


@urdf_tag("spring", numbers=(*TAG_POINTS, "k", "c", "rest"))
def _from_tag(tag: Mapping[str, str]) -> SpringDamper:
    """``<fbmm_spring name= link_a= xa= ya= za= link_b= xb= yb= zb= k= [c=] [rest=]/>``."""
    return SpringDamper(*tag_points(tag), float(tag["k"]), float(tag.get("c", "0")), float(tag.get("rest", "0")),
                        name=tag.get("name", "spring"))
