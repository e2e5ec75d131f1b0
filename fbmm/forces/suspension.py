"""Linear spring-damper on one prismatic joint (the planar model's base suspension)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ModelError
from fbmm.forces.base import ForceElement, urdf_tag
from fbmm.validation import check_nonnegative, check_positive

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["LinearSuspension"]


class LinearSuspension(ForceElement):
    """Force ``f = -k (q_j - rest) - c q̇_j`` on joint ``joint`` [N].

    Args:
        joint: name of a one-DOF joint (prismatic).
        k: stiffness [N/m], > 0.
        c: damping [N·s/m], >= 0.
        rest: joint coordinate of the unstretched spring [m] (docs/design.md §3.1: 0).
        name: element name.
    """

    PARAMETERS = ("k", "c")
    native_class = "LinearSuspension"

    def __init__(self, joint: str, k: float, c: float, rest: float = 0.0, name: str = "suspension") -> None:
        super().__init__(name)
        self.joint = joint
        self.k = check_positive("k", k, "N/m")
        self.c = check_nonnegative("c", c, "N·s/m")
        self.rest = float(rest)
        self.iq = self.iv = -1
        self.values = {"force": np.zeros(1), "deflection": np.zeros(1)}

    def bind(self, robot: Robot) -> None:
        """Find the joint's ``q`` and ``v`` index."""
        model = robot.model
        if not model.existJointName(self.joint):
            raise ModelError(f"suspension joint {self.joint!r} not in the model "
                             f"(joints: {list(model.names)[1:]})")
        j = model.joints[model.getJointId(self.joint)]
        if j.nv != 1:
            raise ModelError(f"suspension joint {self.joint!r} has {j.nv} DOFs; a one-DOF joint is needed")
        self.iq, self.iv = j.idx_q, j.idx_v

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add the spring-damper force on the joint."""
        d = q[self.iq] - self.rest
        f = -self.k * d - self.c * v[self.iv]
        tau[self.iv] += f
        self.values["force"][0] = f
        self.values["deflection"][0] = d

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``∂τ/∂q = −k`` and ``∂τ/∂v = −c`` on the joint's diagonal entry (see :meth:`ForceElement.tau_derivatives`).

        For a joint whose configuration is its coordinate (``nq = 1``: prismatic, revolute) the tangent
        perturbation moves ``q_j`` one for one; any other joint returns None (finite differences).
        """
        if model.joints[model.getJointId(self.joint)].nq != 1:
            return None
        dq, dv = np.zeros((model.nv, model.nv)), np.zeros((model.nv, model.nv))
        dq[self.iv, self.iv] = -self.k
        dv[self.iv, self.iv] = -self.c
        return dq, dv

    def param_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                          t: float) -> dict[str, np.ndarray] | None:
        """``∂τ/∂k = −(q_j − rest)`` and ``∂τ/∂c = −q̇_j`` on the joint's entry.

        See :meth:`ForceElement.param_derivatives`.
        """
        dk, dc = np.zeros(model.nv), np.zeros(model.nv)
        dk[self.iv] = -(q[self.iq] - self.rest)
        dc[self.iv] = -v[self.iv]
        return {"k": dk, "c": dc}

    def native_args(self, nv: int) -> tuple[Any, ...]:
        """``fbmm._engine.LinearSuspension(name, iq, iv, k, c, rest)``."""
        return self.name, self.iq, self.iv, self.k, self.c, self.rest

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """The joint's own direction, stiffness ``k``."""
        d = np.zeros(model.nv)
        d[self.iv] = 1.0
        return [(d, self.k)]

    def flexible_coordinates(self, robot: Robot) -> list[int]:
        """The suspension joint's velocity index."""
        return [int(self.iv)]

    def base_support(self) -> tuple[str, str] | None:
        """The suspension joint."""
        return "joint", self.joint

    def potential_energy(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> float:
        """``k d² / 2`` [J]."""
        d = q[self.iq] - self.rest
        return 0.5 * self.k * d * d

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        return f"LinearSuspension {self.name!r} on joint {self.joint!r}: k = {self.k:g} N/m, c = {self.c:g} N·s/m"


@urdf_tag("suspension", numbers=("k", "c"))
def _from_tag(tag: Mapping[str, str]) -> LinearSuspension:
    """``<fbmm_suspension joint="..." k="..." c="..."/>``, named ``suspension_<joint>``."""
    return LinearSuspension(tag["joint"], float(tag["k"]), float(tag["c"]), name=f"suspension_{tag['joint']}")
