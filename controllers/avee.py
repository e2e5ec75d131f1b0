"""Active vibration control on the end effector, AVEE (paper eq. 15) — the paper's contribution.

``F_e = −(K_eI·ÿ_e + K_eD·ẏ_e + K_eP·y_e)``, a force between EE and surface along the surface's outward
normal ``n``, and only in contact (the actuator sits at the tool tip; out of contact it has nothing to
push against, and the controller commands exactly zero). ``y_e = n·(p − p_eq)`` is the EE displacement
along ``n`` from its contact equilibrium ``p_eq``: the desired EE position of the task trajectory, where
the impedance target at rest puts the EE (docs/design.md §5). ``ẏ_e = n·ṗ`` from Pinocchio on the measured
state, ``ÿ_e = n·a_EE`` from the EE accelerometer. Default gains: the paper's (:data:`PAPER_AVEE_GAINS`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from controllers.builtin import BuiltinController
from controllers.task import task_rows_for
from controllers.vibration import PAPER_GAINS, VibrationGains
from fbmm.controller import Command, Measurement
from fbmm.errors import ParameterError
from fbmm.forces import Actuator, PlaneContact, PointActuator
from fbmm.robot import Robot
from fbmm.trajectory import Trajectory
from fbmm.validation import check_unit_vector

__all__ = ["AVEE", "PAPER_AVEE_GAINS", "ACTUATOR", "avee_actuator"]

#: The name of the AVEE's actuator (its command ``Command.active["avee"]``, its series ``active.avee``).
ACTUATOR = "avee"

#: The paper's AVEE gains (Case 2), from :data:`controllers.vibration.PAPER_GAINS`.
PAPER_AVEE_GAINS = PAPER_GAINS["avee"].gains

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def avee_actuator(robot: Robot, surfaces: Sequence[PlaneContact]) -> list[Actuator]:
    """The paper's end-effector actuator, as the one-element list a controller declares (or empty).

    A force between the EE and the first of ``surfaces`` the EE touches (its contact frame is the EE frame), along
    that surface's outward normal, acting only in contact. It acts where the EE force sensor measures, so the sensor
    reads its force (docs/design.md §4). An empty list if no surface is at the EE.
    """
    for srf in surfaces:
        if (srf.frame or robot.ee_frame) == robot.ee_frame:  # an unbound surface is at the EE
            return [PointActuator([robot.ee_frame], gate=srf, name=ACTUATOR)]
    return []


class AVEE(BuiltinController):
    """End-effector vibration controller.

    Args:
        normal: outward normal of the surface (world, normalised).
        trajectory: the task trajectory whose desired position is the contact equilibrium.
        gains: (K_eI, K_eD, K_eP) (default: the paper's).
        task_rows: world rows of the trajectory (default from the robot).
    """

    #: The native kernel of this class (:func:`controllers.kernels.native_kind`).
    native_kind = "avee"

    def __init__(self, normal: np.ndarray, trajectory: Trajectory, gains: VibrationGains | None = None,
                 task_rows: Sequence[int] | None = None) -> None:
        self.normal = check_unit_vector("normal", normal)
        if not isinstance(trajectory, Trajectory):
            raise ParameterError("trajectory", trajectory, "an fbmm.trajectory.Trajectory")
        self.trajectory = trajectory
        self.gains = gains if gains is not None else PAPER_AVEE_GAINS
        if not isinstance(self.gains, VibrationGains):
            raise ParameterError("gains", gains, "a controllers.VibrationGains (K_eI, K_eD, K_eP)")
        self.task_rows = None if task_rows is None else list(task_rows)
        self.robot: Robot | None = None

    def actuators(self, robot: Robot, surfaces: list[PlaneContact]) -> list[Actuator]:
        """The actuator this controller commands (:func:`avee_actuator`; the simulator adds it to the run)."""
        return avee_actuator(robot, surfaces)

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Bind to the robot."""
        self.robot = robot
        self.data = robot.model.createData()
        self.rows = self.task_rows if self.task_rows is not None else task_rows_for(robot)
        self.ee_id = robot.ee_frame_id

    def displacement(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """``y_e`` [m] and ``ẏ_e`` [m/s]."""
        model, data = self.robot.model, self.data  # type: ignore[union-attr]
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        p = data.oMf[self.ee_id].translation.copy()
        p_eq = p.copy()
        p_eq[self.rows] = self.trajectory(t)[0]
        y = float(self.normal @ (p - p_eq))
        y_dot = float(self.normal @ pin.getFrameVelocity(model, data, self.ee_id, RF).linear)
        return y, y_dot

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The AVEE force [N] (zero out of contact)."""
        y, y_dot = self.displacement(t, measurement.q, measurement.v)
        if measurement.in_contact:
            y_ddot = float(self.normal @ measurement.ee_acceleration)
            f = float(self.gains.force(np.array(y), np.array(y_dot), np.array(y_ddot)))
        else:
            f = 0.0
        return Command(tau=np.zeros(self.robot.nv), active={ACTUATOR: np.array([f])},  # type: ignore[union-attr]
                       info={"y_e": y})

    def __repr__(self) -> str:
        return f"AVEE({PAPER_GAINS['avee'].describe(self.gains)})"
