"""The scenario controllers ``planned`` and ``mpc`` (issue 30; docs/STUDIES.md §8).

Both plan on :class:`fbmm.ocp.Plant` of the scenario's own robot and surface (the model the controller plans with
is the plant's, unless a study hands it another) with the scenario's task as costs:

* the EE's world position on the scenario's trajectory (its task rows), :data:`WEIGHTS` ``position``;
* the surface's normal force about the scenario's desired force, ``force``;
* the flexible coordinates' velocities, ``vibration``, and their deflection from quasi-static,
  :data:`DEFLECTION_WEIGHTS` (:class:`fbmm.ocp.BaseDeflection`);
* the joint commands about the torques that hold the start pose (gravity at ``q0``), ``effort`` (:data:`EFFORT`
  ``"static"``: about the torques that hold the present pose against gravity and the surface's present force,
  :class:`fbmm.ocp.StaticEffort`);
* the same position and vibration terms at the terminal node; the joints' URDF effort limits as BoxFDDP's bounds.

``planned`` is a trajectory optimisation of the whole run, warm-started by the scenario's own SMIC run at the
plan's interval (a feasible guess: that run holds each command for one interval, as the plan's nodes do);
``mpc`` re-plans every :data:`MPC_SETTINGS` ``replan_period`` over one period of the scenario's slowest base mode
(:data:`MPC_HORIZON_S`), with the scenario's SMIC
(and vibration control) as the fallback of the non-convergence policy (:mod:`controllers.planned`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm
from controllers.avee import avee_actuator
from controllers.planned import MPC, Planned
from fbmm.ocp import (
    BaseDeflection,
    BaseVibration,
    ContactForce,
    Costs,
    EEPosition,
    Effort,
    Plant,
    Posture,
    StaticEffort,
)
from fbmm.ocp.solver import Plan, solve

__all__ = ["Task", "task_of", "WEIGHTS", "DEFLECTION_WEIGHTS", "EFFORT", "EFFORT_REFERENCES", "MPC_SETTINGS",
           "MPC_HORIZON_S", "mpc_settings", "PLAN_SETTINGS", "plant_of", "task_costs", "hold_torques", "build_mpc",
           "build_planned", "plan_scenario", "smic_guess", "with_planner", "drive_reference"]

#: Cost weights, each with the scale it stands for. The two task terms weigh the reciprocal of the task's tolerance
#: (Bryson's rule; issue 30's targets): 1 mm of EE error ≙ 1 (``position`` 1e3 /m, the path's 1 mm RMS) and 0.05 N of
#: contact force error ≙ 1 (``force`` 20 /N, the steady force's 0.05 N; before 0.3 it was 1 /N, the roof's 1 mm of
#: penetration, which left +0.086 N on the spatial circle: docs/STUDIES.md §8 measures 1, 10 and 20). 10 mm/s of
#: flexible-coordinate velocity ≙ 1 (``vibration`` 1e2 s/m, about the 3.4 Hz planar base mode's speed at
#: 0.5 mm); 10 N·m of command off the holding torques ≙ 1 mm (``effort`` 0.1 /(N·m)); 10 mm (or 10 mrad) of the
#: drive's excursion from the vehicle's path ≙ 1 mm (``drive`` 1e2 /m or /rad on ``robot.base``): a manipulator on
#: a vehicle paints the wall from where the vehicle stands, as SMIC's redundancy resolution keeps it. Off (0), the
#: plans drive the vehicle to place the arm (docs/STUDIES.md §8 measures both).
WEIGHTS: dict[str, Any] = {"position": 1e3, "force": 20.0, "vibration": 1e2, "effort": 1e-1, "drive": 1e2,
                           "deflection": None}
#: The base-deflection term's weight [1/m, 1/rad] by scenario (``WEIGHTS["deflection"]`` None): Bryson's rule on
#: issue 30's vibration target of the scenario, which is what docs/design.md §7's metric measures (the suspension
#: points' heights about the quasi-static equilibrium): planar ½ of SMIC alone's 0.216 mm, 0.108 mm; spatial
#: 1.08 mm. A scenario not listed has no such term. (Before 0.3 there was none: the base was weighed by its
#: velocities alone; docs/STUDIES.md §8 measures both.)
DEFLECTION_WEIGHTS = {"planar": 1.0 / 0.108e-3, "spatial": 1.0 / 1.08e-3}
#: The effort term's reference: ``"start"``, the torques that hold the start pose (gravity at ``q0``: in contact it
#: charges the torques of the desired force itself, which the plans trade against that force); ``"static"``, the
#: torques that hold the present pose against gravity and the surface's present normal force
#: (:class:`fbmm.ocp.StaticEffort`). docs/STUDIES.md §8 measures both at the force weight of 1 /N: on the planar
#: roof ``"static"`` removes the steady force error (−0.0066 N → 0.000 N), on the spatial circle it leaves the
#: force's (+0.077 N) and lets the base vibrate more (1.49 mm against 0.94 mm), so the published runs keep
#: ``"start"``.
EFFORT = "start"
EFFORT_REFERENCES = ("static", "start")
#: MPC: engine steps per node (10 ms at dt = 1 ms), nodes per plan for a scenario :data:`MPC_HORIZON_S` does not
#: list (0.3 s), time between re-plans, solver iterations per re-plan, the force's integral action [1/s] (none: the
#: published runs; STUDIES §8 measures 2 /s), the effort term's reference (:data:`EFFORT`), the active actuators
#: the plans command besides the joints (none in the published runs; None: the scenario's vibration control's,
#: ``"avcb"`` or ``"avee"``, if it has one; STUDIES §8 measures both on the planar roof).
MPC_SETTINGS: dict[str, Any] = {"n_steps": 10, "horizon": 30, "replan_period": 0.05, "max_iterations": 2,
                                "force_integral": 0.0, "effort": EFFORT, "actuators": ()}
#: The MPC's horizon [s] by scenario: one period of the scenario's slowest base mode, so that a plan sees a whole
#: cycle of the vibration it damps (planar: the 3.4 Hz heave, 0.3 s; spatial: the 0.94 Hz roll of docs/STUDIES.md
#: §1, 1.06 s). The rule was the planar MPC's from the start; the spatial one could afford it once the node's
#: derivatives were native (STUDIES §8 measures the spatial MPC at 0.3 s, 0.6 s and 1.06 s).
MPC_HORIZON_S = {"planar": 0.3, "spatial": 1.06}
#: Trajectory optimisation: engine steps per node, solver iterations, the effort term's reference.
PLAN_SETTINGS: dict[str, Any] = {"n_steps": 10, "max_iterations": 30, "effort": EFFORT}


@dataclasses.dataclass
class Task:
    """What a planner takes of a scenario.

    Not its parameter table: a parameter that acts in no part of the plan leaves the built controller unchanged
    (tests/test_scenario_params.py holds it).
    """

    surface: fbmm.PlaneContact
    q0: np.ndarray
    v0: np.ndarray
    dt: float
    duration: float
    trajectory: Any
    task_rows: list[int]
    f_d: float
    controller: Any
    sensors: Any
    base_path: Any = None
    name: str = ""
    vibration: str = "none"
    added: list[Any] = dataclasses.field(default_factory=list)


def task_of(scenario: Any) -> Task:
    """The scenario's :class:`Task` (a Task is returned as it is)."""
    if isinstance(scenario, Task):
        return scenario
    return Task(scenario.surface, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                scenario.trajectory, list(scenario.task_rows), float(scenario.params["F_d"]), scenario.controller,
                scenario.sensors, scenario.base_path, scenario.name, scenario.vibration,
                avee_actuator(scenario.robot, [scenario.surface]))  # the EE actuator a scenario adds (its `actuators`)


def plant_of(scenario: Any, n_steps: int, robot: fbmm.Robot, surface: fbmm.PlaneContact | None = None,
             actuators: tuple[str, ...] = ()) -> Plant:
    """The plant of ``robot`` on the scenario's surface (or the model ``surface`` a study plans with).

    ``actuators``: the active actuators it commands besides the joints (``"avcb"``, the robot's; ``"avee"``, the
    scenario's EE actuator).
    """
    task = task_of(scenario)
    return Plant(robot, surface or task.surface, task.dt, n_steps, actuators=list(actuators),
                 added_actuators=task.added if "avee" in actuators else ())


def hold_torques(scenario: Any, plant: Plant) -> np.ndarray:
    """The effort term's reference: the commanded joints' gravity torques at the start pose.

    Zero for an active actuator: ``plant.nu`` values.
    """
    model = plant.robot.model
    hold = np.asarray(pin.computeGeneralizedGravity(model, model.createData(), task_of(scenario).q0))[plant.joints]
    return np.concatenate([hold, np.zeros(plant.nu - hold.size)])


def drive_reference(scenario: Any, t: float) -> np.ndarray:
    """The start configuration with the vehicle on its path at ``t``.

    The first drive coordinate follows the scenario's ``base_path`` where it has one (the planar vehicle's travel);
    else the start pose is held.
    """
    task = task_of(scenario)
    q = np.array(task.q0, dtype=float)
    if task.base_path is not None:
        q[0] = float(task.base_path(t)[0][0])
    return q


def task_costs(scenario: Any, plant: Plant, weights: dict[str, float] | None = None, effort: str = EFFORT
               ) -> tuple[Costs, Costs]:
    """The running and terminal costs of the scenario's task (module docstring).

    ``effort`` is the effort term's reference, one of :data:`EFFORT_REFERENCES`.
    """
    w = {**WEIGHTS, **(weights or {})}
    task = task_of(scenario)
    rows, f_d = task.task_rows, task.f_d
    deflection = w["deflection"] if w["deflection"] is not None else DEFLECTION_WEIGHTS.get(task.name, 0.0)
    if effort not in EFFORT_REFERENCES:
        raise fbmm.ParameterError("effort", effort, f"one of {', '.join(EFFORT_REFERENCES)}")
    effort_term = StaticEffort(w["effort"], plant.nu) if effort == "static" else \
        Effort(w["effort"], plant.nu, hold_torques(task, plant))
    terms = [EEPosition(task.trajectory, rows, w["position"]), ContactForce(f_d, weight=w["force"]),
             BaseVibration(w["vibration"]), effort_term]
    if w["drive"] > 0.0:
        terms.append(Posture(list(plant.robot.base), functools.partial(drive_reference, task), w["drive"]))
    if deflection > 0.0:
        terms.append(BaseDeflection(deflection))
    running = Costs(plant, terms)
    terminal = Costs(plant, [EEPosition(task.trajectory, rows, w["position"]), BaseVibration(w["vibration"])])
    return running, terminal


def smic_guess(scenario: Any, plant: Plant, duration: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A feasible guess: the scenario's SMIC run with its command held for one plan interval, at the nodes."""
    task = task_of(scenario)
    sim = fbmm.Simulator(plant.robot, task.surface, task.controller, task.sensors, task.dt, plant.interval)
    state = sim.reset(task.q0, task.v0)
    n = int(round(duration / plant.interval))
    xs, us = [plant.state(state.q, state.v)], []
    for _ in range(n):
        sim.step(state, 1)  # the controller's call of this node: its command is held for the node
        us.append(np.asarray(state.to_dict()["tau_cmd"])[plant.joints].copy())
        sim.step(state, plant.n_steps - 1)
        xs.append(plant.state(state.q, state.v))
    return xs, us


def plan_scenario(scenario: Any, plant: Plant, duration: float, max_iterations: int, effort: str | None = None
                  ) -> Plan:
    """The trajectory optimisation of the scenario over ``duration`` from its SMIC guess (module docstring)."""
    xs, us = smic_guess(scenario, plant, duration)
    running, terminal = task_costs(scenario, plant, effort=effort or PLAN_SETTINGS["effort"])
    return solve(plant, xs[0], running, terminal, len(us), 0.0, xs=xs, us=us, max_iterations=max_iterations)


def _planned(task: Task, duration: float, max_iterations: int, robot: fbmm.Robot) -> tuple[Plant, Plan]:
    plant = plant_of(task, PLAN_SETTINGS["n_steps"], robot)
    return plant, plan_scenario(task, plant, duration, max_iterations)


def build_planned(scenario: Any, *, max_iterations: int | None = None, duration: float | None = None) -> Planned:
    """``controllers.Planned`` of a trajectory optimisation of the scenario, solved at the run's first control call."""
    task = task_of(scenario)
    return Planned(planner=functools.partial(_planned, task, float(task.duration if duration is None else duration),
                                             max_iterations or PLAN_SETTINGS["max_iterations"]),
                   reference=task.trajectory)


def _mpc_parts(task: Task, n_steps: int, model: fbmm.Robot | None, surface: fbmm.PlaneContact | None,
               weights: dict[str, float] | None, effort: str, actuators: tuple[str, ...], robot: fbmm.Robot
               ) -> tuple[Plant, Costs, Costs, np.ndarray]:
    plant = plant_of(task, n_steps, model or robot, surface, actuators)
    running, terminal = task_costs(task, plant, weights, effort)
    return plant, running, terminal, hold_torques(task, plant)


def mpc_settings(scenario: Any, **settings: Any) -> dict[str, Any]:
    """:data:`MPC_SETTINGS` with the scenario's horizon (:data:`MPC_HORIZON_S`, in nodes), then ``settings``."""
    s = {**MPC_SETTINGS, **settings}
    if s["actuators"] is None:  # the scenario's vibration control's actuator, if it has one
        vibration = getattr(scenario, "vibration", "none")
        s["actuators"] = (vibration,) if vibration in ("avcb", "avee") else ()
    s["actuators"] = tuple(s["actuators"])
    name = getattr(scenario, "name", None)
    if "horizon" not in settings and name in MPC_HORIZON_S:
        s["horizon"] = int(round(MPC_HORIZON_S[name] / (s["n_steps"] * task_of(scenario).dt)))
    return s


def build_mpc(scenario: Any, *, warm_start: Plan | None = None, model: fbmm.Robot | None = None,
              surface: fbmm.PlaneContact | None = None, weights: dict[str, float] | None = None,
              **settings: Any) -> MPC:
    """``controllers.MPC`` on the scenario's task (:func:`mpc_settings`, overridden by ``settings``).

    The plant is built at the run's reset from the run's robot, or from ``model`` / ``surface`` when a study
    plans with another model than the plant's.
    """
    s = mpc_settings(scenario, **settings)
    task = task_of(scenario)
    return MPC(None, None, None, s["horizon"], scenario.params["control_period"], s["replan_period"],
               max_iterations=s["max_iterations"], force_integral=s["force_integral"], warm_start=warm_start,
               fallback=task.controller,
               build=functools.partial(_mpc_parts, task, s["n_steps"], model, surface, weights, s["effort"],
                                       s["actuators"]),
               reference=task.trajectory)


def with_planner(scenario: Any, kind: str) -> Any:
    """The scenario with its controller replaced by ``planned`` or ``mpc`` (its SMIC kept as MPC's fallback)."""
    ctrl = build_planned(scenario) if kind == "planned" else build_mpc(scenario)
    meta = {**scenario.extra_meta, "planner": {"kind": kind, "weights": WEIGHTS,
                                               "settings": PLAN_SETTINGS if kind == "planned"
                                               else mpc_settings(scenario)}}
    return dataclasses.replace(scenario, controller=ctrl, controller_kind=kind, extra_meta=meta)
