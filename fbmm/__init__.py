"""fbmm: controller research on flexible-base mobile manipulators, built on Pinocchio.

The core layer: robots (:func:`load_robot`), force elements, sensors, the semi-implicit simulator
(:func:`simulate`), results and metrics. Controllers (package ``controllers``) and scenarios
(package ``sims``) build on it; this package never imports them.
"""

import sys

from fbmm.controller import Command, Controller, Measurement  # noqa: E402
from fbmm.core import state as _core_state  # noqa: E402
from fbmm.core.state import State  # noqa: E402
from fbmm.errors import (  # noqa: E402
    ConcurrentUseError,
    ControllerError,
    FbmmError,
    ModelError,
    ParameterError,
    ResultFileError,
    RolloutError,
    SimulationDiverged,
    SimulationError,
    StateError,
)
from fbmm.forces import (  # noqa: E402
    Actuator,
    ElementWithMemory,
    ForceElement,
    JointActuator,
    LinearSuspension,
    Maxwell,
    PlaneContact,
    PointActuator,
    SpringDamper,
    Tyre,
)
from fbmm.mount import mount  # noqa: E402
from fbmm.result import Result, load_result  # noqa: E402
from fbmm.robot import Robot, load_robot  # noqa: E402
from fbmm.rollout import BatchWarning, rollout  # noqa: E402
from fbmm.sensors import SensorNoise, Sensors  # noqa: E402
from fbmm.simulator import Simulator, StabilityWarning, simulate, stability_estimate  # noqa: E402
from fbmm.version import __version__  # noqa: E402

# The engine's Python side moved into fbmm.core (docs/design.md §2). A State pickled by fbmm 0.2 names its class
# fbmm.state.State, and pickle imports that module by name: the old name stays an alias of fbmm.core.state.
sys.modules.setdefault("fbmm.state", _core_state)

__all__ = [
    "__version__",
    "Actuator",
    "BatchWarning",
    "Command",
    "ConcurrentUseError",
    "Controller",
    "ControllerError",
    "ElementWithMemory",
    "FbmmError",
    "ForceElement",
    "JointActuator",
    "LinearSuspension",
    "Maxwell",
    "Measurement",
    "ModelError",
    "ParameterError",
    "PlaneContact",
    "PointActuator",
    "Result",
    "ResultFileError",
    "RolloutError",
    "Robot",
    "SensorNoise",
    "Sensors",
    "SimulationDiverged",
    "SimulationError",
    "Simulator",
    "SpringDamper",
    "StabilityWarning",
    "State",
    "StateError",
    "Tyre",
    "load_result",
    "load_robot",
    "mount",
    "rollout",
    "simulate",
    "stability_estimate",
]
