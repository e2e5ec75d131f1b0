"""The setup of a run (docs/design.md §8): what a :class:`fbmm.Simulator` fixes for all the states it steps.

Both engines read a :class:`Setup` and nothing else of the simulator: the robot and its Pinocchio model, the
copies of its force elements, the surfaces, the active actuators by name (and those the EE force sensor reads),
the sensors, the accelerometer points, the integration step, the divergence bounds and the controller template.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.controller import Command
from fbmm.core.state import StateLayout
from fbmm.errors import ControllerError, ParameterError
from fbmm.forces import Actuator, ForceElement, PlaneContact, PointActuator
from fbmm.robot import Robot
from fbmm.sensors import Sensors

__all__ = ["Setup", "describe_controller", "short_repr"]


@dataclass
class Setup:
    """Everything a simulator's engine needs, fixed at construction (the simulator's own element copies).

    Attributes:
        robot, model: The robot and its Pinocchio model.
        passive: The passive elements (copies of the robot's: suspension, tyres).
        surfaces: The contact surfaces (copies, bound to the robot). ``elements`` = passive + surfaces.
        actuators: The active actuators by name: copies of the robot's, then those given to the simulator and those
            its controller declares (:class:`fbmm.controller.ActuatedController`).
        sensed: The actuators that act at the EE force sensor's frame, between the sensor and the tool: the sensor
            reads their force (:meth:`~fbmm.forces.PointActuator.world_force`), as it reads the contact's. The
            engines know only this list (a :class:`~fbmm.forces.PointActuator` at the EE frame gated on a surface,
            e.g. the one :class:`controllers.AVEE` declares).
        sensors: The sensor configuration.
        alpha: Accelerometer filter gain.
        accel_ids: Accelerometer frames (EE first, then the suspension points).
        ee_id: The EE frame.
        ee_surfaces: Indices of the surfaces touched by the EE frame (they make the EE force sensor).
        surface_index: Surface name → index.
        mask: 1 on the actuated coordinates.
        dt: Step [s].
        layout: The shape of a state.
        max_penetration: Divergence bound on the penetration [m].
        max_kinetic_energy: Divergence bound on the kinetic energy [J].
        max_speed: Divergence bound on the speed of every joint frame's origin and of the EE [m/s].
        controller: The template controller (each state steps its own copy) or None.
        controller_name: How errors and results name the controller.
    """

    robot: Robot
    model: pin.Model
    passive: list[ForceElement]
    surfaces: list[PlaneContact]
    actuators: dict[str, Actuator]
    sensed: list[PointActuator]
    sensors: Sensors
    alpha: float
    accel_ids: list[int]
    ee_id: int
    ee_surfaces: list[int]
    surface_index: dict[str, int]
    mask: np.ndarray
    dt: float
    layout: StateLayout
    max_penetration: float
    max_kinetic_energy: float
    max_speed: float
    controller: Any
    controller_name: str
    elements: list[ForceElement] = field(default_factory=list)
    native_controller: bool = True

    def memory_name(self, i: int) -> str:
        """Name of entry ``i`` of ``State.element_memory``: ``<element>.<memory name>``."""
        names = [f"{el}.{n}" for el, memory in self.layout.memory for n in memory]
        return names[i] if 0 <= i < len(names) else f"element_memory index {i}"

    def coordinate_name(self, iv: int) -> str:
        """Name of velocity coordinate ``iv``."""
        names = self.robot.q_names
        return names[iv] if 0 <= iv < len(names) else f"v index {iv}"

    def configuration_name(self, iq: int) -> str:
        """Name of configuration coordinate ``iq`` (a free flyer's quaternion entries are named as such)."""
        model = self.model
        for jid in range(1, model.njoints):
            j = model.joints[jid]
            if j.idx_q <= iq < j.idx_q + j.nq:
                if j.nq == j.nv:
                    return self.coordinate_name(j.idx_v + iq - j.idx_q)
                part = iq - j.idx_q
                if self.robot.root == "free_flyer" and jid == 1:
                    return ["x_b", "y_b", "z_b", "quat_x", "quat_y", "quat_z", "quat_w"][part]
                return f"{model.names[jid]}[q{part}]"
        return f"q index {iq}"

    def check_command(self, controller: Any, command: Any) -> tuple[np.ndarray, np.ndarray]:
        """The command's ``tau`` (nv floats) and flat active-actuator commands, or a :class:`ControllerError`."""
        def who() -> str:  # named only on an error (this check runs at every controller call)
            same = controller is self.controller or type(controller) is type(self.controller)
            return self.controller_name if same else describe_controller(controller)

        if not isinstance(command, Command):
            raise ControllerError(who(), f"returned {short_repr(command)}",
                                  "a fbmm.Command(tau=..., active=..., info=...)")
        nv = self.model.nv
        try:
            tau = np.asarray(command.tau)
            if tau.dtype.kind not in "biuf":  # complex, strings, objects: refused, not truncated or parsed
                raise TypeError
            tau = tau.astype(float, copy=False)
        except (TypeError, ValueError):
            raise ControllerError(who(), f"returned Command.tau = {short_repr(command.tau)}",
                                  f"{nv} numbers (one per velocity coordinate)") from None
        if tau.shape != (nv,):
            raise ControllerError(who(), f"returned Command.tau of shape {tau.shape}",
                                  f"({nv},), one number per velocity coordinate {self.robot.q_names}")
        if not isinstance(command.active, dict):
            raise ControllerError(who(), f"returned Command.active = {short_repr(command.active)}",
                                  "a dict of actuator name -> forces [N]")
        for name in command.active:
            if name not in self.actuators:
                raise ControllerError(who(), f"commands actuator {name!r}, which this run does not have",
                                      f"actuators among {sorted(self.actuators)}")
        flat = np.zeros(self.layout.n_active)
        offset = 0
        for name, act in self.actuators.items():
            value = command.active.get(name)
            try:
                flat[offset:offset + act.size] = act.check_command(value)
            except (ParameterError, TypeError, ValueError):
                raise ControllerError(who(), f"returned Command.active[{name!r}] = {short_repr(value)}",
                                      f"{act.size} finite force value(s) [N]") from None
            offset += act.size
        if not isinstance(command.info, dict):
            raise ControllerError(who(), f"returned Command.info = {short_repr(command.info)}",
                                  "a dict of signal name -> float or array")
        return tau, flat


def short_repr(obj: Any) -> str:
    """``obj`` for a message: its type and a shortened ``repr`` (a function by its name, with no address)."""
    if inspect.isfunction(obj) or inspect.ismethod(obj) or inspect.isbuiltin(obj):
        return describe_controller(obj)
    text = repr(obj)
    return f"{type(obj).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def describe_controller(controller: Any) -> str:
    """A readable name: the controller's own ``repr``, or its class and public fields (never ``<... at 0x...>``).

    A function is named ``function NAME``; an object whose class keeps ``object.__repr__`` is named
    ``Class(field=value, ...)`` from its public attributes (each value by its own ``repr``, shortened).
    """
    if controller is None:
        return "None"
    if inspect.isfunction(controller) or inspect.ismethod(controller) or inspect.isbuiltin(controller):
        return f"function {getattr(controller, '__qualname__', type(controller).__name__)}"
    if type(controller).__repr__ is not object.__repr__:
        return repr(controller)
    fields = {k: v for k, v in vars(controller).items() if not k.startswith("_")} if hasattr(controller, "__dict__") \
        else {}
    inner = ", ".join(f"{k}={_field(v)}" for k, v in fields.items())
    return f"{type(controller).__name__}({inner})"


def _field(value: Any) -> str:
    """A field's value in a controller's name: its ``repr``, an array by its shape, at most 60 characters."""
    if isinstance(value, np.ndarray) and value.size > 8:
        return f"array{value.shape}"
    if type(value).__repr__ is object.__repr__:
        return f"<{type(value).__name__}>"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
