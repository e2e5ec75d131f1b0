r"""The plant as a discrete-time control system for optimal control (docs/design.md §4, §8, §10; issue 30).

A :class:`Plant` is the robot with its surfaces seen by a planner: state ``x = (q, v)`` (``nq + nv`` numbers, a
tangent ``dx = (δq, δv)`` of ``2·nv``: ``q ⊕ δq`` in Pinocchio's convention, so a free-flyer base's quaternion is
perturbed on its manifold), control ``u`` = the commands of the actuators the planner drives (the actuated joints
it is given, then the active actuators it is given, in the simulator's order), and one **node** = ``n_steps`` steps
of the engine with ``u`` held:

.. math:: x_{k+1} = f(x_k, u_k) = \text{step}^{\,n}(x_k;\ u_k).

``f`` *is* the engine's step: :meth:`Plant.step` writes ``(q, v)`` and the held command into a
:class:`fbmm.State` of a controller-less :class:`fbmm.Simulator` of the same robot and surfaces and calls
:meth:`fbmm.Simulator.step` (suspension, tyres ``K1·δ + K2``, the surfaces' penalty and joint Coulomb solve,
the actuators, semi-implicit Euler). Nothing of the dynamics is written again here.

Its derivatives ``F_x = ∂dx_{k+1}/∂dx_k`` and ``F_u = ∂dx_{k+1}/∂u_k`` chain the ``n_steps`` single-step
Jacobians of :class:`fbmm.step_jacobian.StepLinearisation` (Pinocchio's ABA derivatives, the elements' own
Jacobians, the friction solve's implicit-function derivative; the native engine's twin of them, one C++ call a
node, when the setup has one), each taken at the intermediate state the linearisation itself steps to:
``F_x = A_n ⋯ A_1`` and ``F_u = Σ_i A_n ⋯ A_{i+1} B_i`` (the command is held over the node). The
accelerometer and latency blocks of that Jacobian do not enter: nothing of the dynamics depends on them (the
sensors feed only a controller, and a plan has none).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError
from fbmm.forces import Actuator, PlaneContact
from fbmm.robot import Robot
from fbmm.simulator import Simulator
from fbmm.step_jacobian import StepLinearisation
from fbmm.validation import check_integer

__all__ = ["Plant", "NodeDerivatives"]


def _new_plant(robot: Robot, surfaces: list[PlaneContact], dt: float, n_steps: int, joints: list[int],
               actuators: list[str], added_actuators: list[Actuator], engine: str) -> Plant:
    return Plant(robot, surfaces, dt, n_steps, joints=joints, actuators=actuators, added_actuators=added_actuators,
                 engine=engine)


@dataclass
class NodeDerivatives:
    """One node's step and its derivatives.

    Attributes:
        x_next: ``(q, v)`` after the node (nq + nv).
        Fx: ``∂dx⁺/∂dx`` (2nv, 2nv), the tangent ``dx⁺`` at ``x_next``.
        Fu: ``∂dx⁺/∂u`` (2nv, nu).
        friction_fd: Whether any step of the node differentiated an active friction contact (by central
            differences of the solve alone).
    """

    x_next: np.ndarray
    Fx: np.ndarray
    Fu: np.ndarray
    friction_fd: bool


class Plant:
    """A robot on its surfaces as ``x⁺ = f(x, u)`` over ``n_steps`` engine steps of ``dt`` (module docstring).

    Args:
        robot: The robot (its force elements and actuators).
        surfaces: The contact surfaces (as :class:`fbmm.Simulator` takes them).
        dt: The engine's step [s].
        n_steps: Engine steps per node (the planning interval is ``n_steps·dt``), an integer >= 1.
        joints: The velocity coordinates the planner commands (default: every actuated one, ``robot.actuated``).
        actuators: Names of the active actuators the planner commands (default none; ``"avcb"``, ``"avee"``).
        added_actuators: Active actuators beside the robot's (``fbmm.Simulator(..., actuators=...)``; a scenario's
            are ``sims.scenario.actuators(scenario)``, the paper's AVEE actuator).
        engine: The engine that steps (``"native"`` or ``"reference"``).

    Raises:
        ParameterError: a bad ``n_steps``, a joint that is not actuated, an unknown actuator.
    """

    def __init__(self, robot: Robot, surfaces: PlaneContact | Sequence[PlaneContact] | None = (), dt: float = 1e-3,
                 n_steps: int = 1, *, joints: Sequence[int] | None = None, actuators: Sequence[str] = (),
                 added_actuators: Sequence[Actuator] = (), engine: str = "native") -> None:
        self.robot = robot
        self.n_steps = check_integer("n_steps", n_steps, 1)
        self.sim = Simulator(robot, surfaces, None, dt=dt, engine=engine, actuators=added_actuators)
        setup = self.sim.setup
        self.dt = setup.dt
        self.interval = self.n_steps * self.dt
        self.nq, self.nv = robot.nq, robot.nv
        actuated = [int(i) for i in robot.actuated]
        self.joints = list(actuated if joints is None else [int(j) for j in joints])
        for j in self.joints:
            if j not in actuated:
                raise ParameterError("joints", list(joints or ()), f"actuated velocity coordinates among {actuated} "
                                     f"({[robot.q_names[i] for i in actuated]})")
        offsets, offset = {}, 0
        for name, act in setup.actuators.items():
            offsets[name] = (offset, act.size)
            offset += act.size
        self.n_active = offset
        self.actuators = list(actuators)
        for name in self.actuators:
            if name not in offsets:
                raise ParameterError("actuators", list(actuators), f"names among {sorted(offsets)}")
        # u -> (tau_cmd, active_cmd): two selection matrices
        nj = len(self.joints)
        self.nu = nj + sum(offsets[name][1] for name in self.actuators)
        self.S_tau = np.zeros((self.nv, self.nu))
        self.S_tau[self.joints, np.arange(nj)] = 1.0
        self.S_act = np.zeros((self.n_active, self.nu))
        col = nj
        for name in self.actuators:
            start, size = offsets[name]
            self.S_act[start:start + size, col:col + size] = np.eye(size)
            col += size
        self.control_names = [robot.q_names[j] for j in self.joints] + \
            [name if offsets[name][1] == 1 else f"{name}[{i}]" for name in self.actuators
             for i in range(offsets[name][1])]
        self._state = self.sim.reset()
        self._lin: StepLinearisation | None = None
        self._args = (robot, list(self.sim.setup.surfaces), dt, self.n_steps, list(self.joints), list(self.actuators),
                      list(added_actuators), engine)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # a copy (a simulator's per-state controller copy, a pickled State) is a new plant of the same arguments:
        # the engine it steps is not copied
        return _new_plant, self._args

    # -- the manifold ---------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """Size of a state ``(q, v)``."""
        return self.nq + self.nv

    @property
    def ndx(self) -> int:
        """Size of a state's tangent ``(δq, δv)``."""
        return 2 * self.nv

    def state(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``x = (q, v)``."""
        return np.concatenate([np.asarray(q, dtype=float), np.asarray(v, dtype=float)])

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q, v)`` of ``x`` (copies)."""
        x = np.asarray(x, dtype=float)
        return x[:self.nq].copy(), x[self.nq:].copy()

    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x ⊕ dx``: ``(q ⊕ δq, v + δv)``."""
        q, v = self.split(x)
        return self.state(pin.integrate(self.robot.model, q, dx[:self.nv]), v + dx[self.nv:])

    def difference(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """``x1 ⊖ x0`` (the tangent at ``x0`` that integrates to ``x1``)."""
        q0, v0 = self.split(x0)
        q1, v1 = self.split(x1)
        return np.concatenate([pin.difference(self.robot.model, q0, q1), v1 - v0])

    # -- controls -------------------------------------------------------------------------------------
    def command(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The held command of ``u``: ``tau_cmd`` (nv) and the flat active-actuator commands."""
        u = np.asarray(u, dtype=float)
        return self.S_tau @ u, self.S_act @ u

    def control_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of ``u``: the joints' URDF effort limits (an actuator's command is unbounded)."""
        effort = np.asarray(self.robot.model.effortLimit, dtype=float)
        upper = np.concatenate([effort[self.joints], np.full(self.nu - len(self.joints), np.inf)])
        upper = np.where(np.isfinite(upper) & (upper < 1e300), upper, np.inf)
        return -upper, upper

    @property
    def linearisation(self) -> StepLinearisation:
        """The step's linearisation the derivatives chain (built at first use; native when the setup has one)."""
        if self._lin is None:
            self._lin = StepLinearisation(self.sim.setup)
        return self._lin

    @linearisation.setter
    def linearisation(self, lin: StepLinearisation) -> None:
        self._lin = lin

    # -- the node -------------------------------------------------------------------------------------
    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f(x, u)``: ``n_steps`` steps of the engine from ``x`` with ``u`` held.

        Raises:
            SimulationDiverged: the engine's divergence checks stopped the node.
        """
        q, v = self.split(x)
        state = self._state
        state.q, state.v = q, v
        tau, active = self.command(u)
        core = state.core
        core.tau_cmd = tau
        core.active_cmd = active
        self.sim.step(state, self.n_steps)
        return self.state(state.q, state.v)

    def derivatives(self, x: np.ndarray, u: np.ndarray) -> NodeDerivatives:
        """``f(x, u)`` and ``F_x``, ``F_u`` chained from the single-step Jacobians (module docstring).

        By :meth:`fbmm.step_jacobian.StepLinearisation.node`: on the native engine's linearisation (one C++ call a
        node) when the setup has one, else the Python one; ``x_next`` equals :meth:`step` to rounding (tested).
        """
        q, v = self.split(x)
        tau, active = self.command(u)
        q, v, fx, fu, friction = self.linearisation.node(q, v, tau, active, 0.0, self.n_steps)  # finite, or raises
        return NodeDerivatives(self.state(q, v), fx, fu @ np.vstack([self.S_tau, self.S_act]), friction)
