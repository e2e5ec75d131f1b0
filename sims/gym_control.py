"""The agent's part of the closed loop in the Gymnasium environments (:mod:`sims.gym`).

An agent does not replace the controller: it acts through a small controller part, :class:`AgentPart`,
composed with SMIC (:class:`controllers.Composite`). The part holds the agent's current action (set by the
environment before each control period) and turns it into a :class:`fbmm.Command` at every controller call,
from the measurement of that call; it keeps the last :class:`fbmm.Measurement` it saw, which is the agent's
observation. Three action modes (:data:`ACTION_MODES`), each a bounded box in physical units:

``"force"``
    the AVEE force [N] itself, along the surface's outward normal, in ``[-max_avee_force, max_avee_force]``
    (the actuator only acts in contact: out of contact the force is zero whatever the command).
``"residual"``
    torques [N·m] added to SMIC's on each arm joint, in ``[-max_residual_torque, max_residual_torque]``.
``"gains"``
    the AVEE gains ``(K_eI [kg], K_eD [N·s/m], K_eP [N/m])`` of the paper's law (eq. 15), each in
    ``[0, max_gains[i]]``; the force is computed by :class:`controllers.AVEE` from the same measurement as SMIC.

The neutral action (zero force, zero torques, zero gains) is SMIC alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers import AVEE, VibrationGains
from controllers.vibration import PAPER_GAINS
from fbmm.controller import Command, Measurement
from fbmm.errors import ParameterError
from fbmm.robot import Robot
from fbmm.trajectory import Trajectory
from fbmm.validation import check_array, check_positive

__all__ = ["ACTION_MODES", "ActionLimits", "AgentPart", "PythonAgentPart", "action_bounds", "action_names"]

#: The action modes of :class:`AgentPart`.
ACTION_MODES = ("force", "residual", "gains")


@dataclass(frozen=True)
class ActionLimits:
    """The bounds of the action boxes (physical units).

    Attributes:
        max_avee_force: ``"force"`` mode: largest AVEE force magnitude [N]. Default 5 N: about 3× the peak
            AVEE force the paper reports (1.52 N) and 2× the desired contact force (2.25 N).
        max_residual_torque: ``"residual"`` mode: largest added torque per arm joint [N·m]. None (default): 10 %
            of the largest static (gravity) arm torque at the scenario's start pose, from Pinocchio (planar
            0.49 N·m, spatial 8.8 N·m).
        max_gains: ``"gains"`` mode: upper bounds of (K_eI [kg], K_eD [N·s/m], K_eP [N/m]); lower bounds 0.
            Default (3, 70, 10): K_eD and K_eP at 10× the paper's (0.6, 7, 1), K_eI at 5× only, below the
            6.84× stability limit of the planar loop with all three gains scaled (docs/STUDIES.md §1).
    """

    max_avee_force: float = 5.0
    max_residual_torque: float | None = None
    max_gains: tuple[float, float, float] = (3.0, 70.0, 10.0)

    def __post_init__(self) -> None:
        for name in ("max_avee_force", "max_residual_torque"):
            value = getattr(self, name)
            if value is not None or name != "max_residual_torque":
                check_positive(name, value, "N or N·m")
        valid = "three finite numbers > 0 (K_eI [kg], K_eD [N·s/m], K_eP [N/m])"
        gains = check_array("max_gains", self.max_gains, valid, shape=(3,))
        if not (gains > 0).all():
            raise ParameterError("max_gains", self.max_gains, valid)
        object.__setattr__(self, "max_gains", tuple(float(g) for g in gains))


def action_bounds(mode: str, limits: ActionLimits, n_arm: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the action of ``mode`` (physical units, see the module docstring)."""
    if mode == "force":
        f = limits.max_avee_force
        return np.array([-f]), np.array([f])
    if mode == "residual":
        if limits.max_residual_torque is None:
            raise ParameterError("max_residual_torque", None, "a number > 0 [N·m] (resolved by the environment)")
        t = limits.max_residual_torque
        return np.full(n_arm, -t), np.full(n_arm, t)
    if mode == "gains":
        return np.zeros(3), np.array(limits.max_gains)
    raise ParameterError("action", mode, f"one of {list(ACTION_MODES)}")


def action_names(mode: str, arm_names: Sequence[str]) -> list[str]:
    """Names (with units) of the action's components."""
    if mode == "force":
        return ["F_avee [N]"]
    if mode == "residual":
        return [f"tau_residual[{n}] [N·m]" for n in arm_names]
    return PAPER_GAINS["avee"].labels()


class AgentPart:
    """A controller part that applies the agent's held action (see the module docstring).

    On the native engine it runs as its native kernel (``native_kind = "agent"``, ``controllers/native/``): the
    held action and the last measurement then live in the state's native run state, where the environments'
    stepper (:mod:`fbmm.vector`) writes the one and reads the other, and this object's :attr:`action` and
    :attr:`measurement` are not used. :class:`PythonAgentPart` is the same part run in Python.

    Args:
        mode: one of :data:`ACTION_MODES`.
        arm: the arm's velocity indices (``robot.arm``), where residual torques act.
        normal: the surface's outward normal (world), for the AVEE law of ``"gains"`` mode.
        trajectory: the task trajectory (AVEE's contact equilibrium).
        task_rows: world rows of the trajectory.
    """

    native_kind = "agent"

    def __init__(self, mode: str, arm: Sequence[int] | np.ndarray, normal: np.ndarray, trajectory: Trajectory,
                 task_rows: Sequence[int]) -> None:
        if mode not in ACTION_MODES:
            raise ParameterError("action", mode, f"one of {list(ACTION_MODES)}")
        self.mode = mode
        self.arm = np.asarray(arm, dtype=np.intp)
        size = {"force": 1, "residual": len(self.arm), "gains": 3}[mode]
        self.action = np.zeros(size)
        self.avee = AVEE(normal, trajectory, VibrationGains(0.0, 0.0, 0.0), task_rows=task_rows)
        self.measurement: Measurement | None = None
        self._nv = 0

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Bind to the robot (and the AVEE law of ``"gains"`` mode)."""
        self._nv = robot.nv
        self.avee.reset(robot, measurement)

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The command of the held action at time ``t`` [s]; remembers ``measurement``."""
        self.measurement = measurement
        if self.mode == "gains":
            self.avee.gains = VibrationGains(*(float(g) for g in self.action))
            return self.avee(t, measurement)
        tau = np.zeros(self._nv)
        if self.mode == "residual":
            tau[self.arm] = self.action
            return Command(tau=tau)
        return Command(tau=tau, active={"avee": self.action.copy()})

    def __repr__(self) -> str:
        return f"AgentPart(mode={self.mode!r}, action={self.action.tolist()})"


class PythonAgentPart(AgentPart):
    """:class:`AgentPart` run in Python, called back from the engine (no native kernel: a subclass that declares none).

    The environments' reference path (``FbmmEnv(..., native_step=False)``): the action is this object's
    :attr:`~AgentPart.action`, the observation its :attr:`~AgentPart.measurement`.
    """
