"""Many environments stepped one control period at a time, natively (docs/design.md §8, "Vector environments").

:class:`VectorStepper` is the engine of :mod:`sims.gym`'s environments: ``n`` states of one
:class:`fbmm.Simulator`, each an environment, advanced by one control period per :meth:`VectorStepper.step` in one
native call (``fbmm::VectorEnv``, ``fbmm/native/src/vector_env.cpp``) with the GIL released, on a fixed pool of
threads. In that call each environment

* starts a new episode if asked (its state made afresh at ``(q0, v0)`` with the noise generator seeded with its
  seed, the first period run with the neutral action), or holds its action — clipped to the box — for one period;
* reads its observation (the measurement of the period's controller call) from the controller's run state;
* gets its reward from the true state at the period's end (:class:`EnvTask`: base vibration, contact-force error
  once in contact, tangential tracking error, effort), the divergence penalty if the period diverged, and its
  episode's end (``terminated``: diverged; ``truncated``: the horizon reached).

The action reaches the loop through the controller: a part with a held action in its native run state (a
``native_kind = "agent"`` part, :class:`sims.gym_control.AgentPart`); the stepper writes the action there and
reads the observation beside it (:attr:`fbmm.controller.NativeController.slots`). Results, buffers and threads:

* The outputs are the stepper's own preallocated arrays (``observation``, ``reward``, ``terminated``,
  ``truncated``, ``costs``), rewritten by every step: copy what you keep. Nothing is allocated per step.
* Environment ``i``'s numbers depend only on the simulator's setup, its own state and its actions, never on the
  thread count (thread ``t`` steps the contiguous chunk ``t·n/T … (t+1)·n/T`` with its own engine, as
  :func:`fbmm.rollout` does), so a one-environment stepper and environment ``i`` of ``n`` agree bit for bit.
* An environment may record every integration step of its episode into a :class:`fbmm.core.recorder.Recorder`
  (:meth:`VectorStepper.record`), continued from period to period: the single Gymnasium environment's
  ``episode_result``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fbmm.core.extension import engine as native_module
from fbmm.core.recorder import Recorder
from fbmm.core.state import State
from fbmm.errors import ParameterError
from fbmm.rollout import engine_pool
from fbmm.simulator import Simulator
from fbmm.trajectory import Trajectory

__all__ = ["EnvTask", "VectorStepper"]


@dataclass(frozen=True)
class EnvTask:
    """What an environment's step computes besides the physics: action box, observation, reward, episode end.

    The reward of a period is ``r = −T · Σ_i (c_i / s_i)²`` over the costs ``c = (base, force, track, effort)``:
    the RMS of the suspension frames' vertical velocities [m/s]; the first surface's normal force minus ``f_d``
    once it has been positive in the episode, else 0 [N]; the norm of the EE position's task rows minus the
    trajectory, less its component along ``push`` [m]; and the norm of the (clipped) action (``effort =
    "action"``) or the magnitude of the AVEE force along ``avee_direction`` (``effort = "avee"``).

    Attributes:
        horizon: The episode is truncated once the state's step index reaches this (periods · steps per period).
        duration: The episode's length [s] (a divergence costs ``divergence_cost_rate`` per second left).
        low: The action box's lower bounds.
        high: Its upper bounds.
        agent_part: The index of the part (in the simulator's controller) that holds the action and the
            observation in its native run state (slots ``action`` and ``observation``).
        ee_frame: The EE frame's id.
        suspension_frames: The suspension points' frame ids.
        f_d: The desired contact force [N].
        rows: The world rows of the task (the trajectory's coordinates).
        push: The pushing direction in task coordinates (unit, or zero).
        trajectory: The task trajectory (it must have a native twin).
        effort: ``"action"`` or ``"avee"``.
        avee_direction: The AVEE actuator's direction (``effort = "avee"``; None: no AVEE, zero effort).
        period: The control period ``T`` [s].
        scales: ``(s_base, s_force, s_track, s_effort)`` in the costs' units.
        divergence_cost_rate: Reward lost per second of the episode left when it diverges [1/s].
    """

    horizon: int
    duration: float
    low: np.ndarray
    high: np.ndarray
    agent_part: int
    ee_frame: int
    suspension_frames: Sequence[int]
    f_d: float
    rows: Sequence[int]
    push: np.ndarray
    trajectory: Trajectory
    effort: str
    avee_direction: np.ndarray | None
    period: float
    scales: tuple[float, float, float, float]
    divergence_cost_rate: float


class VectorStepper:
    """``n`` environments: states of one simulator stepped one control period at a time (module docstring).

    Args:
        sim: The simulator (native engine; no force element or controller part in Python).
        n: The number of environments, an integer >= 1.
        task: The environments' :class:`EnvTask`.
        q0: Every episode's start configuration.
        v0: Its start velocity.
        threads: Worker threads, an integer >= 1 (default: the CPU count); never more than ``n``.

    Raises:
        ParameterError: a bad argument (named): ``n`` < 1, ``threads`` < 1, a reference-engine simulator or one
            whose loop calls Python, a controller without the task's agent part.
    """

    def __init__(self, sim: Simulator, n: int, task: EnvTask, q0: np.ndarray, v0: np.ndarray, *,
                 threads: int | None = None) -> None:
        n = _integer("num_envs", n, 1, 1 << 20, "environments")
        threads = _integer("threads", os.cpu_count() or 1 if threads is None else threads, 1, 4096, "worker threads")
        threads = min(threads, n)
        if not isinstance(sim, Simulator) or sim.engine_name != "native":
            raise ParameterError("engine", getattr(sim, "engine_name", sim), "'native' (the vector environment steps "
                                 "its states natively)")
        if not self.fits(sim):
            raise ParameterError("controller", sim.setup.controller_name, "a loop without Python (every force "
                                 "element and controller part native): a vector environment steps it natively")
        native = sim._engine.controller_kernel
        slots = {(part, name): (offset, size) for part, name, offset, size in (native.slots if native else [])}
        action = slots.get((task.agent_part, "action"))
        observation = slots.get((task.agent_part, "observation"))
        low, high = np.asarray(task.low, dtype=float), np.asarray(task.high, dtype=float)
        if action is None or observation is None or action[1] != low.size:
            raise ParameterError("controller", sim.setup.controller_name, f"a controller whose part {task.agent_part} "
                                 f"holds the agent's action ({low.size} values) and observation natively (an "
                                 "AgentPart)")
        traj = [task.trajectory.to_native() for _ in range(threads)]
        if any(t is None for t in traj):
            raise ParameterError("trajectory", task.trajectory, "a trajectory with a native twin")
        self.sim = sim
        self.num_envs = n
        self.threads = threads
        self.states: list[State] = [sim.reset(q0, v0) for _ in range(n)]
        for s in self.states:
            sim.attach(s)
        engines = [engine_pool(sim, t) for t in range(threads)]
        avee = task.avee_direction
        spec = {"ctrl_every": sim.setup.layout.ctrl_every, "dt": sim.dt, "horizon": int(task.horizon),
                "duration": float(task.duration), "action_offset": action[0], "low": low, "high": high,
                "observation_offset": observation[0], "observation_size": observation[1],
                "ee_frame": int(task.ee_frame), "suspension_frames": [int(f) for f in task.suspension_frames],
                "f_d": float(task.f_d), "rows": [int(r) for r in task.rows],
                "push": np.asarray(task.push, dtype=float), "effort_residual": task.effort == "action",
                "has_avee": avee is not None,
                "avee_direction": np.zeros(3) if avee is None else np.asarray(avee, dtype=float),
                "period": float(task.period), "scale_base": float(task.scales[0]),
                "scale_force": float(task.scales[1]), "scale_track": float(task.scales[2]),
                "scale_effort": float(task.scales[3]), "divergence_cost_rate": float(task.divergence_cost_rate)}
        self._engines = engines
        self._native = native_module().VectorEnv(spec, [e._eng for e in engines], traj,
                                                 [s.core._s for s in self.states], np.asarray(q0, dtype=float),
                                                 np.asarray(v0, dtype=float))
        #: The buffers every step reads (``actions``, ``reset``, ``seeds``) and writes (the rest).
        self.actions = np.zeros((n, low.size))
        self.reset = np.zeros(n, dtype=np.uint8)
        self.seeds = np.zeros(n, dtype=np.uint64)
        self.observation = np.zeros((n, observation[1]))
        self.reward = np.zeros(n)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.costs = np.zeros((n, 4))
        self._native.bind(self.actions, self.reset, self.seeds, self.observation, self.reward, self.terminated,
                          self.truncated, self.costs)
        self._recorders: list[Recorder | None] = [None] * n
        self._action_slot = action

    def held_action(self, i: int) -> np.ndarray:
        """The action environment ``i`` holds (as clipped to the box; zeros before its first step), a copy."""
        offset, size = self._action_slot
        ctrl = np.asarray(self.states[i].core.ctrl)
        return ctrl[offset:offset + size].copy() if ctrl.size >= offset + size else np.zeros(size)

    @staticmethod
    def fits(sim: Simulator) -> bool:
        """Whether a stepper can step ``sim``'s states: the native engine with nothing in the loop calling Python."""
        return isinstance(sim, Simulator) and sim.engine_name == "native" and sim._fast_step is not None

    def step(self) -> list[Any] | None:
        """One period of every environment, from the buffers ``actions``, ``reset`` and ``seeds`` (module docstring).

        Returns:
            None, or per environment the engine's status tuple of a period that diverged (None for the others).

        Raises:
            StateError, ConcurrentUseError: an environment's state does not fit, or is being stepped elsewhere
                (the message names the environment).
        """
        return self._native.step()  # type: ignore[no-any-return]

    def record(self, i: int, recorder: Recorder | None) -> None:
        """Record environment ``i``'s every integration step into ``recorder`` from its next step on (None: stop).

        ``recorder`` has a row per step of the episode (the stepper continues it from period to period, from row
        0 at the environment's next reset); its ``filled`` follows.
        """
        native_rec = None
        if recorder is not None:
            native_rec = self.sim._engine._bind(recorder, recorder.n_rows - 1, 1)
        self._native.set_recorder(i, native_rec, 0)  # the native side keeps native_rec (and its arrays) alive
        self._recorders[i] = recorder

    def recorded(self, i: int) -> int:
        """The rows of environment ``i``'s recorder filled so far (also written to its ``filled``)."""
        n = int(self._native.recorded(i))
        rec = self._recorders[i]
        if rec is not None:
            rec.filled = n
        return n


def _integer(name: str, value: Any, lo: int, hi: int, what: str) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or not lo <= int(value) <= hi:
        raise ParameterError(name, value, f"an integer in [{lo}, {hi:g}] ({what})")
    return int(value)
