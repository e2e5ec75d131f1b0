"""The exact one-step map of a closed loop: :class:`ClosedLoop` and :class:`ClosedLoopStepMap`.

The map is the simulator's own step: a :class:`fbmm.State` holds everything the closed loop carries from one
step to the next (configuration, velocity, the controller's own copy with its internal states, the
accelerometer filter, the noise generator and the force sensor's one-step latency), so one control period of
the loop is ``sim.step(state, ctrl_every)`` on a copy of the operating state. Nothing here re-implements the
step, so the linearised system is the simulated one by construction.

The state vector of :class:`ClosedLoopStepMap`: the configuration in tangent coordinates about the operating
point (``pin.difference``/``pin.integrate``), the velocities, the controller's continuous states (its public
``state()``/``set_state()``, e.g. SMIC's ``Z``, ``∫s``, ``Ż``, ``s``), the accelerometer states (on the task
axes) and the EE force-sensor latency (task axes; the friction of the EE surfaces and the AVEE force of the
previous step enter the sensor as one sum, so they are one state). One step is one control period.

:meth:`ClosedLoopStepMap.jacobian` is the map's exact Jacobian (what :func:`fbmm.analysis.linearise` uses with
``method="exact"``/``"auto"``): the plant's steps from Pinocchio's analytical derivatives
(:class:`fbmm.step_jacobian.StepLinearisation`), chained with central differences of the controller's outputs
alone (see the method).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm
from fbmm.analysis import difference_steps
from fbmm.core.state import State
from fbmm.errors import ParameterError
from fbmm.forces import Actuator, PlaneContact
from fbmm.result import Result
from fbmm.robot import Robot
from fbmm.sensors import Sensors
from fbmm.step_jacobian import StepLinearisation
from sims.scenario import actuators as scenario_actuators

__all__ = ["ClosedLoop", "ClosedLoopStepMap", "coordinate_groups"]

_AXES = "xyz"


class ClosedLoop:
    """A robot, controller, surface and sensors as a :class:`fbmm.Simulator`, with its start state.

    Args:
        robot: The robot.
        controller: A controller (a template: each state steps its own copy) or None.
        surface: The contact surface (one; it carries the AVEE actuator when ``avee``) or None.
        sensors: The sensor configuration (noise, seed, cut-off).
        dt: Integration step [s].
        control_period: Controller period [s] (default ``dt``).
        q0: Initial configuration (default ``robot.q0``).
        v0: Initial velocity (default ``robot.v0``).
        actuators: Active actuators beside the robot's and the controller's (:class:`fbmm.Simulator`'s option;
            a scenario's are :func:`sims.scenario.actuators`).
        meta: Metadata passed to every result.
        max_penetration: Divergence bound of the runs [m].
        engine: The simulator's engine, ``"native"`` or ``"reference"`` (the same map to rounding).
        native_controller: Run a built-in controller as its native kernel (default); False runs its Python class
            (``fbmm.Simulator``'s option: the same map to rounding, slower; for comparing the two).
    """

    def __init__(self, robot: Robot, *, controller: Any = None, surface: PlaneContact | None = None,
                 sensors: Sensors | None = None, dt: float = 1e-3, control_period: float | None = None,
                 q0: np.ndarray | None = None, v0: np.ndarray | None = None, actuators: Sequence[Actuator] = (),
                 meta: dict[str, Any] | None = None, max_penetration: float = 0.1, engine: str = "native",
                 native_controller: bool = True) -> None:
        self.robot = robot
        self.sim = fbmm.Simulator(robot, () if surface is None else surface, controller, sensors, dt, control_period,
                                  actuators=actuators, meta=meta, max_penetration=max_penetration, engine=engine,
                                  native_controller=native_controller)
        self.q0 = robot.q0.copy() if q0 is None else np.array(q0, dtype=float)
        self.v0 = robot.v0.copy() if v0 is None else np.array(v0, dtype=float)

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return self.sim.dt

    @property
    def ctrl_every(self) -> int:
        """Controller period in steps."""
        return int(round(self.sim.control_period / self.sim.dt))

    @property
    def control_period(self) -> float:
        """Controller period [s] (one step of :class:`ClosedLoopStepMap`)."""
        return self.sim.control_period

    @classmethod
    def from_scenario(cls, scenario: Any, engine: str = "native", *, native_controller: bool = True) -> ClosedLoop:
        """The closed loop of a ``sims.scenario.Scenario`` (its controller is the template, never stepped)."""
        return cls(scenario.robot, controller=scenario.controller, surface=scenario.surface,
                   sensors=scenario.sensors, dt=scenario.dt, control_period=scenario.params["control_period"],
                   q0=scenario.q0, v0=scenario.v0, actuators=scenario_actuators(scenario), meta=scenario.meta(),
                   engine=engine, native_controller=native_controller)

    def initial(self) -> State:
        """The start of a run: ``(q0, v0)``, a fresh controller copy, no sensor history."""
        return self.sim.reset(self.q0, self.v0)

    def steps(self, duration: float, name: str = "duration") -> int:
        """Number of steps of ``duration`` [s] (a whole number of control periods; else an error about ``name``)."""
        n = duration / self.dt
        if not duration > 0 or abs(n - round(n)) > 1e-6 or round(n) % self.ctrl_every:
            raise ParameterError(name, duration, f"a positive multiple of the control period "
                                 f"{self.control_period:g} s")
        return int(round(n))

    def advance(self, state: State, duration: float, name: str = "duration") -> State:
        """A copy of ``state`` stepped ``duration`` [s] (a whole number of control periods), not recorded.

        ``name`` is the parameter a bad ``duration`` is reported as (e.g. ``"t_op"``).
        """
        return self.sim.step(state.copy(), self.steps(duration, name))

    def run(self, state: State, duration: float, *, record_every: int = 1) -> tuple[Result, State]:
        """Simulate ``duration`` [s] from a copy of ``state``, recorded; the result and the state at its end.

        The result's time axis starts at ``state.t``; the end state has its last sample sensed (see
        :meth:`fbmm.Simulator.run`), so chained runs are one long run.
        """
        self.steps(duration)
        end = state.copy()
        return self.sim.run(end, duration, record_every), end


def coordinate_groups(robot: Robot) -> list[str]:
    """A modal group per velocity coordinate: base heave / roll / pitch (flexible), vehicle (base), arm."""
    groups = []
    special = {"roll_b": "roll", "pitch_b": "pitch"}
    for i, name in enumerate(robot.q_names):
        if i in robot.flexible:
            groups.append(special.get(name, "base heave"))
        elif i in robot.base:
            groups.append("vehicle")
        else:
            groups.append("arm")
    return groups


def _controller_states(sim: fbmm.Simulator, state: State) -> dict[str, np.ndarray]:
    if state.controller is None:
        return {}
    return {k: np.asarray(v, dtype=float) for k, v in sim.controller_state(state).items()}


class ClosedLoopStepMap:
    """The closed loop's one-control-period map about a state (a :class:`fbmm.analysis.StepMap`).

    State components (``names``/``groups``): ``dq:*`` (tangent of ``q`` about the operating ``q``), ``v:*``,
    the controller's continuous states (group ``controller``), the accelerometer states ``acc_prev``/
    ``acc_filt`` on the ``axes`` (group ``sensor``) and the EE force-sensor latency on the ``axes`` (group
    ``contact``).

    Args:
        loop: The closed loop.
        op: The operating state (after at least one control period, not sensed: from
            :meth:`ClosedLoop.advance`).
        axes: World axes of the sensor and latency states (default: the x–z plane for a robot whose EE moves
            in that plane, else all); the other components are held at the operating state's values.
    """

    def __init__(self, loop: ClosedLoop, op: State, axes: Sequence[int] | None = None) -> None:
        if not op.controller_ready and op.controller is not None or op.k == 0:
            raise ParameterError("op", op.k, "a state after at least one control period")
        if op.sensed:
            raise ParameterError("op", op, "a state that is not sensed (ClosedLoop.advance, not ClosedLoop.run)")
        self.loop, self.op = loop, op
        robot = loop.robot
        self.model = robot.model
        self.q_ref = op.q.copy()
        self.dt = loop.control_period
        if axes is None:
            axes = [0, 2] if list(robot.task_rows) == [0, 2] else [0, 1, 2]
        self.axes = list(axes)
        ee_surfaces = loop.sim.setup.ee_surfaces
        self._latency_surface = ee_surfaces[0] if ee_surfaces else None
        self.ctrl_keys = list(_controller_states(loop.sim, op))
        names: list[str] = []
        groups: list[str] = []
        cg = coordinate_groups(robot)
        names += [f"dq:{n}" for n in robot.q_names] + [f"v:{n}" for n in robot.q_names]
        groups += cg + cg
        for key, val in _controller_states(loop.sim, op).items():
            names += [f"{key}[{i}]" for i in range(val.size)]
            groups += ["controller"] * val.size
        n_pts = op.layout.n_points
        for kind in ("acc_prev", "acc_filt"):
            for p in range(n_pts):
                names += [f"{kind}[{p}].{_AXES[a]}" for a in self.axes]
                groups += ["sensor"] * len(self.axes)
        names += [f"force_latency.{_AXES[a]}" for a in self.axes]
        groups += ["contact"] * len(self.axes)
        self.names, self.groups = names, groups
        # what each component is: (block, index): dq/v (coordinate), ctrl ((key, flat index)), prev/acc
        # ((point, world axis)), lat (world axis)
        comp: list[tuple[str, Any]] = [("dq", i) for i in range(robot.nv)] + [("v", i) for i in range(robot.nv)]
        for key, val in _controller_states(loop.sim, op).items():
            comp += [("ctrl", (key, i)) for i in range(val.size)]
        for kind in ("prev", "acc"):
            comp += [(kind, (p, a)) for p in range(n_pts) for a in self.axes]
        comp += [("lat", a) for a in self.axes]
        self._components = comp
        self._plant: StepLinearisation | None = None

    def _latency(self, s: State) -> np.ndarray:
        lat = np.array(s.actuator_force_prev)
        if self._latency_surface is not None:
            lat = s.friction_prev[self._latency_surface] + lat
        return lat

    def pack(self, s: State) -> np.ndarray:
        """The state vector of a state."""
        parts = [pin.difference(self.model, self.q_ref, s.q), s.v]
        states = _controller_states(self.loop.sim, s)
        parts += [states[k].reshape(-1) for k in self.ctrl_keys]
        parts += [s.sensor_prev[:, self.axes].reshape(-1), s.sensor_acc[:, self.axes].reshape(-1)]
        parts.append(self._latency(s)[self.axes])
        return np.concatenate(parts)

    def unpack(self, x: np.ndarray) -> State:
        """A copy of the operating state with the state vector ``x`` written in."""
        s = self.op.copy()
        x = np.asarray(x, dtype=float).reshape(-1)
        nv = self.model.nv
        i = 0
        s.q = pin.integrate(self.model, self.q_ref, x[i:i + nv])
        i += nv
        s.v = x[i:i + nv]
        i += nv
        if self.ctrl_keys:
            states = _controller_states(self.loop.sim, s)
            for key in self.ctrl_keys:
                size = states[key].size
                states[key] = x[i:i + size].reshape(states[key].shape)
                i += size
            self.loop.sim.set_controller_state(s, states)
        na = len(self.axes)
        for name in ("sensor_prev", "sensor_acc"):
            arr = np.array(getattr(s, name))
            k = arr.shape[0] * na
            arr[:, self.axes] = x[i:i + k].reshape(arr.shape[0], na)
            setattr(s, name, arr)
            i += k
        lat = self._latency(s)
        lat[self.axes] = x[i:i + na]
        i += na
        if i != x.size:
            raise ParameterError("x", x.size, f"a state vector of size {i}")
        if self._latency_surface is not None:
            fr = np.array(s.friction_prev)
            fr[self._latency_surface] = lat
            s.friction_prev = fr
            s.actuator_force_prev = np.zeros(3)
        else:
            s.actuator_force_prev = lat
        return s

    def state(self) -> np.ndarray:
        """The operating point's state vector."""
        return self.pack(self.op)

    def step(self, x: np.ndarray) -> np.ndarray:
        """One control period of the simulator from ``x``."""
        return self.pack(self.loop.sim.step(self.unpack(x), self.loop.ctrl_every))

    # -- the exact Jacobian -------------------------------------------------------------------------------
    def jacobian(self, x0: np.ndarray | None = None, eps: float = 1e-6, *,
                 scale: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """The Jacobian ``A_d = ∂Φ/∂x`` at ``x0``: the plant exact, the controller by differences of its outputs.

        One control period is the controller's call at its first step, then ``ctrl_every`` plant steps under the
        held command ``u``. The parts:

        * the **plant** steps: :class:`fbmm.step_jacobian.StepLinearisation` (``computeABADerivatives``, the force
          elements' own derivatives, ``dIntegrate``; central differences only of the friction solve and of
          elements that give no derivative), chained step by step about the nominal states of the period;
        * the **controller** — together with the measurement it reads (encoders, force sensor, accelerometers):
          the map ``x → (τ_cmd, active commands, controller states⁺)`` by central differences with the steps
          :func:`fbmm.analysis.linearise` takes (``eps·scale_j``). Each evaluation is the engine's controller
          call (one engine step from the perturbed state, of which only the command and the controller's states
          are kept: the engine has no entry point that calls a controller kernel alone, and a kernel's
          states live in the engine's state), so it is the same controller as the map's, native kernel or Python.
          The previous accelerometer velocities enter the measurement only through the filter,
          ``α⁺ = (1 − a_f) α + a_f (p_now − p_prev)/dt``, so their columns are the filtered-state columns times
          ``−a_f / (dt (1 − a_f))`` and are not evaluated;
        * the **coordinates**: ``q = q_op ⊕ dq`` at the input (``dIntegrate``, the identity at ``dq = 0``) and
          ``dq⁺ = difference(q_op, q⁺)`` at the output (``dDifference``).

        Args:
            x0: The state vector (default :meth:`state`).
            eps: Relative step of the finite differences that remain, > 0.
            scale: Typical magnitude of each component (default ``max(1, |x0_j|)``), as in
                :func:`fbmm.analysis.linearise`.

        Returns:
            ``A_d``, shape (n, n).

        Raises:
            ParameterError: bad ``x0``, ``eps`` or ``scale``, or a state not at the start of a control period.
        """
        x = self.state() if x0 is None else np.array(x0, dtype=float).reshape(-1)
        n = len(self.names)
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise ParameterError("x0", x0, f"a finite state vector of size {n}")
        steps = difference_steps(x, eps, scale)
        sim = self.loop.sim
        every = self.loop.ctrl_every
        base = self.unpack(x)
        if base.k % every:
            raise ParameterError("op", base.k, f"a state at the start of a control period (k a multiple of {every}) "
                                 "for the exact Jacobian (use method='fd')")
        if self._plant is None:
            self._plant = StepLinearisation(sim.setup, float(eps))
        plant = self._plant
        plant.eps = float(eps)
        # the nominal period: the command of its controller call and the states its steps start from
        points = []
        cur = base.copy()
        for _ in range(every):
            points.append((cur.q.copy(), cur.v.copy(), bool(cur.core.sensor_has_prev), cur.t))
            sim.step(cur, 1)
            if len(points) == 1:
                u_tau, u_act = np.array(cur.core.tau_cmd, dtype=float), np.array(cur.core.active_cmd, dtype=float)
        d_u, d_c = self._controller_derivatives(base, x, steps, points[0][2])
        # the input coordinates in the plant state z = (δq, v, prev, acc)
        nv, nq_slices = self.model.nv, plant.slices
        dz = np.zeros((plant.nz, n))
        dz[nq_slices["dq"], :nv] = pin.dIntegrate(self.model, self.q_ref, x[:nv], pin.ArgumentPosition.ARG1)
        dz[nq_slices["v"], nv:2 * nv] = np.eye(nv)
        for j, (kind, idx) in enumerate(self._components):
            if kind in ("prev", "acc"):
                p, a = idx
                dz[nq_slices[kind].start + 3 * p + a, j] = 1.0
        lat = np.zeros((plant.n_latency, n))
        q_next = base.q
        for q, v, has_prev, t in points:
            step = plant.jacobian(q, v, u_tau, u_act, t, has_prev)
            lat = step.latency_z @ dz + step.latency_u @ d_u
            dz = step.A @ dz + step.B @ d_u
            q_next = step.q_next
        # the output coordinates
        out = np.zeros((n, n))
        out[:nv] = pin.dDifference(self.model, self.q_ref, q_next, pin.ArgumentPosition.ARG1) @ dz[nq_slices["dq"]]
        out[nv:2 * nv] = dz[nq_slices["v"]]
        row = 2 * nv
        out[row:row + d_c.shape[0]] = d_c
        for i, (kind, idx) in enumerate(self._components):
            if kind in ("prev", "acc"):
                p, a = idx
                out[i] = dz[nq_slices[kind].start + 3 * p + a]
            elif kind == "lat":
                surface = lat[3 * self._latency_surface:3 * self._latency_surface + 3] \
                    if self._latency_surface is not None else 0.0
                out[i] = (lat[-3:] + surface)[idx]
        return out

    def _controller_derivatives(self, base: State, x: np.ndarray, steps: np.ndarray,
                                has_prev: bool) -> tuple[np.ndarray, np.ndarray]:
        """``∂u/∂x`` (nu, n) and ``∂c⁺/∂x`` (n_c, n) by central differences of the controller call alone."""
        sim = self.loop.sim
        nv, n = self.model.nv, x.size
        n_u = nv + base.layout.n_active
        n_c = sum(1 for kind, _ in self._components if kind == "ctrl")
        if base.controller is None:
            return np.zeros((n_u, n)), np.zeros((0, n))
        states = _controller_states(sim, base)

        shared = not sim.controller_in_python  # a native kernel runs it all: its Python copy is never touched

        def outputs(j: int, h: float) -> np.ndarray:
            kind, idx = self._components[j]
            s = State(base.core.copy(), base.layout, base.controller, None, base.engine, self.loop.robot) if shared \
                else base.copy()
            if kind == "dq":
                e = x[:nv].copy()
                e[idx] += h
                s.q = pin.integrate(self.model, self.q_ref, e)
            elif kind == "v":
                vel = np.array(s.v)
                vel[idx] += h
                s.v = vel
            elif kind == "ctrl":
                key, i = idx
                new = {k: val.copy() for k, val in states.items()}
                new[key].reshape(-1)[i] += h
                sim.set_controller_state(s, new)
            elif kind == "acc":
                acc = np.array(s.sensor_acc)
                acc[idx] += h
                s.sensor_acc = acc
            else:  # the force-sensor latency, stored as unpack stores it
                if self._latency_surface is not None:
                    fr = np.array(s.friction_prev)
                    fr[self._latency_surface, idx] += h
                    s.friction_prev = fr
                else:
                    av = np.array(s.actuator_force_prev)
                    av[idx] += h
                    s.actuator_force_prev = av
            sim.step(s, 1)
            after = _controller_states(sim, s)
            return np.concatenate([np.asarray(s.core.tau_cmd, dtype=float), np.asarray(s.core.active_cmd, dtype=float),
                                   *(after[k].reshape(-1) for k in self.ctrl_keys)])

        jac = np.zeros((n_u + n_c, n))
        alpha, dt = sim.setup.alpha, sim.dt
        ratio = -alpha / (dt * (1.0 - alpha)) if has_prev else 0.0
        acc_column = {}
        for j, (kind, idx) in enumerate(self._components):
            if kind == "prev":
                continue
            h = float(steps[j])
            jac[:, j] = (outputs(j, h) - outputs(j, -h)) / (2 * h)
            if kind == "acc":
                acc_column[idx] = j
        for j, (kind, idx) in enumerate(self._components):
            if kind == "prev":
                jac[:, j] = ratio * jac[:, acc_column[idx]]
        return jac[:n_u], jac[n_u:]
