"""A tyre: vertical spring-damper between the ground and a point of the base, K(δ) = K1·δ + K2."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from fbmm.forces.base import ForceElement, point_jacobians, urdf_tag
from fbmm.validation import check_finite_vector, check_nonnegative, check_positive

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["Tyre"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Tyre(ForceElement):
    """Vertical tyre force on a point of a link (paper eq. 18, docs/design.md §3.2).

    The compression is ``δ = z_0 − z`` [m], ``z`` the world height of the point and ``z_0`` its height
    with the tyre unloaded. The upward force on the point is ``f = K(δ)·δ + c·δ̇`` with
    ``K(δ) = K1·δ + K2``. Bilateral by default (the paper's tyre never lifts off: f follows the same law
    for δ < 0); ``unilateral=True`` gives f = 0 whenever δ < 0 (and never pulls: f = max(f, 0)).

    Args:
        link: Link carrying the point.
        point: The point in the link frame [m], shape (3,).
        K1: [N/m²], >= 0.
        K2: [N/m], > 0.
        c: Damping [N·s/m], >= 0.
        z0: Unloaded world height of the point [m].
        unilateral: Tyre may lift off.
        name: Element name; an operational frame of that name is added to the model at the point.
    """

    PARAMETERS = ("K1", "K2", "c")
    native_class = "Tyre"

    def __init__(self, link: str, point: npt.ArrayLike, K1: float, K2: float, c: float, z0: float = 0.0,
                 unilateral: bool = False, name: str = "tyre") -> None:
        super().__init__(name)
        self.link = link
        self.point = check_finite_vector("point", point, 3, "m")
        self.K1 = check_nonnegative("K1", K1, "N/m²")
        self.K2 = check_positive("K2", K2, "N/m")
        self.c = check_nonnegative("c_t", c, "N·s/m")
        self.z0 = float(z0)
        self.unilateral = bool(unilateral)
        self.frame_id = -1
        self.values = {"force": np.zeros(1), "compression": np.zeros(1)}

    def bind(self, robot: Robot) -> None:
        """Use (or add) an operational frame at the tyre point."""
        self.frame_id = robot.ensure_point_frame(self.name, self.link, self.point)

    def force_law(self, delta: float, delta_dot: float) -> float:
        """Upward force [N] for compression ``delta`` [m] and its rate [m/s]."""
        if self.unilateral and delta < 0.0:
            return 0.0
        f = (self.K1 * delta + self.K2) * delta + self.c * delta_dot
        return max(f, 0.0) if self.unilateral else f

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add ``Jᵀ (0, 0, f)``."""
        fid = self.frame_id
        z = data.oMf[fid].translation[2]
        vz = pin.getFrameVelocity(model, data, fid, RF).linear[2]
        delta = self.z0 - z
        f = self.force_law(delta, -vz)
        jac = pin.getFrameJacobian(model, data, fid, RF)
        tau += jac[2] * f
        self.values["force"][0] = f
        self.values["compression"][0] = delta

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Derivatives of ``τ = J_zᵀ f(δ, δ̇)`` (see :meth:`ForceElement.tau_derivatives`).

        With ``J_z`` the vertical row of the point's Jacobian and ``H_z`` its derivative (:func:`point_jacobians`):
        ``∂δ/∂q = −J_z``, ``∂δ̇/∂q = −Σ_i H_z[i, :] v_i``, ``∂δ̇/∂v = −J_z``, ``∂f/∂δ = 2 K1 δ + K2``,
        ``∂f/∂δ̇ = c``, and ``∂τ/∂q = J_zᵀ ∂f/∂q + f H_z``, ``∂τ/∂v = J_zᵀ ∂f/∂v``. A unilateral tyre off the
        ground, or whose law would pull, exerts f = 0 on that branch: zero derivatives.
        """
        jac, hess = point_jacobians(model, data, self.frame_id)
        jz, hz = jac[2], hess[2]
        delta = self.z0 - data.oMf[self.frame_id].translation[2]
        delta_dot = -float(jz @ v)
        f = self.force_law(delta, delta_dot)
        if self.unilateral and (delta < 0.0 or (self.K1 * delta + self.K2) * delta + self.c * delta_dot < 0.0):
            zeros = np.zeros((model.nv, model.nv))
            return zeros, zeros.copy()
        df_ddelta = 2.0 * self.K1 * delta + self.K2
        df_dq = -df_ddelta * jz - self.c * (v @ hz)
        df_dv = -self.c * jz
        return np.outer(jz, df_dq) + f * hz, np.outer(jz, df_dv)

    def param_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                          t: float) -> dict[str, np.ndarray] | None:
        """``∂τ/∂K1 = J_zᵀ δ²``, ``∂τ/∂K2 = J_zᵀ δ``, ``∂τ/∂c = J_zᵀ δ̇`` (see :meth:`ForceElement.param_derivatives`).

        Zero on the branch where a unilateral tyre exerts nothing (lifted off, or its law would pull).
        """
        jz = np.asarray(pin.getFrameJacobian(model, data, self.frame_id, RF)).reshape(6, model.nv)[2]
        delta = self.z0 - data.oMf[self.frame_id].translation[2]
        delta_dot = -float(jz @ v)
        if self.unilateral and (delta < 0.0 or (self.K1 * delta + self.K2) * delta + self.c * delta_dot < 0.0):
            return {name: np.zeros(model.nv) for name in self.PARAMETERS}
        return {"K1": jz * delta * delta, "K2": jz * delta, "c": jz * delta_dot}

    def native_args(self, nv: int) -> tuple[Any, ...]:
        """``fbmm._engine.Tyre(name, frame, K1, K2, c, z0, unilateral, nv)``."""
        return self.name, self.frame_id, self.K1, self.K2, self.c, self.z0, self.unilateral, nv

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """The point's vertical direction, stiffness ``K2`` (the small-compression stiffness)."""
        return [(np.array(pin.getFrameJacobian(model, data, self.frame_id, RF)[2]), self.K2)]

    def flexible_coordinates(self, robot: Robot) -> list[int]:
        """Heave, roll and pitch of a free-flying base (the tyres carry them)."""
        return [2, 3, 4] if robot.root == "free_flyer" else []

    def base_support(self) -> tuple[str, str] | None:
        """The tyre's point frame."""
        return "point", self.name

    def potential_energy(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> float:
        """``K1 δ³/3 + K2 δ²/2`` [J] (0 for a lifted unilateral tyre)."""
        delta = self.z0 - data.oMf[self.frame_id].translation[2]
        if self.unilateral and delta < 0:
            return 0.0
        return self.K1 * delta**3 / 3.0 + 0.5 * self.K2 * delta**2

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        kind = "unilateral" if self.unilateral else "bilateral"
        p = ", ".join(f"{x:g}" for x in self.point)
        return (f"Tyre {self.name!r} on {self.link!r} at ({p}) m: K1 = {self.K1:g} N/m², K2 = {self.K2:g} N/m, "
                f"c = {self.c:g} N·s/m, {kind}")


@urdf_tag("tyre", numbers=("x", "y", "z", "K1", "K2", "c"), floating=True)
def _from_tag(tag: Mapping[str, str]) -> Tyre:
    """``<fbmm_tyre name="..." link="..." x= y= z= K1= K2= c= [unilateral="true"]/>``; ``z`` is the unloaded height."""
    return Tyre(tag["link"], np.array([float(tag[a]) for a in "xyz"]), float(tag["K1"]), float(tag["K2"]),
                float(tag["c"]), z0=float(tag["z"]), unilateral=tag.get("unilateral") == "true", name=tag["name"])
