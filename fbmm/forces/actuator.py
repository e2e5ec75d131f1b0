"""Commanded actuator forces: the active vibration elements (AVCB on the base, AVEE at the EE)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from fbmm.errors import ModelError, ParameterError
from fbmm.forces.base import ForceElement, point_jacobian, point_jacobians
from fbmm.forces.contact import PlaneContact
from fbmm.validation import check_unit_vector

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["Actuator", "JointActuator", "PointActuator"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Actuator(ForceElement):
    """A force element driven by a command: ``set_command(u)`` before each ``compute``.

    ``size`` is the number of command values (one per joint or per point).
    """

    size: int

    def __init__(self, name: str, size: int) -> None:
        super().__init__(name)
        self.size = size
        self.command = np.zeros(size)
        self.values = {"force": np.zeros(size)}

    def check_command(self, u: np.ndarray | float | None) -> np.ndarray:
        """A command as ``size`` finite forces [N] (None = zero; one value is used for every point)."""
        if u is None:
            return np.zeros(self.size)
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.size == 1 and self.size > 1:
            arr = np.full(self.size, arr[0])
        if arr.shape != (self.size,) or not np.all(np.isfinite(arr)):
            raise ParameterError(f"command[{self.name!r}]", u, f"{self.size} finite force values [N]")
        return arr

    def set_command(self, u: np.ndarray | float | None) -> None:
        """Set the commanded forces [N] (None or missing = zero)."""
        self.command[:] = self.check_command(u)

    def command_derivative(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray | None:
        """``∂τ/∂u`` (nv, size): the generalised force per unit command at ``q``, as :meth:`compute` would add it.

        Same call conditions as :meth:`~ForceElement.tau_derivatives`. None (the default): no analytic derivative;
        the exact linearisation then takes central differences of ``compute`` in the command.
        """
        return None


class JointActuator(Actuator):
    """Generalised forces on one-DOF joints (e.g. AVCB between vehicle and base on joint ``y``)."""

    def __init__(self, joints: Sequence[str], name: str = "avcb") -> None:
        super().__init__(name, len(joints))
        self.joints = list(joints)
        self.iv = np.zeros(len(joints), dtype=int)

    def bind(self, robot: Robot) -> None:
        """Find the joints' ``v`` indices."""
        for i, jn in enumerate(self.joints):
            if not robot.model.existJointName(jn):
                raise ModelError(f"actuator {self.name!r}: joint {jn!r} not in the model")
            self.iv[i] = robot.model.joints[robot.model.getJointId(jn)].idx_v

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add the commanded joint forces."""
        tau[self.iv] += self.command
        self.values["force"][:] = self.command

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Zero: a joint force does not depend on the state (see :meth:`ForceElement.tau_derivatives`)."""
        zeros = np.zeros((model.nv, model.nv))
        return zeros, zeros.copy()

    def command_derivative(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray | None:
        """One on each joint's ``v`` entry."""
        out = np.zeros((model.nv, self.size))
        out[self.iv, np.arange(self.size)] = 1.0
        return out

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        return f"JointActuator {self.name!r} on joints {self.joints}"


class PointActuator(Actuator):
    """Forces ``u_i·d`` along a world direction ``d`` at robot frames.

    With ``gate`` (a :class:`PlaneContact`), the actuator sits between the frame and that surface
    (AVEE): it acts only while the surface is in contact, and along the surface's outward normal
    unless ``direction`` is given.
    """

    def __init__(self, frames: Sequence[str], direction: npt.ArrayLike | None = None,
                 gate: PlaneContact | None = None, name: str = "avee") -> None:
        super().__init__(name, len(frames))
        if direction is None and gate is None:
            raise ParameterError("direction", None, "a 3-vector, or a gate surface whose normal is used")
        self.direction = gate.normal.copy() if direction is None and gate is not None else \
            check_unit_vector("direction", direction)
        self.frames = list(frames)
        self.gate = gate
        self.frame_ids: list[int] = []

    def bind(self, robot: Robot) -> None:
        """Resolve the frames."""
        self.frame_ids = [robot.frame_id(f) for f in self.frames]

    @property
    def active(self) -> bool:
        """Whether the actuator can act now (always, or in contact when gated)."""
        return self.gate is None or self.gate.in_contact

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add ``Σ J_iᵀ u_i d`` (zero when gated out of contact)."""
        f = self.values["force"]
        if not self.active:
            f[:] = 0.0
            return
        f[:] = self.command
        for fid, u in zip(self.frame_ids, self.command, strict=True):
            if u != 0.0:
                tau += pin.getFrameJacobian(model, data, fid, RF)[:3].T @ (u * self.direction)

    def world_force(self) -> np.ndarray:
        """The world force it applied at its last :meth:`compute`, summed over its frames [N], (3,)."""
        f = np.zeros(3)
        for u in self.values["force"]:
            f = f + u * self.direction
        return f

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``∂τ/∂q = Σ_i u_i Σ_a d_a H_i[a]`` at the held command (:func:`~fbmm.forces.base.point_jacobians`).

        Zero when gated out of contact (the gate's ``compute`` at this state has run). See
        :meth:`ForceElement.tau_derivatives`.
        """
        dq, dv = np.zeros((model.nv, model.nv)), np.zeros((model.nv, model.nv))
        if self.active:
            for fid, u in zip(self.frame_ids, self.command, strict=True):
                if u != 0.0:
                    dq += u * np.tensordot(self.direction, point_jacobians(model, data, fid)[1], axes=1)
        return dq, dv

    def command_derivative(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray | None:
        """Column i: ``J_iᵀ d`` (zero when gated out of contact)."""
        out = np.zeros((model.nv, self.size))
        if self.active:
            for i, fid in enumerate(self.frame_ids):
                out[:, i] = point_jacobian(model, data, fid).T @ self.direction
        return out

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        d = ", ".join(f"{x:g}" for x in self.direction)
        gate = f", only in contact with {self.gate.name!r}" if self.gate is not None else ""
        return f"PointActuator {self.name!r} at {self.frames} along ({d}){gate}"
