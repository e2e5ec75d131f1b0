r"""Controllers that follow plans of :mod:`fbmm.ocp` (issue 30; docs/STUDIES.md §8).

* :class:`Planned`: a solved plan's feed-forward plus the solver's local feedback,
  ``u = u_k − K_k (x̂ ⊖ x_k)``, with ``x̂ = (q, v)`` measured and ``(x_k, u_k, K_k)`` the node whose interval holds
  ``t`` (between node starts the reference state is interpolated on the manifold). Past the plan's last node it
  holds the last node's feed-forward with feedback on the final state.
* :class:`MPC`: re-plans every ``replan_period`` from the measured state over ``horizon`` nodes, warm-started by
  the last plan shifted in time and rolled out from the measurement under that plan's own feedback (so the guess
  is dynamically feasible and FDDP's iterates stay so; where the rollout leaves the model's physics, the last
  plan's own nodes for the rest, whose gaps the solver closes), and applies the new plan as :class:`Planned` does.

**Non-convergence** (the policy, documented in docs/STUDIES.md §8): a solve is *usable* when it converged, or
stopped at the iteration limit with a feasible plan of finite cost (:attr:`fbmm.ocp.solver.Plan.usable`). An
unusable solve is reported (``info.mpc_status`` = 2) and the controller keeps following the last usable plan; if
that plan has run past its horizon, or there never was one, the ``fallback`` controller (e.g. SMIC, stepped
at every call so that its internal states are current) commands (``info.mpc_status`` = 3); with no fallback
that is a :class:`fbmm.SimulationError`, never a silent command. ``info.mpc_status`` is 0 for a converged solve,
1 for a usable one stopped at the iteration limit.

The controller sees only its :class:`fbmm.Measurement` (encoders and the base pose estimate: ``q``, ``v``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from fbmm.controller import Command, Measurement
from fbmm.errors import ParameterError, SimulationError
from fbmm.ocp.costs import ContactForce
from fbmm.ocp.plant import Plant
from fbmm.ocp.solver import SOLVERS, Plan, solve
from fbmm.robot import Robot
from fbmm.validation import check_integer, check_real

__all__ = ["Planned", "MPC", "MPC_STATUS"]

#: ``info.mpc_status`` codes.
MPC_STATUS = {"converged": 0.0, "max_iterations": 1.0, "held": 2.0, "fallback": 3.0}


def _multiple(name: str, value: Any, period: float, what: str) -> int:
    """``value`` [s] as a positive whole number of ``period`` s, or a :class:`ParameterError` naming it."""
    try:
        ratio = float(value) / period
    except (TypeError, ValueError):
        ratio = math.nan
    n = int(round(ratio)) if math.isfinite(ratio) else 0
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ParameterError(name, value, f"a positive multiple of {what} {period:g} s")
    return n


def _command(plant: Plant, u: np.ndarray, info: dict[str, Any]) -> Command:
    tau, flat = plant.command(u)
    active, offset = {}, 0
    for name, act in plant.sim.setup.actuators.items():
        if name in plant.actuators:
            active[name] = flat[offset:offset + act.size].copy()
        offset += act.size
    return Command(tau, active, info)


def _reference_info(reference: Any, t: float, info: dict[str, Any]) -> dict[str, Any]:
    if reference is not None:
        info["x_d"] = np.asarray(reference(t)[0], dtype=float).copy()
    return info


def plan_control(plant: Plant, plan: Plan, t: float, x: np.ndarray) -> tuple[np.ndarray, int]:
    """``u_k − K_k (x ⊖ x_ref(t))`` of ``plan`` at time ``t`` and state ``x``, and the node ``k``.

    Clipped to the joints' effort limits (:meth:`fbmm.ocp.Plant.control_limits`): BoxFDDP keeps ``u_k`` within
    them, the feedback term can leave them.
    """
    k = plan.node(t)
    frac = min(max((t - plan.t0) / plan.interval - k, 0.0), 1.0)
    ref = plant.integrate(plan.xs[k], frac * plant.difference(plan.xs[k], plan.xs[k + 1]))
    lower, upper = plant.control_limits()
    return np.clip(plan.us[k] - plan.K[k] @ plant.difference(ref, x), lower, upper), k


class Planned:
    """Follow ``plan`` of ``plant``: feed-forward plus the solver's feedback gains (module docstring).

    Args:
        plant: The plant the plan was solved on (its controls map to the command).
        plan: A solved :class:`~fbmm.ocp.solver.Plan`.
        planner: Instead of ``plant`` and ``plan``: ``robot -> (plant, plan)``, called at :meth:`reset` (the first
            control call of a run, which hands the controller its robot), so that building the controller costs
            nothing and holds no robot.
        reference: ``t -> (p, v, a)``, the task's desired EE position, logged as ``info.x_d`` (the world metrics of
            docs/design.md §7 compare the EE with it), or None.

    Each command logs the plan it follows: ``info.plan_node``, ``info.plan_status`` (the :data:`MPC_STATUS` code
    of its solve: 0 converged, 1 stopped at the iteration limit with its gaps closed), ``info.plan_iterations``
    and ``info.plan_solve_s``, so a run's result says how its plan was solved.

    Raises:
        ParameterError: neither a plant and a plan nor a planner.
        SimulationError: at :meth:`reset`, a plan that is not usable (:attr:`fbmm.ocp.solver.Plan.usable`: the
            solve failed, or stopped with its gaps open); it is never followed.
    """

    def __init__(self, plant: Plant | None = None, plan: Plan | None = None,
                 planner: Callable[[Robot], tuple[Plant, Plan]] | None = None, reference: Any = None) -> None:
        if (plant is None or plan is None) and planner is None:
            raise ParameterError("plan", plan, "a plant and its solved fbmm.ocp.solver.Plan, or a planner")
        self.plant, self.plan, self.planner, self.reference = plant, plan, planner, reference

    def __repr__(self) -> str:
        if self.plan is None:
            return "Planned(solved at the first control call)"
        return (f"Planned({len(self.plan.us)} nodes of {self.plan.interval:g} s from t = {self.plan.t0:g} s, "
                f"status {self.plan.status!r})")

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Solve the plan if it was left to the planner (the plan is fixed afterwards)."""
        if self.plan is None and self.planner is not None:
            self.plant, self.plan = self.planner(robot)
        if self.plan is not None and not self.plan.usable:
            raise SimulationError(f"Planned: the plan is not usable (status {self.plan.status!r}, gap "
                                  f"{self.plan.gap:.3g}: {self.plan.message or 'no message'}); it is not followed")

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The plan's command at ``t`` from the measured ``(q, v)``."""
        if self.plan is None or self.plant is None:
            raise SimulationError("Planned was called before reset (its plan is solved there)")
        x = self.plant.state(measurement.q, measurement.v)
        u, k = plan_control(self.plant, self.plan, t, x)
        return _command(self.plant, u, _reference_info(self.reference, t, {
            "plan_node": float(k), "plan_status": MPC_STATUS.get(self.plan.status, -1.0),
            "plan_iterations": float(self.plan.iterations), "plan_solve_s": float(self.plan.seconds)}))


class MPC:
    """Model-predictive control on ``plant``: re-plan from the measurement, warm-started (module docstring).

    Args:
        plant: The planning plant (its interval is the nodes').
        running, terminal: The costs (:class:`fbmm.ocp.Costs`).
        horizon: Nodes per plan, an integer >= 1.
        control_period: The simulator's control period [s] (the controller is called at it); the plant's interval
            must be a positive multiple of it.
        replan_period: Time between re-plans [s], a positive multiple of ``control_period``.
        max_iterations: Solver iterations per re-plan.
        solver: ``"fddp"`` or ``"boxfddp"`` (the joints' effort limits).
        warm_start: A plan to start from (e.g. a trajectory optimisation's); default: the measured state held
            with zero controls.
        fallback: The controller that commands when there is no usable plan (stepped at every call), or None.
        guess: The controls of the first solve's guess when there is no warm start (default zeros; e.g. the
            torques that hold the start pose).
        reference: As :class:`Planned`'s (``info.x_d``).
        build: Instead of ``plant``, ``running``, ``terminal`` (None): ``robot -> (plant, running, terminal,
            guess)``, called at :meth:`reset` (which hands the controller its robot); the plant's interval is then
            checked there.
        force_integral: Integral action on the contact force [1/s], 0 (the default) for none. The costs'
            :class:`fbmm.ocp.ContactForce` terms then plan for ``F_d + I``, ``dI/dt = force_integral · (F_d − f)``
            with ``f`` the normal force the measurement's sensor reads on the term's surface, integrated at every
            call while that surface reads contact and held otherwise; ``|I| <= F_d`` (anti-windup). A plan trades
            the force against the EE position on the same row, so without it the force settles off by that
            balance (docs/STUDIES.md §8); ``info.mpc_force_offset`` logs ``I``.

    Raises:
        ParameterError: a horizon < 1, a period that is not a multiple of the control period, an unknown solver,
            a negative or non-finite ``force_integral``.
    """

    def __init__(self, plant: Plant | None, running: Any, terminal: Any, horizon: int, control_period: float,
                 replan_period: float, *, max_iterations: int = 2, solver: str = "boxfddp",
                 warm_start: Plan | None = None, fallback: Any = None, guess: Any = None,
                 build: Callable[[Robot], tuple[Plant, Any, Any, Any]] | None = None, reference: Any = None,
                 force_integral: float = 0.0) -> None:
        if plant is None and build is None:
            raise ParameterError("plant", plant, "a fbmm.ocp.Plant, or build=robot -> (plant, running, terminal, "
                                 "guess)")
        self.build, self.reference = build, reference
        self.horizon = check_integer("horizon", horizon, 1, "an integer >= 1 (nodes)")
        self.control_period = check_real("control_period", control_period, "a positive number of seconds",
                                         lambda x: x > 0.0)
        self.replan_every = _multiple("replan_period", replan_period, self.control_period, "the control period")
        self.max_iterations = check_integer("max_iterations", max_iterations, 1)
        if solver not in SOLVERS:
            raise ParameterError("solver", solver, f"one of {list(SOLVERS)}")
        self.solver = solver
        self.force_integral = check_real("force_integral", force_integral, "a finite gain >= 0 [1/s] (0: none)",
                                         lambda x: x >= 0.0)
        self.force_offset = 0.0
        self.warm_start = warm_start
        self.fallback = fallback
        self.plant: Plant = None  # type: ignore[assignment]  # set by _bind (here, or at reset with build)
        if plant is not None:
            self._bind(plant, running, terminal, guess)
        self.plan: Plan | None = None
        self._status = MPC_STATUS["held"]
        self.calls = 0
        self.log: list[dict[str, float]] = []

    def _bind(self, plant: Plant, running: Any, terminal: Any, guess: Any) -> None:
        _multiple("plant.interval", plant.interval, self.control_period, "the control period")
        self.plant, self.running, self.terminal = plant, running, terminal
        self.guess = np.zeros(plant.nu) if guess is None else np.asarray(guess, dtype=float).reshape(plant.nu)
        self._force_terms = [(c, c.desired) for costs in (running, terminal) for c in getattr(costs, "terms", ())
                             if isinstance(c, ContactForce)]

    def __repr__(self) -> str:
        if self.plant is None:
            return (f"MPC(horizon={self.horizon} nodes, replan every {self.replan_every * self.control_period:g} s, "
                    f"{self.solver}, {self.max_iterations} iterations; its plant built at reset)")
        return (f"MPC(horizon={self.horizon} x {self.plant.interval:g} s, replan every "
                f"{self.replan_every * self.control_period:g} s, {self.solver}, {self.max_iterations} iterations)")

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Forget the plans (the warm start is kept); reset the fallback; build the plant if it was left to build."""
        if self.build is not None:
            self._bind(*self.build(robot))
        self.plan, self.calls, self.log, self._status = None, 0, [], MPC_STATUS["held"]
        self._integrate_force(None)  # the offset back to zero, the terms to their own F_d
        if self.fallback is not None:
            self.fallback.reset(robot, measurement)

    def _guess(self, t0: float, x: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """An initial guess from ``x`` at ``t0``.

        The last plan (or the warm start) followed with its own feedback, its last node held past its end: a
        feasible guess. If that rollout leaves the model's physics at some node (a plant far off the model puts
        the measurement where the plan's gains throw the model out), the rollout up to that node and then the
        last plan's own nodes and controls, shifted to the times they were planned for (an infeasible guess
        whose gaps the solver closes; the usual warm start of an MPC). With no plan, the constant controls
        ``guess`` (the measured state held where their rollout fails).
        """
        prev = self.plan if self.plan is not None else self.warm_start
        plant = self.plant
        xs, us = [x], []
        for k in range(self.horizon):
            t = t0 + k * plant.interval
            u = plan_control(plant, prev, t, xs[-1])[0] if prev is not None else self.guess.copy()
            try:
                xs.append(plant.step(xs[-1], u))
            except SimulationError:
                if prev is None:
                    return [x] * (self.horizon + 1), [self.guess.copy()] * self.horizon
                for j in range(k, self.horizon):  # the last plan's nodes from here on, held past its end
                    node = prev.node(t0 + j * plant.interval)
                    us.append(np.array(prev.us[node]))
                    xs.append(np.array(prev.xs[min(node + 1, len(prev.xs) - 1)]))
                return xs, us
            us.append(u)
        return xs, us

    def _integrate_force(self, measurement: Measurement | None) -> None:
        """One control period of the force's integral action (``force_integral``); None resets it."""
        if measurement is None:
            self.force_offset = 0.0
        elif self.force_integral > 0.0 and self._force_terms:
            term, desired = self._force_terms[0]
            f = term.measured(measurement)
            if f is not None:
                bound = abs(desired)
                self.force_offset = min(max(self.force_offset + self.force_integral * self.control_period
                                            * (desired - f), -bound), bound)
        for term, desired in self._force_terms:
            term.desired = desired + self.force_offset

    def _replan(self, t: float, x: np.ndarray) -> Plan:
        xs, us = self._guess(t, x)
        return solve(self.plant, x, self.running, self.terminal, self.horizon, t, xs=xs, us=us,
                     max_iterations=self.max_iterations, solver=self.solver)

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """The current plan's command; re-plans first every ``replan_period``."""
        plant = self.plant
        x = plant.state(measurement.q, measurement.v)
        fallback_cmd = self.fallback(t, measurement) if self.fallback is not None else None
        if self.force_integral > 0.0:
            self._integrate_force(measurement)
        if self.calls % self.replan_every == 0:
            new = self._replan(t, x)
            status = MPC_STATUS["converged"] if new.status == "converged" else MPC_STATUS["max_iterations"]
            if new.usable:
                self.plan = new
            else:
                status = MPC_STATUS["held"]
            self.log.append({"t": t, "status": status, "iterations": float(new.iterations),
                             "seconds": new.seconds, "cost": new.cost})
            self._status = status
            info: dict[str, Any] = {"mpc_iterations": float(new.iterations), "mpc_solve_s": new.seconds}
        else:
            info = {"mpc_iterations": 0.0, "mpc_solve_s": 0.0}
        self.calls += 1
        plan = self.plan
        if plan is None or t >= plan.t0 + len(plan.us) * plan.interval:
            if fallback_cmd is None:
                raise SimulationError(f"MPC has no usable plan at t = {t:g} s (the last solve: status "
                                      f"{self.log[-1]['status'] if self.log else 'none'}) and no fallback "
                                      "controller (controllers.MPC(..., fallback=...))")
            return Command(fallback_cmd.tau, fallback_cmd.active, _reference_info(
                self.reference, t, {**info, "mpc_status": MPC_STATUS["fallback"], "plan_node": -1.0}))
        u, k = plan_control(plant, plan, t, x)
        if self.force_integral > 0.0:
            info["mpc_force_offset"] = self.force_offset
        return _command(plant, u, _reference_info(self.reference, t, {**info, "mpc_status": self._status,
                                                                      "plan_node": float(k)}))
