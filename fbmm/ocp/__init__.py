"""fbmm's robot as an optimal-control problem (issue 30; docs/design.md §10 and docs/STUDIES.md §8).

* :mod:`fbmm.ocp.plant`: the plant ``x⁺ = f(x, u)`` over a planning interval of engine steps — the engine's own
  step — and its derivatives chained from :mod:`fbmm.step_jacobian`;
* :mod:`fbmm.ocp.costs`: composable cost terms (the EE's world position on a trajectory, the contact force, base
  vibration and deflection from quasi-static, effort; a terminal cost is a :class:`Costs` of them too);
* :mod:`fbmm.ocp.solver`: the problem handed to crocoddyl's FDDP / BoxFDDP through a Python action model that
  wraps the two above (the optional extra ``ocp``; crocoddyl's own Pinocchio-based models are never used).
"""

from fbmm.ocp.costs import (
                             BaseDeflection,
                             BaseVibration,
                             ContactForce,
                             Cost,
                             Costs,
                             EEPosition,
                             Effort,
                             Posture,
                             StaticEffort,
)
from fbmm.ocp.plant import NodeDerivatives, Plant

__all__ = ["Plant", "NodeDerivatives", "Cost", "Costs", "EEPosition", "ContactForce", "BaseVibration", "BaseDeflection",
           "Posture", "Effort", "StaticEffort"]
