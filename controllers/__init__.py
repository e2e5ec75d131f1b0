"""fbmm controllers: the paper's control laws on top of fbmm's robot and measurement types.

* :class:`SMIC` — sliding-mode impedance control (eqs 3–13, errata applied);
* :class:`Impedance` — the classic computed-torque impedance baseline;
* :class:`AVCB` — active vibration control on the base (eq. 14);
* :class:`AVEE` — active vibration control on the end effector (eq. 15);
* :class:`Composite` — SMIC + AVEE as one controller;
* :class:`ArmDamping` — damp the base through the arm's reaction (an option of the task controllers);
* :class:`EndpointCorrection` — correct the task reference for the EE error the base deflection causes;
* :class:`Planned`, :class:`MPC` — follow plans of :mod:`fbmm.ocp` (the extra ``ocp``; imported on first use,
  since crocoddyl takes seconds to import).
"""

from typing import Any

from controllers.arm_damping import ArmDamping, coupling_in_task_null_space
from controllers.avcb import AVCB, PAPER_AVCB_GAINS
from controllers.avee import AVEE, PAPER_AVEE_GAINS
from controllers.composite import Composite
from controllers.endpoint import EndpointCorrection
from controllers.gains import SMICGains, derive_compensator_gains
from controllers.impedance import Impedance
from controllers.smic import SMIC
from controllers.task import TaskSpaceController
from controllers.vibration import PAPER_GAINS, PaperGains, VibrationGains

__all__ = ["AVCB", "AVEE", "ArmDamping", "Composite", "EndpointCorrection", "Impedance", "PAPER_AVCB_GAINS",
           "PAPER_AVEE_GAINS", "PAPER_GAINS", "PaperGains", "SMIC", "SMICGains", "TaskSpaceController",
           "VibrationGains", "coupling_in_task_null_space", "derive_compensator_gains", "Planned", "MPC"]


def __getattr__(name: str) -> Any:
    if name in ("Planned", "MPC"):
        from controllers import planned

        return getattr(planned, name)
    raise AttributeError(f"module 'controllers' has no attribute {name!r}")
