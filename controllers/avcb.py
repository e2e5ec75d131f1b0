"""Active vibration control on the base, AVCB (paper eq. 14).

``F_b,i = −(K_bI·ÿ_b,i + K_bD·ẏ_b,i + K_bP·y_b,i)`` at every base suspension point ``i``, along world z,
with ``y_b,i`` the point's height minus its height at static equilibrium (docs/design.md §5). Heights and
rates come from the measured ``q, v`` through Pinocchio; accelerations from the base accelerometers.
Planar robot: one point, the actuator acts between vehicle and base on joint ``y``. Spatial robot: four
actuators beside the tyres. Default gains: the paper's (:data:`PAPER_AVCB_GAINS`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from controllers.builtin import BuiltinController
from controllers.vibration import PAPER_GAINS, VibrationGains
from fbmm.controller import Command, Measurement
from fbmm.errors import ParameterError
from fbmm.robot import Robot

__all__ = ["AVCB", "PAPER_AVCB_GAINS"]

#: The paper's AVCB gains (Case 1), from :data:`controllers.vibration.PAPER_GAINS`.
PAPER_AVCB_GAINS = PAPER_GAINS["avcb"].gains

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class AVCB(BuiltinController):
    """Base vibration controller.

    Args:
        gains: (K_bI, K_bD, K_bP) (default: the paper's).
        reference_q: configuration whose suspension-point heights are ``y_b = 0`` (default: the static
            equilibrium near the first measured ``q``, from ``Robot.static_equilibrium``).
    """

    #: The native kernel of this class (:func:`controllers.kernels.native_kind`).
    native_kind = "avcb"

    def __init__(self, gains: VibrationGains | None = None, reference_q: np.ndarray | None = None) -> None:
        self.gains = gains if gains is not None else PAPER_AVCB_GAINS
        if not isinstance(self.gains, VibrationGains):
            raise ParameterError("gains", gains, "a controllers.VibrationGains (K_bI, K_bD, K_bP)")
        self.reference_q = None if reference_q is None else np.array(reference_q, dtype=float)
        self.robot: Robot | None = None

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Find the suspension points and their equilibrium heights."""
        self.robot = robot
        self.data = robot.model.createData()
        self.frame_ids = [robot.frame_id(f) for f in robot.suspension_frames]
        q_ref = self.reference_q if self.reference_q is not None else robot.static_equilibrium(measurement.q)
        pin.framesForwardKinematics(robot.model, self.data, q_ref)
        self.z_ref = np.array([self.data.oMf[f].translation[2] for f in self.frame_ids])

    def deflection(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``y_b`` [m] and ``ẏ_b`` [m/s] of every suspension point."""
        model, data = self.robot.model, self.data  # type: ignore[union-attr]
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        y = np.array([data.oMf[f].translation[2] for f in self.frame_ids]) - self.z_ref
        y_dot = np.array([pin.getFrameVelocity(model, data, f, RF).linear[2] for f in self.frame_ids])
        return y, y_dot

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The AVCB forces [N]."""
        y, y_dot = self.deflection(measurement.q, measurement.v)
        y_ddot = measurement.base_acceleration[:, 2]
        f = self.gains.force(y, y_dot, y_ddot)
        return Command(tau=np.zeros(self.robot.nv), active={"avcb": f},  # type: ignore[union-attr]
                       info={"y_b": y})

    def __repr__(self) -> str:
        return f"AVCB({PAPER_GAINS['avcb'].describe(self.gains)})"
