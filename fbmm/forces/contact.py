"""Compliant plane contact with Coulomb friction (docs/design.md §4).

Normal: penalty ``f_n = max(0, K_w·δ + c_w·δ̇)`` for penetration ``δ > 0`` of a robot point into the
half-space behind the plane. Friction: Coulomb, solved *implicitly* in the integrator step and jointly over
all active contacts (:func:`fbmm.forces.friction.solve_friction`): the tangential force that stops the slip
within the step is applied if it lies inside the cone ``|f_t| ≤ μ·f_n`` — so the contact truly sticks, with
no creep — otherwise the contact slides with ``|f_t| = μ·f_n`` exactly. Nothing is regularised; the named
``slip_velocity`` only classifies the logged state (``sticking`` when the post-step slip speed is
below it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from fbmm.forces.base import ForceElement, point_jacobians
from fbmm.forces.friction import solve_friction
from fbmm.validation import check_finite_vector, check_nonnegative, check_positive, check_unit_vector

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["PlaneContact"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class PlaneContact(ForceElement):
    """A rigid plane (a wall or a roof) that a robot frame touches.

    Args:
        point: a point of the surface [m], world frame.
        normal: outward normal (from the surface into free space, towards the robot); normalised.
        stiffness: K_w [N/m], > 0.
        damping: c_w [N·s/m], >= 0.
        mu: Coulomb friction coefficient, >= 0.
        frame: robot frame that touches (default: the robot's EE frame).
        slip_velocity: slip speed [m/s] below which the contact is reported as sticking, > 0.
        name: element name.
    """

    PARAMETERS = ("stiffness", "damping", "mu")

    def __init__(self, point: npt.ArrayLike, normal: npt.ArrayLike, stiffness: float, damping: float = 0.0,
                 mu: float = 0.0, frame: str | None = None, slip_velocity: float = 1e-4,
                 name: str = "contact") -> None:
        super().__init__(name)
        self.point = check_finite_vector("surface point", point, 3, "m")
        self.normal = check_unit_vector("surface normal", normal)
        self.stiffness = check_positive("wall stiffness", stiffness, "N/m")
        self.damping = check_nonnegative("wall damping", damping, "N·s/m")
        self.mu = check_nonnegative("mu", mu)
        self.slip_velocity = check_positive("slip_velocity", slip_velocity, "m/s")
        self.frame = frame
        self.frame_id = -1
        # Tangent basis (two unit vectors orthogonal to the normal).
        helper = np.array([1.0, 0.0, 0.0]) if abs(self.normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t1 = np.cross(self.normal, helper)
        t1 /= np.linalg.norm(t1)
        self.tangents = np.stack([t1, np.cross(self.normal, t1)])  # (2, 3)
        self.values = {"normal_force": np.zeros(1), "penetration": np.zeros(1), "friction": np.zeros(3),
                       "force": np.zeros(3), "sticking": np.zeros(1)}
        self.jacobian = np.zeros((3, 0))
        self.in_contact = False

    def bind(self, robot: Robot) -> None:
        """Resolve the contact frame (the robot's EE frame by default)."""
        self.frame = self.frame or robot.ee_frame
        self.frame_id = robot.frame_id(self.frame)

    def penetration(self, position: np.ndarray) -> float:
        """Penetration depth δ [m] of a world point (> 0 inside the surface)."""
        return float(self.normal @ (self.point - position))

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add the normal penalty force; friction comes later from :meth:`friction`."""
        fid = self.frame_id
        p = data.oMf[fid].translation
        delta = self.penetration(p)
        self.values["penetration"][0] = delta
        self.values["friction"][:] = 0.0
        self.values["sticking"][0] = 0.0
        fn = 0.0
        if delta > 0.0:
            vel = pin.getFrameVelocity(model, data, fid, RF).linear
            fn = max(0.0, self.stiffness * delta - self.damping * float(self.normal @ vel))
        self.in_contact = fn > 0.0
        self.values["normal_force"][0] = fn
        self.values["force"][:] = fn * self.normal
        if self.in_contact:
            self.jacobian = pin.getFrameJacobian(model, data, fid, RF)[:3]
            tau += self.jacobian.T @ (fn * self.normal)

    def normal_force_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray,
                                 v: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """The normal force ``f_n`` [N] of :meth:`compute` and its derivatives ``∂f_n/∂q``, ``∂f_n/∂v`` (nv each).

        With the contact point's Jacobian ``J`` and its derivative ``H`` (:func:`~fbmm.forces.base.point_jacobians`;
        ``data`` holds :data:`~fbmm.forces.base.DERIVATIVE_KINEMATICS`): in contact, ``∂f_n/∂q = −K_w nᵀJ −
        c_w nᵀ Σ_i H[:, i, :] v_i`` and ``∂f_n/∂v = −c_w nᵀJ``; zero out of contact (f_n = 0 on that branch).
        """
        return self._normal_derivatives(model, data, v)[:3]

    def _normal_derivatives(self, model: pin.Model, data: pin.Data,
                            v: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``f_n``, ``∂f_n/∂q``, ``∂f_n/∂v``, ``nᵀJ`` and ``Σ_a n_a H[a]`` (nv, nv)."""
        jac, hess = point_jacobians(model, data, self.frame_id)
        delta = self.penetration(data.oMf[self.frame_id].translation)
        n_jac = self.normal @ jac
        n_hess = np.tensordot(self.normal, hess, axes=1)  # [i, k] = ∂(nᵀJ)[i]/∂δq_k
        fn = self.stiffness * delta - self.damping * float(n_jac @ v)
        if not (delta > 0.0 and fn > 0.0):
            return 0.0, np.zeros(model.nv), np.zeros(model.nv), n_jac, n_hess
        return fn, -self.stiffness * n_jac - self.damping * (v @ n_hess), -self.damping * n_jac, n_jac, n_hess

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Derivatives of the normal penalty force ``τ = Jᵀ n f_n`` (see :meth:`ForceElement.tau_derivatives`).

        ``∂τ/∂q = Jᵀn ∂f_n/∂q + f_n Σ_a n_a H[a]`` and ``∂τ/∂v = Jᵀn ∂f_n/∂v`` (:meth:`normal_force_derivatives`).
        Friction is not part of this element's ``compute``: the step solves it later, and the exact linearisation
        takes central differences of that solve (:func:`fbmm.step_jacobian.step_jacobian`).
        """
        fn, dfn_dq, dfn_dv, n_jac, n_hess = self._normal_derivatives(model, data, v)
        return np.outer(n_jac, dfn_dq) + fn * n_hess, np.outer(n_jac, dfn_dv)

    def normal_force_param_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray,
                                       v: np.ndarray) -> dict[str, float]:
        """``∂f_n/∂K_w = δ``, ``∂f_n/∂c_w = −nᵀJ v`` in contact (zero out of contact); ``∂f_n/∂μ = 0``.

        ``data`` holds the kinematics of :meth:`compute`'s contract at ``(q, v)``.
        """
        jac = np.asarray(pin.getFrameJacobian(model, data, self.frame_id, RF)).reshape(6, model.nv)[:3]
        delta = self.penetration(data.oMf[self.frame_id].translation)
        n_vel = float(self.normal @ (jac @ v))
        if not (delta > 0.0 and self.stiffness * delta - self.damping * n_vel > 0.0):
            return {"stiffness": 0.0, "damping": 0.0, "mu": 0.0}
        return {"stiffness": delta, "damping": -n_vel, "mu": 0.0}

    def param_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                          t: float) -> dict[str, np.ndarray] | None:
        """``∂τ/∂p = Jᵀn ∂f_n/∂p`` of the normal penalty force (:meth:`normal_force_param_derivatives`).

        ``μ`` does not enter :meth:`compute` (zero here); it acts through the step's friction solve, whose
        derivative the step takes (:class:`fbmm.step_jacobian.StepLinearisation`).
        """
        jac = np.asarray(pin.getFrameJacobian(model, data, self.frame_id, RF)).reshape(6, model.nv)[:3]
        n_jac = self.normal @ jac
        return {name: n_jac * d for name, d in self.normal_force_param_derivatives(model, data, q, v).items()}

    def friction(self, v: np.ndarray, a_free: np.ndarray, minv: np.ndarray, dt: float) -> np.ndarray | None:
        """Implicit Coulomb friction force (world, (3,)) of this contact alone, or None out of contact.

        The simulator solves all active contacts together (:func:`fbmm.forces.friction.solve_friction`); with
        one contact that is this.

        Args:
            v: current generalised velocity.
            a_free: acceleration the step would have without friction.
            minv: inverse joint-space inertia M⁻¹ at the current q.
            dt: step [s].
        """
        if not self.in_contact or self.mu == 0.0:
            return None
        return solve_friction([self], v, a_free, minv, dt)[0]

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """The normal through the contact point's Jacobian, the wall stiffness (contact made or not)."""
        return [(self.normal @ pin.getFrameJacobian(model, data, self.frame_id, RF)[:3], self.stiffness)]

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        p = ", ".join(f"{x:g}" for x in self.point)
        n = ", ".join(f"{x:g}" for x in self.normal)
        return (f"PlaneContact {self.name!r}: point ({p}) m, normal ({n}), K_w = {self.stiffness:g} N/m, "
                f"c_w = {self.damping:g} N·s/m, mu = {self.mu:g}")
