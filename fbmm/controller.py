"""The controller interface fbmm defines (docs/design.md §2: fbmm never imports a controller package).

A controller is any object with ``reset(robot, measurement)`` and ``__call__(t, measurement) ->
Command``. The simulator calls it every ``control_period`` seconds and holds the command in between
(zero-order hold). Controllers see a :class:`Measurement`, never the simulator's internals.

Each run state (:class:`fbmm.State`) steps its own copy of the controller (``copy.deepcopy`` with the robot
shared), so one :class:`fbmm.Simulator` can run several states and a copied state continues exactly. A
controller may also expose its continuous internal states — the ones a linearisation perturbs, such as
SMIC's compensator ``Z`` — as ``state() -> dict[str, array]`` and ``set_state(dict)``
(:class:`StatefulController`); ``fbmm.analysis`` and the modal study use them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from fbmm.forces import Actuator, PlaneContact
    from fbmm.robot import Robot

__all__ = ["ActuatedController", "Command", "Controller", "Measurement", "NativeController", "StatefulController"]


@dataclass
class Measurement:
    """What the robot's sensors report at time ``t`` (world frame, SI units).

    Attributes:
        t: time [s].
        q: measured configuration (encoders, base pose estimate), shape (nq,).
        v: measured generalised velocity, shape (nv,).
        ee_force: force sensor at the tool: total force of the surface and the AVEE element on the EE [N],
            shape (3,).
        in_contact: contact switch at the tool (the surface pushes on the EE).
        ee_acceleration: EE accelerometer [m/s²] (filtered finite differences of velocity), shape (3,).
        base_acceleration: accelerometers at the base suspension points [m/s²], shape (k, 3).
        surface_forces: each surface's own force reading (its normal force and the friction of the previous
            step, as the EE sensor sees it) [N], shape (n_surfaces, 3).
        surface_contacts: each surface's contact switch, shape (n_surfaces,).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    ee_force: np.ndarray
    in_contact: bool
    ee_acceleration: np.ndarray
    base_acceleration: np.ndarray
    surface_forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    surface_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


@dataclass
class Command:
    """A controller's output.

    Attributes:
        tau: generalised actuation forces [N or N·m], shape (nv,); entries of unactuated (flexible)
            coordinates are ignored by the simulator.
        active: forces of the active vibration actuators by name (``"avcb"``, ``"avee"``) [N].
        info: controller signals to log (sliding variable ``s``, desired EE position ``x_d``, ...), each a
            float or a fixed-shape array.
    """

    tau: np.ndarray
    active: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict[str, np.ndarray | float] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """The controller protocol."""

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Prepare for a run on ``robot`` starting from ``measurement`` (clear internal states)."""

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The command at time ``t`` [s]."""
        ...


@runtime_checkable
class ActuatedController(Controller, Protocol):
    """A controller that commands actuators the robot does not carry (optional extension of the protocol).

    The simulator asks it once, when it is built (:class:`fbmm.Simulator`), and adds the actuators to the run
    beside the robot's: :class:`controllers.AVEE` declares its actuator between the EE and the surface it
    touches. fbmm itself knows no such actuator; an actuator given to the simulator by name takes precedence.
    """

    def actuators(self, robot: Robot, surfaces: list[PlaneContact]) -> list[Actuator]:
        """The actuators this controller commands beside the robot's (fbmm copies and binds them)."""
        ...


@runtime_checkable
class StatefulController(Controller, Protocol):
    """A controller that exposes its continuous internal states (optional extension of the protocol)."""

    def state(self) -> dict[str, np.ndarray]:
        """Copies of the internal states that evolve during a run, by name (each a float array)."""
        ...

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Overwrite the internal states with values of the shapes :meth:`state` returns."""
        ...


@dataclass
class NativeController:
    """A controller's native form: a kernel the engine runs with no Python call (see :mod:`fbmm.core.compiled`).

    A controller class offers one through ``native_kernel(spec: fbmm.core.compiled.KernelSpec) ->
    NativeController | None`` (None: run it in Python).

    Attributes:
        kernel: a ``fbmm._engine.ControllerKernel``.
        info: the kernel's logged signals in order, ``(name, shape)``; recorded as ``info.<name>``.
        states: the continuous states in ``State.ctrl``, ``(key, offset, size)``, keyed as ``state()`` keys them.
        slots: every entry of ``State.ctrl``, ``(part, name, offset, size)`` with ``part`` the index of the part
            in the controller (0 for a single one): where a caller that steps states between control periods finds
            what a part keeps there (the held action and observation of :class:`sims.gym_control.AgentPart`).
    """

    kernel: object
    info: list[tuple[str, tuple[int, ...]]]
    states: list[tuple[str, int, int]]
    slots: list[tuple[int, str, int, int]] = field(default_factory=list)
