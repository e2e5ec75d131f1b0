"""fbmm as Gymnasium environments: learning-based vibration control on the same physics (issue 17).

``import sims.gym`` registers the environments; then ``gymnasium.make("fbmm/PlanarRoof-v0")`` (the planar
roof study, paper §VI) and ``gymnasium.make("fbmm/SpatialCircle-v0")`` (the 10-DOF circle on the wall). Without
the import, ``gymnasium.make("sims.gym:fbmm/PlanarRoof-v0")`` imports it first (Gymnasium 1.x has no plugin
entry points). Keyword arguments of ``make`` go to :class:`FbmmEnv` (action mode, limits, reward scales,
scenario parameters).

The loop. The environment is a :class:`fbmm.Simulator` of a ``sims`` scenario whose controller is SMIC composed
with an :class:`~sims.gym_control.AgentPart` (:mod:`sims.gym_control`, the action modes). ``step(action)`` sets
the part's action and advances the state one control period (``ctrl_every`` integration steps; on the native
engine one call of :class:`fbmm.vector.VectorStepper`, which also computes the observation and the reward): at
the period's first integration step the simulator measures, calls SMIC and the part, and holds their command.
The observation is that call's :class:`fbmm.Measurement` — what the controller saw, never the simulator's
state: with the scenario's sensor noise on (``noise_q``, ``noise_v``, ``noise_force``, ``noise_accel``) it
differs from the true state. So an observation is one control period older than the state the next action
acts on: a one-period latency between measurement and the agent's decision, as in a digital controller that
computes during the period. ``reset`` runs the first period with the neutral action (SMIC alone) to take
the first measurement.

Observation (``float64``, :attr:`FbmmEnv.observation_names`): ``t`` [s], measured ``q`` (nq), measured ``v``
(nv), the EE force sensor (3) [N], the contact switch (0/1), the EE accelerometer (3) [m/s²] and the base
accelerometers (3 per suspension point) [m/s²].

Reward of a step (from the true state at the end of the period, evaluated by the environment with Pinocchio and
the scenario's own contact law; :class:`RewardScales`)::

    r = −T · [ (c_base/s_base)² + (c_force/s_force)² + (c_track/s_track)² + (c_effort/s_effort)² ]

with ``T`` the control period [s] (so an episode's return is ``−∫ Σ (c_i/s_i)² dt``, independent of the
rate) and the costs

* ``c_base`` [m/s]: base vibration, the RMS over the suspension points (planar: the base; spatial: the four
  tyres) of their vertical velocity;
* ``c_force`` [N]: contact-force error ``f_n − F_d`` once contact has been made in this episode (a lost
  contact counts as ``−F_d``), 0 before;
* ``c_track`` [m]: tangential tracking error in the world frame, the norm of the part of
  ``p_EE − x_d(t)`` (true EE position minus the desired trajectory, task rows) along the surface;
* ``c_effort``: the agent's actuation — the applied AVEE force [N] (``force``, ``gains``) or the norm of the
  residual torques [N·m] (``residual``).

Episodes end: ``terminated`` when the simulator raises :class:`fbmm.SimulationDiverged` (the step's reward is
then ``−divergence_cost_rate`` per remaining second of the episode, so ending early never pays), ``truncated``
at the scenario's ``duration``. The last step's ``info["metrics"]`` holds the paper's metrics of the episode
(:func:`fbmm.run_metrics.run_metrics` of :meth:`FbmmEnv.episode_result`, the simulator's record of every
integration step) and the integrals of the four costs.

Seeding (Gymnasium's rules): ``reset(seed=s)`` seeds ``env.np_random``, from which each episode draws the
sensor-noise seed (the scenario parameter ``seed`` is therefore not accepted); the same seed gives the same
episode bit for bit. With noise-free sensors (the default) the episodes do not depend on the seed.
``render_mode="human"`` shows the run in fbmm's loopback meshcat live view; :meth:`FbmmEnv.save_replay`
writes the episode as a standalone HTML replay.

Vector environments: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` makes a
:class:`FbmmVectorEnv`, N copies stepped in one native call (Gymnasium's NEXT_STEP autoreset; copy ``i`` equals
an :class:`FbmmEnv` seeded alike, bit for bit).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import pinocchio as pin
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from controllers import Composite
from controllers.avee import ACTUATOR as AVEE_ACTUATOR
from fbmm.core.compiled import divergence_error
from fbmm.core.recorder import Recorder
from fbmm.core.state import State
from fbmm.errors import ParameterError, SimulationDiverged
from fbmm.result import Result
from fbmm.run_metrics import run_metrics
from fbmm.sensors import Sensors
from fbmm.simulator import ENGINES, Simulator
from fbmm.validation import check_positive
from fbmm.vector import EnvTask, VectorStepper
from fbmm.viz.live import LiveView
from fbmm.viz.result_replay import replay_from_result
from sims.gym_control import ACTION_MODES, ActionLimits, AgentPart, PythonAgentPart, action_bounds, action_names
from sims.scenario import Scenario, load_scenario
from sims.scenario import actuators as scenario_actuators

__all__ = ["ENV_IDS", "FbmmEnv", "FbmmVectorEnv", "RewardScales", "register_envs"]

#: Registered environment ids and their scenarios.
ENV_IDS = {"fbmm/PlanarRoof-v0": "planar", "fbmm/SpatialCircle-v0": "spatial"}

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _avee_direction(setup: Any) -> np.ndarray | None:
    """The direction of the run's AVEE actuator (:data:`controllers.avee.ACTUATOR`), None without one."""
    act = setup.actuators.get(AVEE_ACTUATOR)
    return None if act is None else act.direction


@dataclass(frozen=True)
class RewardScales:
    """The scale ``s_i`` of each cost of the reward (its weight is ``1/s_i²``), and the divergence cost.

    Attributes:
        base: base vertical velocity [m/s]. Default 0.02 m/s: 1 mm of base vibration at the planar base mode
            (3.4 Hz, docs/STUDIES.md §1).
        force: contact-force error as a fraction of the desired force F_d [-]. Default 0.1 (10 % of F_d).
        track: tangential tracking error [m]. Default 1 mm.
        effort: the agent's actuation [N or N·m]. Default 1: the order of the paper's peak AVEE force (1.52 N).
        divergence_cost_rate: reward lost per remaining second of the episode when it diverges [1/s]. Default
            400: every cost at 10× its scale for the rest of the episode.
    """

    base: float = 0.02
    force: float = 0.1
    track: float = 1e-3
    effort: float = 1.0
    divergence_cost_rate: float = 400.0

    def __post_init__(self) -> None:
        for name in ("base", "force", "track", "effort", "divergence_cost_rate"):
            check_positive(f"reward_scales.{name}", getattr(self, name))


#: The cost names, in the order of :meth:`FbmmEnv.costs`.
COSTS = ("base", "force", "track", "effort")


class _World:
    """The true-state quantities of the reward at a state between two control periods.

    Kinematics of the state on its own Pinocchio data (EE position, the suspension points' vertical velocities)
    and each surface's normal force from its own copy of the simulator's surfaces (the library's contact law);
    the episode itself is recorded by the simulator (:meth:`fbmm.Simulator.run`).
    """

    def __init__(self, sim: Simulator, scenario: Scenario) -> None:
        setup = sim.setup
        self.model = setup.model
        self.data = self.model.createData()
        self.surfaces = copy.deepcopy(setup.surfaces)
        self.susp_ids = [sim.robot.frame_id(f) for f in sim.robot.suspension_frames]
        self.ee_id = setup.ee_id
        self.avee_dir = _avee_direction(setup)
        self.trajectory = scenario.trajectory
        self.rows = list(scenario.task_rows)
        normal = setup.surfaces[0].normal if setup.surfaces else np.zeros(3)
        n = -np.asarray(normal)[self.rows]
        self.push = n / np.linalg.norm(n) if np.any(n) else n  # pushing direction in task coordinates
        self.f_d = float(scenario.params["F_d"])
        self._scratch = np.zeros(self.model.nv)

    def at(self, state: State) -> dict[str, float]:
        """The reward's world quantities at ``state`` (and the AVEE force applied over the last step)."""
        model, data = self.model, self.data
        q, v = state.q, state.v
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        ee = data.oMf[self.ee_id].translation.copy()
        susp_vz = np.array([pin.getFrameVelocity(model, data, fid, RF).linear[2] for fid in self.susp_ids])
        fn = 0.0
        for i, srf in enumerate(self.surfaces):
            srf.compute(model, data, q, v, state.t, self._scratch)
            if i == 0:
                fn = float(srf.values["normal_force"][0])
        e = ee[self.rows] - self.trajectory.evaluate(state.t)[0]
        e_t = e - (e @ self.push) * self.push
        avee = float(np.asarray(state.actuator_force_prev) @ self.avee_dir) if self.avee_dir is not None else 0.0
        return {"base": float(np.sqrt(np.mean(susp_vz**2))) if susp_vz.size else 0.0, "normal_force": fn,
                "e_tangential": float(np.linalg.norm(e_t)), "avee_force": avee}


class FbmmEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """A fbmm scenario as a Gymnasium environment (see the module docstring).

    Args:
        scenario: ``"planar"`` (roof) or ``"spatial"`` (circle on the wall), see :mod:`sims.scenario`.
        action: the action mode, one of :data:`sims.gym_control.ACTION_MODES` (``"force"``, ``"residual"``,
            ``"gains"``).
        render_mode: None or ``"human"`` (the loopback meshcat live view).
        limits: the action bounds (:class:`sims.gym_control.ActionLimits`, defaults there).
        reward_scales: the reward's scales (:class:`RewardScales`).
        vibration: the scenario's own vibration controller: ``"none"``; ``"avee"`` or ``"avcb"`` only with
            ``action="residual"`` (the force and gains modes command the AVEE actuator themselves).
        engine: the simulator engine (default: :class:`fbmm.Simulator`'s).
        native_step: on the native engine, step through :class:`fbmm.vector.VectorStepper` (default) when nothing
            in the loop calls Python: the agent's part, the observation, the reward and the episode's record in one
            native call per step (otherwise the step falls back to the reference path). False runs the
            agent's part in Python (:class:`sims.gym_control.PythonAgentPart`) and the reward with Pinocchio's
            Python bindings: the reference the native step is tested against (the same numbers; slower).
        **overrides: scenario parameters (``fbmm info --scenario NAME``), except ``seed``.

    Raises:
        ParameterError: a bad argument (named).
    """

    metadata = {"render_modes": ["human"], "render_fps": 30}

    def __init__(self, scenario: str = "planar", action: str = "force", *, render_mode: str | None = None,
                 limits: ActionLimits | None = None, reward_scales: RewardScales | None = None,
                 vibration: str = "none", engine: str | None = None, native_step: bool = True,
                 **overrides: Any) -> None:
        if action not in ACTION_MODES:
            raise ParameterError("action", action, f"one of {list(ACTION_MODES)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError("render_mode", render_mode, "None or 'human'")
        if "seed" in overrides:
            raise ParameterError("seed", overrides["seed"], "no scenario seed: the sensor-noise seed of each "
                                 "episode comes from reset(seed=...)")
        if engine is not None and engine not in ENGINES:
            raise ParameterError("engine", engine, f"None (the simulator's default) or one of {list(ENGINES)}")
        if vibration != "none" and action != "residual":
            raise ParameterError("vibration", vibration, f"'none' with action={action!r} (that mode commands the "
                                 "AVEE actuator itself); 'avee' or 'avcb' only with action='residual'")
        self.scenario = load_scenario(scenario, vibration, "smic", **overrides)
        sc = self.scenario
        limits = ActionLimits() if limits is None else limits
        if not isinstance(limits, ActionLimits):
            raise ParameterError("limits", limits, "a sims.gym_control.ActionLimits")
        if limits.max_residual_torque is None:
            gravity = pin.computeGeneralizedGravity(sc.robot.model, sc.robot.model.createData(), sc.q0)
            limits = dataclasses.replace(limits, max_residual_torque=0.1 * float(np.max(np.abs(gravity[sc.robot.arm]))))
        self.limits = limits
        self.reward_scales = reward_scales if reward_scales is not None else RewardScales()
        if not isinstance(self.reward_scales, RewardScales):
            raise ParameterError("reward_scales", reward_scales, "a sims.gym.RewardScales")
        self.mode = action
        self.render_mode = render_mode
        self.engine = engine
        self.control_period = float(sc.params["control_period"])
        self.duration = sc.duration
        self.n_periods = int(round(self.duration / self.control_period))
        if self.n_periods < 2:
            raise ParameterError("duration", self.duration, f">= 2 control periods ({2 * self.control_period:g} s)")
        robot = sc.robot
        self.native_step = bool(native_step) and engine in (None, "native")
        agent = AgentPart if self.native_step else PythonAgentPart
        part = agent(action, robot.arm, sc.surface.normal, sc.trajectory, sc.task_rows)
        self._template = Composite(sc.controller, part)
        low, high = action_bounds(action, limits, len(robot.arm))
        self.action_space = spaces.Box(low, high, dtype=np.float64)
        self.action_names = action_names(action, [robot.q_names[i] for i in robot.arm])
        self.observation_names = (["t"] + [f"q[{i}]" for i in range(robot.nq)] + [f"v[{n}]" for n in robot.q_names]
                                  + [f"ee_force_{a}" for a in "xyz"] + ["in_contact"]
                                  + [f"ee_acc_{a}" for a in "xyz"]
                                  + [f"base_acc[{f}]_{a}" for f in robot.suspension_frames for a in "xyz"])
        n_obs = len(self.observation_names)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float64)
        self._sim: Simulator | None = None
        self._state: State | None = None
        self._part: AgentPart | None = None
        self._world: _World | None = None
        self._stepper: VectorStepper | None = None
        self._recorder: Recorder | None = None
        self._record: list[Result] = []
        self._contact_made = False
        self._costs = dict.fromkeys(COSTS, 0.0)
        self._return = 0.0
        self._status = "not started"
        self._view: Any = None
        self.noise_seed: int | None = None

    # -- the episode --------------------------------------------------------------------------------------
    def _make_simulator(self, noise_seed: int) -> Simulator:
        sc = self.scenario
        sensors = Sensors(sc.sensors.noise, seed=noise_seed, accel_cutoff=sc.sensors.accel_cutoff)
        if self.engine is None:  # the simulator's default engine
            return Simulator(sc.robot, sc.surface, self._template, sensors, sc.dt, self.control_period,
                             actuators=scenario_actuators(sc), meta=sc.meta())
        return Simulator(sc.robot, sc.surface, self._template, sensors, sc.dt, self.control_period,
                         actuators=scenario_actuators(sc), meta=sc.meta(), engine=self.engine)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray,
                                                                                               dict[str, Any]]:
        """Start an episode: a new state at the scenario's start, the first period run with the neutral action.

        Returns:
            the first observation and ``info`` (``t`` [s], ``noise_seed``).
        """
        super().reset(seed=seed)
        if options:
            raise ParameterError("options", options, "None (this environment has no reset options)")
        self.noise_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._sim = self._make_simulator(self.noise_seed)
        self._contact_made = False
        self._costs = dict.fromkeys(COSTS, 0.0)
        self._return = 0.0
        sc = self.scenario
        if self.native_step and VectorStepper.fits(self._sim):
            # One environment of the native stepper (fbmm.vector), recording the episode's every step in one Recorder.
            stepper = VectorStepper(self._sim, 1, self._task(self._sim), sc.q0, sc.v0, threads=1)
            rows = list(range(self.n_periods * self._sim.setup.layout.ctrl_every))
            self._recorder = Recorder(self._sim.channels(), rows, self._sim.aliases())
            stepper.record(0, self._recorder)
            stepper.reset[0] = 1
            stepper.seeds[0] = self.noise_seed
            status = stepper.step()
            stepper.reset[0] = 0
            stepper.recorded(0)
            self._stepper, self._state = stepper, stepper.states[0]
            if status is not None:
                raise divergence_error(self._sim.setup, self._state, status[0])
        else:
            self._state = self._sim.reset(sc.q0, sc.v0)
            self._part = self._state.controller.parts[-1]
            self._world = _World(self._sim, sc)
            self._record = [self._sim.run(self._state, self.control_period, final_sample=False)]
        self._status = "running"
        if self.render_mode == "human":
            self.render()
        return self._observation(), {"t": self._state.t, "noise_seed": self.noise_seed}

    def _task(self, sim: Simulator) -> EnvTask:
        """The native stepper's :class:`fbmm.vector.EnvTask`: this environment's action box, reward and horizon."""
        sc, s = self.scenario, self.reward_scales
        robot = sc.robot
        setup = sim.setup
        box = self.action_space
        assert isinstance(box, spaces.Box)
        normal = setup.surfaces[0].normal if setup.surfaces else np.zeros(3)
        rows = list(sc.task_rows)
        n = -np.asarray(normal)[rows]
        push = n / np.linalg.norm(n) if np.any(n) else n  # as _World's
        f_d = float(sc.params["F_d"])
        return EnvTask(horizon=self.n_periods * setup.layout.ctrl_every, duration=self.duration, low=box.low,
                       high=box.high, agent_part=len(self._template.parts) - 1, ee_frame=setup.ee_id,
                       suspension_frames=[robot.frame_id(f) for f in robot.suspension_frames], f_d=f_d, rows=rows,
                       push=push, trajectory=sc.trajectory, effort="action" if self.mode == "residual" else "avee",
                       avee_direction=_avee_direction(setup),
                       period=self.control_period, scales=(s.base, s.force * f_d, s.track, s.effort),
                       divergence_cost_rate=s.divergence_cost_rate)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` (clipped to the action box) for one control period.

        Raises:
            ParameterError: a non-finite action or one of the wrong shape; stepping before ``reset`` or after
                the episode ended.
        """
        if self._state is None or self._sim is None:
            raise ParameterError("reset", None, "a call of reset() before step()")
        if self._status != "running":
            raise ParameterError("step", self._status, "a running episode: call reset() after it ended")
        box = self.action_space
        assert isinstance(box, spaces.Box)
        try:
            a = np.asarray(action, dtype=float).reshape(-1)
        except (TypeError, ValueError):  # not numbers at all
            a = np.zeros(0)
        if a.shape != box.shape or not np.all(np.isfinite(a)):
            raise ParameterError("action", action, f"{box.shape[0]} finite numbers {self.action_names}")
        if self._stepper is not None:
            return self._native_step(a)
        assert self._part is not None and self._world is not None
        a = np.clip(a, box.low, box.high)
        self._part.action[:] = a
        remaining = self.duration - self._state.t
        try:
            self._record.append(self._sim.run(self._state, self.control_period, final_sample=False))
        except SimulationDiverged as exc:
            if exc.result is not None and len(exc.result):
                self._record.append(exc.result)
            self._status = "diverged"
            reward = -self.reward_scales.divergence_cost_rate * max(remaining, 0.0)
            self._return += reward
            return self._observation(), reward, True, False, {"t": exc.time, "diverged": str(exc),
                                                              "metrics": self.episode_metrics()}
        world = self._world.at(self._state)
        costs = self._step_costs(world, a)
        s = self.reward_scales
        scale = {"base": s.base, "force": s.force * self._world.f_d, "track": s.track, "effort": s.effort}
        reward = -self.control_period * sum((costs[k] / scale[k]) ** 2 for k in COSTS)
        self._return += reward
        return self._finish_step(costs, reward, self._state.k >= self.n_periods * self._sim.setup.layout.ctrl_every)

    def _finish_step(self, costs: dict[str, float], reward: float,
                     truncated: bool) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """A step that did not diverge: the cost integrals, the info, the episode's end, the live view."""
        assert self._state is not None
        for k in COSTS:
            self._costs[k] += self.control_period * costs[k] ** 2
        info: dict[str, Any] = {"t": self._state.t, "costs": costs}
        if truncated:
            self._status = "ok"
            info["metrics"] = self.episode_metrics()
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, False, truncated, info

    def _native_step(self, a: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """:meth:`step` on the native stepper: the action clipped, held, observed and rewarded in one native call."""
        stepper, state, sim = self._stepper, self._state, self._sim
        assert stepper is not None and state is not None and sim is not None
        stepper.actions[0] = a
        status = stepper.step()
        stepper.recorded(0)
        reward = float(stepper.reward[0])
        self._return += reward
        if status is not None:
            exc = divergence_error(sim.setup, state, status[0])
            self._status = "diverged"
            return self._observation(), reward, True, False, {"t": exc.time, "diverged": str(exc),
                                                              "metrics": self.episode_metrics()}
        return self._finish_step(dict(zip(COSTS, stepper.costs[0].tolist(), strict=True)), reward,
                                 bool(stepper.truncated[0]))

    def _step_costs(self, world: dict[str, Any], action: np.ndarray) -> dict[str, float]:
        fn = world["normal_force"]
        self._contact_made = self._contact_made or fn > 0.0
        effort = float(np.linalg.norm(action)) if self.mode == "residual" else abs(world["avee_force"])
        return {"base": world["base"], "force": (fn - self._world.f_d) if self._contact_made else 0.0,  # type: ignore[union-attr]
                "track": world["e_tangential"], "effort": effort}

    def _observation(self) -> np.ndarray:
        if self._stepper is not None:
            return self._stepper.observation[0].copy()
        m = self._part.measurement if self._part is not None else None
        if m is None:  # pragma: no cover - reset always takes a measurement
            raise ParameterError("reset", None, "a call of reset() first")
        return np.concatenate([[m.t], m.q, m.v, m.ee_force, [1.0 if m.in_contact else 0.0], m.ee_acceleration,
                               np.asarray(m.base_acceleration).reshape(-1)]).astype(np.float64)

    @property
    def held_action(self) -> np.ndarray | None:
        """The action held over the last period, as clipped to the box (None before the first reset)."""
        if self._stepper is not None:
            return self._stepper.held_action(0)
        return None if self._part is None else self._part.action.copy()

    @property
    def simulator(self) -> Simulator | None:
        """The current episode's simulator (None before the first reset)."""
        return self._sim

    @property
    def state(self) -> State | None:
        """The current episode's true state (simulator internals: not for policies; None before a reset)."""
        return self._state

    # -- what an episode gives ----------------------------------------------------------------------------
    def episode_result(self) -> Result:
        """The episode so far as a :class:`fbmm.Result`, as the simulator recorded it (every integration step).

        It is ``fbmm.simulate`` of the same closed loop without its last sample (the state the episode ends in,
        which no period has evaluated yet).
        """
        if self._sim is None or self._state is None or (not self._record and self._recorder is None):
            raise ParameterError("reset", None, "a call of reset() first")
        if self._stepper is not None and self._recorder is not None:
            n = self._recorder.filled
            result = Result(self._recorder.view(n), self._sim.result_meta(n * self._sim.dt, 1), robot=self._sim.robot)
        else:
            result = Result.concatenate(self._record, overlap=False)
        result.meta.update({"status": self._status, "noise_seed": self.noise_seed, "gym_action": self.mode})
        return result

    def episode_metrics(self) -> dict[str, Any]:
        """The paper's metrics of the episode so far (world-frame tracking included) and the cost integrals.

        Keys: those of :func:`fbmm.run_metrics.run_metrics`, ``cost_integrals`` (``∫ c_i² dt`` of each reward
        cost, in its unit squared times s), ``return`` (the sum of the rewards), ``status`` (``running``, ``ok``,
        ``diverged``).
        """
        out = run_metrics(self.episode_result())
        out["cost_integrals"] = dict(self._costs)
        out["return"] = float(self._return)
        out["status"] = self._status
        return out

    def save_replay(self, path: str | Path, *, fps: float = 30.0) -> Path:
        """Write the episode so far as a standalone HTML replay (:func:`fbmm.viz.result_replay.replay_from_result`)."""
        return replay_from_result(self.episode_result(), path, fps=fps)

    # -- rendering ----------------------------------------------------------------------------------------
    def render(self) -> None:
        """``"human"``: draw the current state in the live view (started on the first call); otherwise nothing."""
        if self.render_mode != "human" or self._state is None:
            return None
        if self._view is None:
            self._view = LiveView(self.scenario.robot, [self.scenario.surface], rate=self.metadata["render_fps"])
        self._view.observe(self._state.t, np.asarray(self._state.q))
        return None

    def close(self) -> None:
        """Stop the live view's server (if any)."""
        if self._view is not None:
            self._view.close()
            self._view = None


class FbmmVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of :class:`FbmmEnv` stepped together in one native call (docs/gym.md, "Vector environments").

    ``gymnasium.make_vec("fbmm/PlanarRoof-v0", num_envs=N, vectorization_mode="vector_entry_point")`` makes one.
    Every copy is a state of one simulator; :meth:`step` advances all of them by one control period on native threads
    (:class:`fbmm.vector.VectorStepper`), observation, reward and episode end computed natively, and environment
    ``i`` equals a :class:`FbmmEnv` seeded alike bit for bit (observations, rewards, terminations, truncations).

    * **Autoreset**: Gymnasium's default, ``AutoresetMode.NEXT_STEP`` (``metadata["autoreset_mode"]``): the step
      after an environment's episode ended resets it — its action is ignored, the returned observation is the new
      episode's first, its reward 0 and both flags False.
    * **Seeding**: ``reset(seed=s)`` seeds environment ``i`` with ``s + i`` (a list seeds each), as
      ``SyncVectorEnv`` does; each environment draws its episodes' sensor-noise seeds from its own generator, as
      :class:`FbmmEnv` does from ``np_random``.
    * **What it leaves out**: the per-step ``info`` is empty and nothing is recorded (no ``info["metrics"]``,
      ``episode_result`` or replay; use :class:`FbmmEnv` for those); no rendering.

    Args:
        num_envs: The number of environments, an integer >= 1.
        scenario: As :class:`FbmmEnv`.
        action: As :class:`FbmmEnv`.
        threads: Worker threads, an integer >= 1 (default: the CPU count; never more than ``num_envs``).
        copy: Return copies of the observation, reward and flag arrays (default, as Gymnasium's vector
            environments); False returns the stepper's own buffers, rewritten by the next step.
        render_mode: None only.
        limits: As :class:`FbmmEnv`.
        reward_scales: As :class:`FbmmEnv`.
        vibration: As :class:`FbmmEnv`.
        engine: None or ``"native"`` (the vector environment steps natively).
        **overrides: Scenario parameters, as :class:`FbmmEnv`.

    Raises:
        ParameterError: a bad argument (named), ``num_envs`` < 1 among them.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario: str = "planar", action: str = "force", *,
                 threads: int | None = None, copy: bool = True, render_mode: str | None = None,
                 limits: ActionLimits | None = None, reward_scales: RewardScales | None = None,
                 vibration: str = "none", engine: str | None = None, **overrides: Any) -> None:
        if isinstance(num_envs, bool | np.bool_) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ParameterError("num_envs", num_envs, "an integer >= 1 (environments)")
        if render_mode is not None:
            raise ParameterError("render_mode", render_mode, "None (the vector environment does not render; "
                                 "FbmmEnv(render_mode='human') does)")
        if engine not in (None, "native"):
            raise ParameterError("engine", engine, "None or 'native' (the vector environment steps natively)")
        # One FbmmEnv holds the validated configuration, the spaces and the task; it is never stepped.
        self._config = FbmmEnv(scenario, action, limits=limits, reward_scales=reward_scales, vibration=vibration,
                               **overrides)
        cfg = self._config
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.copy = bool(copy)
        self.single_observation_space = cfg.observation_space
        self.single_action_space = cfg.action_space
        self.observation_space = batch_space(cfg.observation_space, self.num_envs)
        self.action_space = batch_space(cfg.action_space, self.num_envs)
        self.observation_names = cfg.observation_names
        self.action_names = cfg.action_names
        sim = cfg._make_simulator(0)  # the noise seed is each state's, drawn at each reset
        self._stepper = VectorStepper(sim, self.num_envs, cfg._task(sim), cfg.scenario.q0, cfg.scenario.v0,
                                      threads=threads)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._needs_reset = np.ones(self.num_envs, dtype=bool)
        self._started = False

    @property
    def threads(self) -> int:
        """The native worker threads."""
        return self._stepper.threads

    @property
    def stepper(self) -> VectorStepper:
        """The native stepper (its simulator, states and buffers; stepping it directly bypasses the autoreset)."""
        return self._stepper

    @property
    def scenario(self) -> Scenario:
        """The scenario every environment runs."""
        return self._config.scenario

    @property
    def states(self) -> list[State]:
        """The environments' true states (simulator internals: not for policies)."""
        return self._stepper.states

    @property
    def costs(self) -> np.ndarray:
        """The last step's four costs per environment ``(num_envs, 4)``: base, force, track, effort (a copy)."""
        return self._stepper.costs.copy()

    def _seed_of(self, i: int) -> int:
        rng = self._rngs[i]
        if rng is None:
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        return int(rng.integers(0, 2**31 - 1))

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode in every environment (see the class docstring for the seeds).

        Returns:
            the first observations ``(num_envs, n_obs)`` and an empty ``info``.

        Raises:
            ParameterError: options, or a seed list of another length.
        """
        if options:
            raise ParameterError("options", options, "None (this environment has no reset options)")
        if seed is None or isinstance(seed, int | np.integer):
            super().reset(seed=None if seed is None else int(seed))
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ParameterError("seed", seed, f"None, an integer or a list of {self.num_envs} seeds")
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i], _ = seeding.np_random(int(s))
        st = self._stepper
        st.reset[:] = 1
        for i in range(self.num_envs):
            st.seeds[i] = self._seed_of(i)
        self._run()
        self._started = True
        return self._out(st.observation), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every environment (an environment whose episode ended last step is reset instead).

        Raises:
            ParameterError: actions of another shape than ``(num_envs, n_action)`` or not finite; a step before
                ``reset``.
        """
        if not self._started:
            raise ParameterError("reset", None, "a call of reset() before step()")
        st = self._stepper
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError):  # not numbers at all
            a = np.zeros(0)
        if a.shape != st.actions.shape or not np.isfinite(a).all():
            raise ParameterError("actions", actions, f"an array of shape {st.actions.shape} of finite numbers "
                                 f"(one action {self.action_names} per environment)")
        st.actions[...] = a
        st.reset[...] = self._needs_reset
        if self._needs_reset.any():
            for i in np.flatnonzero(self._needs_reset):
                st.seeds[i] = self._seed_of(int(i))
        self._run()
        return (self._out(st.observation), self._out(st.reward), self._out(st.terminated), self._out(st.truncated),
                {})

    def _run(self) -> None:
        st = self._stepper
        status = st.step()
        if status is not None:
            for i in np.flatnonzero(st.reset):  # a divergence in a reset's first period: the scenario itself fails
                if status[i] is not None:
                    raise divergence_error(st.sim.setup, st.states[int(i)], status[i])
        np.logical_or(st.terminated, st.truncated, out=self._needs_reset)

    def _out(self, array: np.ndarray) -> np.ndarray:
        return array.copy() if self.copy else array


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (done when this module is imported; repeated calls are no-ops).

    Each id has the single environment (:class:`FbmmEnv`) and the native vector environment
    (:class:`FbmmVectorEnv`, ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``).
    """
    for env_id, scenario in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="sims.gym:FbmmEnv",
                               vector_entry_point="sims.gym:FbmmVectorEnv", kwargs={"scenario": scenario})


register_envs()
