r"""Plans: a horizon of :class:`~fbmm.ocp.plant.Plant` nodes solved by crocoddyl's FDDP / BoxFDDP (issue 30).

crocoddyl (the optional extra ``ocp``) is used for its **solvers only**. Its Pinocchio-based models are compiled
against another libpinocchio than the ``pin`` fbmm is built on, and compute wrong dynamics there (issue 30: the
free-dynamics model drops gravity); its solvers and the abstract action-model interface do not touch
Pinocchio's types. So each node is a Python :class:`ActionModel` (``crocoddyl.ActionModelAbstract``) whose
``calc`` is the plant's step (the engine's) with the running cost, and whose ``calcDiff`` is the plant's chained
step Jacobian with the cost's Gauss–Newton derivatives; the state manifold is :class:`StateManifold`, Pinocchio's
``integrate`` / ``difference`` and their Jacobians on fbmm's own model.

A solve returns a :class:`Plan`: the node states and controls, the solver's feedback gains (``u = u_k −
K_k (x ⊖ x_k)``), the cost, the iterations, and a **status**: ``"converged"`` (the solver's stopping test met),
``"max_iterations"`` (stopped at the iteration limit; the plan is the last accepted iterate, dynamically feasible
only if its gaps are closed, :attr:`Plan.feasible`) or ``"failed"`` (the solver raised, or the plan holds
non-finite numbers). What a controller does with each status is its policy (:class:`controllers.MPC`).
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError, SimulationError
from fbmm.validation import check_integer

try:
    import crocoddyl
except ImportError:  # pragma: no cover - the optional extra
    crocoddyl = None

__all__ = ["ActionModel", "StateManifold", "Plan", "solve", "require_crocoddyl", "SOLVERS"]

#: The solvers a plan may use: crocoddyl's FDDP, and BoxFDDP (the control bounds of the plant's joints).
SOLVERS = ("fddp", "boxfddp")
#: Cost of a node whose step the engine refused (divergence): the line search rejects the trial.
DIVERGED_COST = 1e30


def require_crocoddyl() -> Any:
    """The crocoddyl module, or a :class:`ParameterError` saying how to install it."""
    if crocoddyl is None:
        raise ParameterError("solver", "crocoddyl", "crocoddyl installed: pip install 'fbmm[ocp]'")
    return crocoddyl


def _state_base() -> type:
    return crocoddyl.StateAbstract if crocoddyl is not None else object


def _action_base() -> type:
    return crocoddyl.ActionModelAbstract if crocoddyl is not None else object


class StateManifold(_state_base()):  # type: ignore[misc]
    """``x = (q, v)`` on fbmm's Pinocchio model: ``x ⊕ dx = (q ⊕ δq, v + δv)``, ``x1 ⊖ x0``, their Jacobians.

    Args:
        model: fbmm's ``pinocchio.Model`` (the ``pin`` fbmm is built on, never crocoddyl's).
    """

    def __init__(self, model: pin.Model) -> None:
        super().__init__(model.nq + model.nv, 2 * model.nv)
        self.model = model

    def zero(self) -> np.ndarray:
        """The neutral configuration at rest."""
        return np.concatenate([pin.neutral(self.model), np.zeros(self.model.nv)])

    def rand(self) -> np.ndarray:
        """A random configuration and velocity."""
        return np.concatenate([pin.randomConfiguration(self.model), np.random.rand(self.model.nv)])

    def diff(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """``x1 ⊖ x0``."""
        nq = self.model.nq
        return np.concatenate([pin.difference(self.model, x0[:nq], x1[:nq]), x1[nq:] - x0[nq:]])

    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x ⊕ dx``."""
        nq, nv = self.model.nq, self.model.nv
        return np.concatenate([pin.integrate(self.model, x[:nq], dx[:nv]), x[nq:] + dx[nv:]])

    def _blocks(self, dq: np.ndarray, sign: float) -> np.ndarray:
        nv = self.model.nv
        out = np.zeros((2 * nv, 2 * nv))
        out[:nv, :nv] = dq
        out[nv:, nv:] = sign * np.eye(nv)
        return out

    def Jdiff(self, x0: np.ndarray, x1: np.ndarray, firstsecond: Any = None) -> list[np.ndarray]:  # noqa: N802
        """``[∂(x1 ⊖ x0)/∂x0, ∂(x1 ⊖ x0)/∂x1]`` (both, whatever ``firstsecond`` asks)."""
        nq = self.model.nq
        q0, q1 = x0[:nq], x1[:nq]
        j0 = self._blocks(pin.dDifference(self.model, q0, q1, pin.ArgumentPosition.ARG0), -1.0)
        j1 = self._blocks(pin.dDifference(self.model, q0, q1, pin.ArgumentPosition.ARG1), 1.0)
        return [j0, j1]

    def Jintegrate(self, x: np.ndarray, dx: np.ndarray, firstsecond: Any = None) -> list[np.ndarray]:  # noqa: N802
        """``[∂(x ⊕ dx)/∂x, ∂(x ⊕ dx)/∂dx]`` (both, whatever ``firstsecond`` asks)."""
        nq, nv = self.model.nq, self.model.nv
        q, dq = x[:nq], dx[:nv]
        j0 = self._blocks(pin.dIntegrate(self.model, q, dq, pin.ArgumentPosition.ARG0), 1.0)
        j1 = self._blocks(pin.dIntegrate(self.model, q, dq, pin.ArgumentPosition.ARG1), 1.0)
        return [j0, j1]

    def JintegrateTransport(self, x: np.ndarray, dx: np.ndarray, jin: np.ndarray,  # noqa: N802
                            firstsecond: Any = None) -> np.ndarray:
        """``jin`` transported from the tangent at ``x ⊕ dx`` to the one at ``x``."""
        nq, nv = self.model.nq, self.model.nv
        arg = pin.ArgumentPosition.ARG1 if str(firstsecond).endswith("second") else pin.ArgumentPosition.ARG0
        out = np.array(jin, dtype=float, copy=True)
        out[:nv] = pin.dIntegrateTransport(self.model, x[:nq], dx[:nv], np.asarray(jin[:nv]), arg)
        return out


class ActionModel(_action_base()):  # type: ignore[misc]
    """One node for crocoddyl: the plant's step and its derivatives, the cost at the node's time.

    Args:
        plant: The dynamics (:class:`~fbmm.ocp.plant.Plant`, or any object with its ``step``, ``derivatives``,
            ``nu``, ``robot.model`` / ``state_manifold``).
        costs: The node's cost (:class:`~fbmm.ocp.costs.Costs`, or any object with its ``evaluate``).
        t: The node's start time [s].
        terminal: A terminal node (no control; ``calc`` is the cost alone).
        bounds: ``(u_lb, u_ub)`` for BoxFDDP, or None.
    """

    def __init__(self, plant: Any, state: Any, costs: Any, t: float, terminal: bool = False,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        super().__init__(state, plant.nu, 0)
        # crocoddyl's C++ side keeps each Python model alive (a cycle Python's collector cannot see): the model
        # holds its plant and costs weakly, so that what it leaks is its own few fields, not the plant's engine
        self._plant, self._costs = weakref.ref(plant), (weakref.ref(costs) if costs is not None else None)
        self.t, self.terminal = float(t), terminal
        self.diverged = False
        self.error: str | None = None
        if bounds is not None:
            lb, ub = (np.where(np.isfinite(b), b, np.sign(b) * 1e12) for b in bounds)
            self.u_lb, self.u_ub = lb, ub

    @property
    def plant(self) -> Any:
        """The plant (held weakly)."""
        return self._plant()

    @property
    def costs(self) -> Any:
        """The costs (held weakly), or None."""
        return self._costs() if self._costs is not None else None

    def calc(self, data: Any, x: np.ndarray, u: np.ndarray | None = None) -> None:
        """The node's next state (the plant's step) and cost; the cost alone at a terminal node.

        Nothing raises out of it (an exception crossing crocoddyl's C++ aborts the process): a step the engine
        refuses costs :data:`DIVERGED_COST` (the line search rejects it); any other exception is kept in
        :attr:`error` (as text) and makes the solve ``"failed"``.
        """
        try:
            self._calc(data, x, u)
        except Exception as exc:  # noqa: BLE001 - see the docstring
            self.error = self.error or f"{type(exc).__name__}: {exc}"  # not the exception: its frames hold the plant
            data.xnext[:] = x
            data.cost = DIVERGED_COST

    def _calc(self, data: Any, x: np.ndarray, u: np.ndarray | None) -> None:
        if u is None or self.terminal:
            data.cost = self.costs.evaluate(x, np.zeros(self.plant.nu), self.t)[0] if self.costs else 0.0
            data.xnext[:] = x
            return
        try:
            data.xnext[:] = self.plant.step(x, u)
        except SimulationError:
            data.xnext[:] = x
            data.cost = DIVERGED_COST
            self.diverged = True
            return
        data.cost = self.costs.evaluate(x, u, self.t)[0] if self.costs else 0.0

    def calcDiff(self, data: Any, x: np.ndarray, u: np.ndarray | None = None) -> None:  # noqa: N802
        """The plant's ``F_x``, ``F_u`` and the cost's Gauss-Newton derivatives (an exception: as :meth:`calc`)."""
        try:
            self._calc_diff(data, x, u)
        except Exception as exc:  # noqa: BLE001 - see calc
            self.error = self.error or f"{type(exc).__name__}: {exc}"

    def _calc_diff(self, data: Any, x: np.ndarray, u: np.ndarray | None) -> None:
        terminal = u is None or self.terminal
        uu = np.zeros(self.plant.nu) if terminal else np.asarray(u)
        if self.costs:
            _, r, rx, ru = self.costs.evaluate(x, uu, self.t, derivatives=True)
            data.Lx[:] = rx.T @ r
            data.Lxx[:, :] = rx.T @ rx
            if not terminal:
                data.Lu[:] = ru.T @ r
                data.Luu[:, :] = ru.T @ ru
                data.Lxu[:, :] = rx.T @ ru
        if terminal:
            return
        d = self.plant.derivatives(x, uu)
        data.Fx[:, :] = d.Fx
        data.Fu[:, :] = d.Fu


@dataclass
class Plan:
    """A solved horizon.

    Attributes:
        t0: Time of the first node [s]. interval: The nodes' interval [s].
        xs: Node states (N + 1, nx). us: Node controls (N, nu). K: Feedback gains (N, nu, ndx).
        status: ``"converged"``, ``"max_iterations"`` or ``"failed"`` (module docstring).
        iterations: Solver iterations. cost: The plan's cost. gap: The largest dynamic gap ‖f(x_k, u_k) ⊖
            x_{k+1}‖∞ left (0 for a feasible plan). seconds: Wall time of the solve [s].
    """

    t0: float
    interval: float
    xs: np.ndarray
    us: np.ndarray
    K: np.ndarray
    status: str
    iterations: int
    cost: float
    gap: float
    seconds: float
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """Whether the plan's nodes follow the dynamics (gaps below 1e-9)."""
        return bool(self.gap < 1e-9)

    @property
    def usable(self) -> bool:
        """Whether a controller may apply it: converged, or stopped at the limit with its gaps closed."""
        return self.status == "converged" or (self.status == "max_iterations" and self.feasible)

    def node(self, t: float) -> int:
        """The node whose interval holds time ``t`` (clamped to the horizon)."""
        k = int(np.floor((t - self.t0) / self.interval + 1e-9))
        return min(max(k, 0), len(self.us) - 1)


def solve(plant: Any, x0: np.ndarray, running: Any, terminal: Any, horizon: int, t0: float = 0.0, *,
          xs: Sequence[np.ndarray] | None = None, us: Sequence[np.ndarray] | None = None, max_iterations: int = 20,
          solver: str = "boxfddp", threshold: float = 1e-9, state: Any = None) -> Plan:
    """Solve ``horizon`` nodes of ``plant`` from ``x0`` (node k at ``t0 + k·interval``).

    Args:
        plant: The dynamics (:class:`~fbmm.ocp.plant.Plant`).
        x0: The start state (nx).
        running, terminal: The running and terminal costs (:class:`~fbmm.ocp.costs.Costs`; None for none).
        horizon: Nodes, an integer >= 1.
        xs, us: A warm start (N + 1 states, N controls); default: ``x0`` held, zero controls.
        max_iterations: Solver iterations, >= 1.
        solver: ``"fddp"`` or ``"boxfddp"`` (the joints' effort limits, :meth:`Plant.control_limits`).
        threshold: The solver's stopping threshold (crocoddyl's ``th_stop``).
        state: The crocoddyl state (default :class:`StateManifold` of the plant's model).

    Raises:
        ParameterError: a horizon < 1, max_iterations < 1, an unknown solver, crocoddyl missing.
    """
    croc = require_crocoddyl()
    horizon = check_integer("horizon", horizon, 1, "an integer >= 1 (nodes)")
    max_iterations = check_integer("max_iterations", max_iterations, 1)
    if solver not in SOLVERS:
        raise ParameterError("solver", solver, f"one of {list(SOLVERS)}")
    if state is None:
        state = StateManifold(plant.robot.model)
    interval = float(plant.interval)
    bounds = plant.control_limits() if solver == "boxfddp" else None
    models = [ActionModel(plant, state, running, t0 + k * interval, bounds=bounds) for k in range(horizon)]
    term = ActionModel(plant, state, terminal, t0 + horizon * interval, terminal=True)
    x0 = np.asarray(x0, dtype=float)
    problem = croc.ShootingProblem(x0, models, term)
    sol = croc.SolverBoxFDDP(problem) if solver == "boxfddp" else croc.SolverFDDP(problem)
    sol.th_stop = float(threshold)
    init_xs = [x0.copy() for _ in range(horizon + 1)] if xs is None else [np.asarray(x, dtype=float) for x in xs]
    init_us = [np.zeros(plant.nu) for _ in range(horizon)] if us is None else [np.asarray(u, dtype=float)
                                                                              for u in us]
    init_xs[0] = x0.copy()
    start = time.perf_counter()
    message = ""
    try:
        converged = bool(sol.solve(init_xs, init_us, max_iterations, False))
        status = "converged" if converged else "max_iterations"
    except Exception as exc:  # noqa: BLE001 - whatever the solver or a node raised is the plan's failure
        status, message = "failed", f"{type(exc).__name__}: {exc}"
    seconds = time.perf_counter() - start
    out_xs, out_us = np.array(sol.xs), np.array(sol.us)
    gains = np.array(sol.K) if len(sol.K) else np.zeros((horizon, plant.nu, state.ndx))
    gap = max((float(np.max(np.abs(f))) for f in sol.fs), default=0.0) if len(sol.fs) else 0.0
    if status != "failed" and not (np.all(np.isfinite(out_xs)) and np.all(np.isfinite(out_us))
                                   and np.all(np.isfinite(gains))):
        status, message = "failed", "the solver returned non-finite numbers"
    errors = [m.error for m in [*models, term] if m.error is not None]
    if status != "failed" and errors:
        status, message = "failed", f"a node raised {errors[0]}"
    if status != "failed" and any(m.diverged for m in models) and sol.cost >= DIVERGED_COST:
        status, message = "failed", "a node of the plan diverged in the engine"
    return Plan(float(t0), interval, out_xs, out_us, gains, status, int(sol.iter), float(sol.cost), gap, seconds,
                message)
