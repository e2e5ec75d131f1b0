r"""Identification of a flexible base's parameters from what a real robot's sensors record (docs/design.md §12).

A :class:`Recording` holds what a robot measures — the encoders of the arm and the drive, the base IMU
(``base_acceleration``: the accelerometers at the suspension points), the EE force sensor — and the commands it
was given, sample by sample at the simulator's step. :func:`identify` fits chosen model parameters (a tyre's K1,
K2, damping; a suspension's k, c; a surface's stiffness, damping and μ) by nonlinear least squares
(``scipy.optimize.least_squares``) on the response the model simulates to the recorded commands.

**Segments.** Replayed open loop, the recorded torques do not hold the arm where it was: its links stand above
their joints, an unstable open-loop system whose prediction error grows like :math:`e^{\lambda t}`, and the
base's initial deflection is not measured. The recording is therefore cut into segments (default 1 s); each
starts from its own unknown state :math:`(q_j, v_j)` (tangent increments :math:`\xi_j` from a guess made of the
encoders and the static equilibrium) estimated with the parameters. Short segments keep the residual map close
to linear in the parameters from a start 50 % off, and its Jacobian well conditioned; segments are independent
(no continuity constraint: a segment's end is not required to meet the next one's start), which costs a little
information and keeps the Jacobian block-sparse.

**Sensitivities.** Forward, through the step: with :math:`z` the plant state of :mod:`fbmm.step_jacobian`,
:math:`S_{k+1} = A_k S_k + [P_k\ 0]` over each segment, :math:`A_k = \partial z_{k+1}/\partial z_k` and
:math:`P_k = \partial z_{k+1}/\partial p` from :class:`~fbmm.step_jacobian.StepLinearisation` (Pinocchio's ABA
derivatives, each element's :meth:`~fbmm.forces.ForceElement.param_derivatives`, central differences of the
friction solve), :math:`S_0 = \partial z_0/\partial \xi_j`. Forward rather than adjoint: the Gauss–Newton fit
needs the whole Jacobian of every residual (thousands of rows, tens of columns), which the forward pass gives in
one sweep while the adjoint needs one backward sweep per row. Both passes, the plain responses (the residuals) and
the sensitivities, are one native call per segment (``Engine.channel_pass``: the engine's own step replaying the
commands, the sensor readings, and the chain of the native step's derivatives); the Python step's pass is the
reference they are tested against, and answers for the derivatives the native step has not (the payload's). The
segments run on ``threads`` threads, each with its own native twin; the numbers do not depend on how many.

**Channels.** ``encoders`` (the actuated coordinates: the arm's joints and the drive; a free-flying base's
``x_b``, ``y_b`` are the world position of its origin and ``yaw_b`` its yaw, as odometry gives them),
``base_acceleration`` (3 per suspension point, world axes, the filtered accelerometers of :mod:`fbmm.sensors`),
``ee_force`` (3, world). Each residual column is weighted by its noise level (given, or estimated from the
recording's second differences), so that the fit's residual variance is about 1 where the model fits.

**Statistics.** At the optimum, the covariance of the estimate is :math:`s^2 (J^T J)^{-1}` (weighted Jacobian,
:math:`s^2` the residual variance per degree of freedom), of which the parameters' block is reported with
standard errors, the correlation matrix, and an identifiability verdict per parameter: not identifiable when its
standard error exceeds :data:`NOT_IDENTIFIABLE_REL_SE` of its value or when it lies along a direction of the
reduced Fisher matrix whose singular value is below :data:`SINGULAR_REL` of the largest.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy import linalg as scipy_linalg
from scipy import optimize

from fbmm.controller import Command, Measurement
from fbmm.core.compiled import divergence_error
from fbmm.errors import ModelError, ParameterError, ResultFileError, SimulationError
from fbmm.forces import LinearSuspension, PlaneContact, PointActuator, Tyre
from fbmm.result import Result, load_result
from fbmm.robot import Robot, load_robot
from fbmm.simulator import Simulator
from fbmm.step_jacobian import PAYLOAD, StepLinearisation, StepParameter

__all__ = ["Recording", "Fit", "FitParameter", "identify", "recording_from_result", "resolve_parameters",
           "predict", "CHANNELS", "CSV_UNITS", "write_template", "load_recording", "NOT_IDENTIFIABLE_REL_SE",
           "SINGULAR_REL", "parameter_names", "owners", "COVARIANCES", "validate", "Validation", "MISFIT_VARIANCE"]

#: The measured channels a recording may hold.
CHANNELS = ("encoders", "base_acceleration", "ee_force")
#: Units of the CSV columns by prefix.
CSV_UNITS = {"t": "s", "base_acceleration": "m/s^2", "ee_force": "N", "active": "N"}
#: A parameter whose standard error exceeds this fraction of its value is reported as not identifiable.
NOT_IDENTIFIABLE_REL_SE = 0.25
#: A direction of the (scaled) reduced Fisher matrix whose singular value is below this fraction of the largest is
#: unidentifiable; the parameters it mostly moves are reported.
SINGULAR_REL = 1e-8
#: A fit whose residual variance per degree of freedom exceeds this is a *misfit* (:attr:`Fit.fits_noise` False). The
#: residuals are weighted by the channels' noise, so a model that reproduces the recording leaves a variance of 1
#: (within ±sqrt(2/N)); well above it the optimum is a local one, or the model cannot reproduce the recording, and
#: the standard errors describe the neighbourhood of that wrong optimum (docs/design.md §12).
MISFIT_VARIANCE = 2.0
#: The error models of the standard errors: Newey–West (HAC) from the residuals sample by sample, or iid residuals.
COVARIANCES = ("hac", "iid")
#: Accelerometer samples left out at the start of each segment (the filter starts from zero there).
ACCEL_SKIP = 40
#: The growing horizons (fractions of each segment) of the start states' fits and of each stage's fit, each from
#: the last's solution, before the whole segments (docs/design.md §12).
HORIZONS = (0.25, 0.5)
#: The robot's linear stiffness attributes (a tyre's ``K2``, a suspension's ``k``): stage 1 starts them at the
#: common scale of their start values whose free segments' start states fit the recording best
#: (:func:`_stiffness_scale`), so that the model's base modes start near the recording's frequencies. A tyre's
#: quadratic ``K1`` is left as given: at the spatial robot's static compression (about 9 mm) the tangent stiffness
#: ``2 K1 δ + K2`` is 99.8 % ``K2``, and scaling K1 with it (to 3 times the truth, 50 % off) sent stage 1 to
#: K1 = 62,000 and c_t = 0.05 (cost 1.7e11).
STIFFNESS_ATTRS = ("K2", "k")
#: The scales :func:`_stiffness_scale` tries: ``2**(k/2)`` for k = -4..4 (0.25 to 4), then ``2**(±1/4)`` about the best.
STIFFNESS_SCALES = tuple(2.0 ** (k / 2) for k in range(-4, 5))
#: The free segments the scale's profile fits (the first ones).
STIFFNESS_SEGMENTS = 2
#: A warm-up stage (1 and 2) leaves out a segment whose start-state fit ends above this many times its noise cost
#: (half its number of residuals): replayed open loop, a segment where the arm's unstable dynamics amplify the
#: start's error beyond what a state fits (spatial, the fourth free segment at a start 50 % off: 7.5e10 against
#: about 3,800) would pull the stage's parameters to fit its drift. Stage 3 fits every segment again.
UNFITTED_COST = 100.0
#: Whether a segment's start guess is moved onto the penetration its measured normal force gives.
ONTO_CONTACT = True
#: Half width [samples] of the cubic fit to the encoders that gives a segment's start guess (position, velocity).
GUESS_HALF_WIDTH = 60
RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
ARG1 = pin.ArgumentPosition.ARG1


# -- the recording --------------------------------------------------------------------------------------------
@dataclass
class Recording:
    """What a robot's sensors recorded, and its commands, one row per step ``dt``.

    Attributes:
        t: Times [s], (N,), evenly spaced by ``dt``.
        dt: The sample period, also the model's step [s].
        channels: Measured channels by name (:data:`CHANNELS`), each (N, m): ``encoders`` (the actuated
            coordinates, [m] or [rad]), ``base_acceleration`` (3 per suspension point [m/s²]), ``ee_force`` (3 [N]).
        tau: The commanded generalised forces (N, nv) [N or N·m] (only the actuated coordinates act).
        active: Commanded active-actuator forces by actuator name, (N, size) [N].
        robot: Robot name; robot_params: its xacro parameters (the starting guesses of the model).
        surfaces: The surfaces as ``fbmm.Result.meta["surfaces"]`` lists them (point, normal, stiffness, ...).
        noise: Per-column noise standard deviation of each channel (None: estimated).
        truth: Parameters the recording was made with (synthetic recordings), for reports only.
        actuators: The run's point actuators that the robot does not carry, as ``fbmm.Result.meta
            ["added_actuators"]`` lists them (name, frames, direction, gate): the identified model replays their
            recorded commands (the paper's AVEE actuator of a scenario run), and the force sensor reads those at the EE.
    """

    t: np.ndarray
    dt: float
    channels: dict[str, np.ndarray]
    tau: np.ndarray
    active: dict[str, np.ndarray]
    robot: str
    robot_params: dict[str, Any] = field(default_factory=dict)
    surfaces: list[dict[str, Any]] = field(default_factory=list)
    noise: dict[str, np.ndarray] | None = None
    truth: dict[str, float] | None = None
    actuators: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


class _Encoders:
    """The encoders' reading of ``q``: the actuated coordinates (a free flyer's x, y and yaw in the world).

    Built once per robot: which configuration entry each encoder reads, and which are the free flyer's.
    """

    def __init__(self, robot: Robot) -> None:
        model = robot.model
        self.nv = robot.nv
        self.kinds: list[str] = []  # "q" (a joint's own coordinate), "x_b", "y_b", "yaw_b"
        self.idx: list[int] = []
        for iv in robot.actuated:
            name = robot.q_names[iv]
            if robot.root == "free_flyer" and iv < 6:
                if name not in ("x_b", "y_b", "yaw_b"):  # pragma: no cover - the drive of a free flyer is x, y, yaw
                    raise ParameterError("encoders", name, "x_b, y_b, yaw_b for a free-flying base")
                self.kinds.append(name)
                self.idx.append(-1)
            else:
                jid = next(j for j in range(1, model.njoints) if model.joints[j].idx_v == iv)
                self.kinds.append("q")
                self.idx.append(int(model.joints[jid].idx_q))
        self.actuated = [int(i) for i in robot.actuated]

    def values(self, q: np.ndarray) -> np.ndarray:
        """The readings of one configuration (nq,) or of many (n, nq)."""
        qs = np.atleast_2d(np.asarray(q, dtype=float))
        out = np.empty((qs.shape[0], len(self.kinds)))
        for col, (kind, i) in enumerate(zip(self.kinds, self.idx, strict=True)):
            if kind == "q":
                out[:, col] = qs[:, i]
            elif kind in ("x_b", "y_b"):
                out[:, col] = qs[:, 0 if kind == "x_b" else 1]
            else:  # yaw = atan2(R10, R00) of the unit quaternion (x, y, z, w) = q[3:7]
                x, y, z, w = qs[:, 3], qs[:, 4], qs[:, 5], qs[:, 6]
                out[:, col] = np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
        return out[0] if np.ndim(q) == 1 else out

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """``∂ encoders/∂δq`` (n_enc, nv) along tangent perturbations ``q ⊕ δq``."""
        return self.jacobians(np.asarray(q, dtype=float)[None])[0]

    def jacobians(self, qs: np.ndarray) -> np.ndarray:
        """:meth:`jacobian` of many configurations (n, nq): (n, n_enc, nv)."""
        qs = np.asarray(qs, dtype=float)
        rows = np.zeros((qs.shape[0], len(self.kinds), self.nv))
        rot = None
        for col, kind in enumerate(self.kinds):
            if kind == "q":
                rows[:, col, self.actuated[col]] = 1.0
                continue
            if rot is None:  # the rotation of the unit quaternion (x, y, z, w) = q[3:7], one per row
                x, y, z, w = qs[:, 3], qs[:, 4], qs[:, 5], qs[:, 6]
                rot = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                                np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                                np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)],
                               axis=1)
            if kind in ("x_b", "y_b"):
                rows[:, col, 0:3] = rot[:, 0 if kind == "x_b" else 1]  # p ⊕ δ = p + R δ_lin
            else:  # yaw = atan2(R10, R00), R ⊕ δω = R exp(δω×): ∂R/∂ω_a = R [e_a]×, whose column 0 is
                den = rot[:, 0, 0] ** 2 + rot[:, 1, 0] ** 2  # (0, R[:, 2] for a = 1 negated, R[:, 1] for a = 2)
                rows[:, col, 4] = (rot[:, 1, 0] * rot[:, 0, 2] - rot[:, 0, 0] * rot[:, 1, 2]) / den
                rows[:, col, 5] = (rot[:, 0, 0] * rot[:, 1, 1] - rot[:, 1, 0] * rot[:, 0, 1]) / den
        return rows


def _encoders(robot: Robot) -> _Encoders:
    """The robot's :class:`_Encoders` (cached on the robot object)."""
    enc = getattr(robot, "_fbmm_encoders", None)
    if enc is None or enc.nv != robot.nv:
        enc = _Encoders(robot)
        robot._fbmm_encoders = enc  # type: ignore[attr-defined]
    return enc


def _channel_names(robot: Robot) -> dict[str, list[str]]:
    """Column names of each channel for ``robot``."""
    points = list(robot.suspension_frames)
    return {"encoders": [robot.q_names[i] for i in robot.actuated],
            "base_acceleration": [f"{p}.{a}" for p in points for a in "xyz"],
            "ee_force": list("xyz")}


def _channels_from_states(sim: Simulator, q: np.ndarray, v: np.ndarray, normal_force: dict[str, np.ndarray],
                          friction: dict[str, np.ndarray], active: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The noise-free channels of a recorded run (rows = steps from a fresh sensor state)."""
    s = sim.setup
    robot, model = s.robot, s.model
    data = model.createData()
    n = len(q)
    enc = _encoders(robot).values(np.asarray(q))
    n_pts = len(s.accel_ids) - 1
    acc = np.zeros((n, 3 * n_pts))
    filt = np.zeros((n_pts, 3))
    prev = np.zeros((n_pts, 3))
    for k in range(n):
        pin.forwardKinematics(model, data, q[k], v[k])
        pin.updateFramePlacements(model, data)
        pts = np.array([pin.getFrameVelocity(model, data, fid, RF).linear for fid in s.accel_ids[1:]])
        if k > 0:
            filt = filt + s.alpha * ((pts - prev) / s.dt - filt)
        prev = pts
        acc[k] = filt.ravel()
    force = np.zeros((n, 3))
    for i in s.ee_surfaces:
        c = s.surfaces[i]
        force += normal_force[c.name][:, None] * c.normal
        force[1:] += friction[c.name][:-1]
    for act in s.sensed:  # the actuators at the sensor (one frame each), one step late as friction
        if act.name in active:
            force[1:] += np.asarray(active[act.name]).reshape(n, -1)[:-1, :1] * act.direction
    return {"encoders": enc, "base_acceleration": acc, "ee_force": force}


def recording_from_result(result: Result, noise: float = 0.01, seed: int = 0,
                          truth: Mapping[str, float] | None = None) -> Recording:
    """A recording of what the robot's sensors would have read in ``result``, with white noise.

    The channels are computed from the run's true states and forces, as :mod:`fbmm.sensors` forms them (the
    accelerometers' filter, the force sensor's one-step latency of friction and AVEE), then each column gets
    Gaussian noise of ``noise`` times its RMS (numpy's generator, ``seed``). The base's deflection is not
    recorded. The commands are the applied ``tau`` and the ``active.*`` forces.

    Raises:
        ParameterError: a result not recorded at every step, or a bad ``noise``.
    """
    meta = result.meta
    if int(meta.get("record_every", 1)) != 1:
        raise ParameterError("result", f"record_every = {meta.get('record_every')}",
                             "a result recorded at every step (record_every = 1)")
    if not (isinstance(noise, int | float) and 0.0 <= noise < 1.0):
        raise ParameterError("noise", noise, "a fraction of each channel's RMS in [0, 1)")
    robot = result.robot()
    surfaces = _surfaces(robot, meta.get("surfaces") or [])
    added = result.added_actuators()
    sim = Simulator(robot, surfaces, None, dt=float(meta["dt"]), engine="reference",
                    actuators=_actuators(surfaces, added))
    series = result.arrays
    active = _active_of(result)
    clean = _channels_of(sim, result, active)
    rng = np.random.default_rng(seed)
    channels, sigma = {}, {}
    for name, arr in clean.items():
        rms = np.sqrt(np.mean(arr * arr, axis=0))
        sigma[name] = (noise or 0.01) * rms  # a noise-free recording is weighted as with 1 % noise
        channels[name] = arr + rng.standard_normal(arr.shape) * (noise * rms)
    return Recording(np.asarray(series["t"]) - float(series["t"][0]), float(meta["dt"]), channels,
                     np.asarray(series["tau"]), active, robot.name, dict(meta.get("robot_params") or {}),
                     list(meta.get("surfaces") or []), sigma,
                     dict(truth) if truth is not None else None, added)


def _active_of(result: Result) -> dict[str, np.ndarray]:
    """A run's active actuators' recorded forces by name, one row per sample."""
    return {k.removeprefix("active."): np.asarray(v).reshape(len(result), -1)
            for k, v in result.arrays.items() if k.startswith("active.")}


def _channels_of(sim: Simulator, result: Result, active: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The sensor channels of a run of ``sim`` (:func:`_channels_from_states` on its recorded states and forces)."""
    series = result.arrays
    names = [c.name for c in sim.setup.surfaces]
    return _channels_from_states(sim, np.asarray(series["q"]), np.asarray(series["v"]),
                                 {m: np.asarray(series[f"contact.{m}.normal_force"]) for m in names},
                                 {m: np.asarray(series[f"contact.{m}.friction"]) for m in names}, active)


def _actuators(surfaces: Sequence[PlaneContact], described: Sequence[Mapping[str, Any]]) -> list[PointActuator]:
    """The point actuators ``described`` (name, frames, direction, gate: a surface's name or None)."""
    by_name = {srf.name: srf for srf in surfaces}
    out = []
    for d in described:
        try:
            gate = None if d.get("gate") is None else by_name[d["gate"]]
            out.append(PointActuator(list(d["frames"]), d.get("direction"), gate=gate, name=d["name"]))
        except (KeyError, TypeError) as exc:
            raise ParameterError("actuators", d, "an actuator as fbmm.Result.meta['added_actuators'] lists it "
                                 f"(name, frames, direction, gate: one of the surfaces {sorted(by_name)} or None)") \
                from exc
    return out


def _surfaces(robot: Robot, described: Sequence[Mapping[str, Any]]) -> list[PlaneContact]:
    out = []
    for d in described:
        try:
            out.append(PlaneContact(d["point"], d["normal"], d["stiffness"], d.get("damping", 0.0),
                                    d.get("mu", 0.0), frame=d.get("frame"), name=d.get("name", "contact")))
        except (KeyError, TypeError) as exc:
            raise ParameterError("surfaces", d, "a surface as fbmm.Result.meta['surfaces'] lists it (name, point, "
                                 "normal, stiffness, damping, mu, frame)") from exc
    return out


# -- parameters -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitParameter:
    """A parameter to fit: its name, the elements that share it, their attribute, its unit."""

    name: str
    ref: StepParameter
    unit: str

    def value(self, elements: Mapping[str, Any]) -> float:
        """The value the first element holds."""
        return float(getattr(elements[self.ref.elements[0]], self.ref.attr))


def owners(robot: Robot, elements: Sequence[Any]) -> dict[str, Any]:
    """What holds each fitted parameter, by the name a :class:`StepParameter` gives.

    The elements by their names, and the robot itself as ``"robot"`` (its :attr:`~fbmm.Robot.payload`).
    """
    return {PAYLOAD.elements[0]: robot, **{e.name: e for e in elements}}


def parameter_names(robot: Robot, surfaces: Sequence[PlaneContact]) -> dict[str, FitParameter]:
    """The parameters of ``robot`` and ``surfaces`` that can be fitted, by name.

    Tyres: ``K1`` [N/m²], ``K2`` [N/m], ``c_t`` [N·s/m] (shared by every tyre); suspensions: ``k`` [N/m], ``c``
    [N·s/m] (shared); each surface ``<name>.stiffness``, ``<name>.damping``, ``<name>.mu``, and for the first
    surface also ``wall_stiffness``, ``wall_damping``, ``mu`` (the scenarios' names); ``payload`` [kg], a point
    mass at the EE frame (:attr:`fbmm.Robot.payload`; fitted on a log scale as every parameter, so from a start
    > 0).
    """
    out: dict[str, FitParameter] = {}
    tyres = tuple(e.name for e in robot.force_elements if isinstance(e, Tyre))
    springs = tuple(e.name for e in robot.force_elements if isinstance(e, LinearSuspension))
    if tyres:
        out.update({"K1": FitParameter("K1", StepParameter(tyres, "K1"), "N/m²"),
                    "K2": FitParameter("K2", StepParameter(tyres, "K2"), "N/m"),
                    "c_t": FitParameter("c_t", StepParameter(tyres, "c"), "N·s/m")})
    if springs:
        out.update({"k": FitParameter("k", StepParameter(springs, "k"), "N/m"),
                    "c": FitParameter("c", StepParameter(springs, "c"), "N·s/m")})
    out["payload"] = FitParameter("payload", PAYLOAD, "kg")
    units = {"stiffness": "N/m", "damping": "N·s/m", "mu": "-"}
    for i, srf in enumerate(surfaces):
        for attr, unit in units.items():
            out[f"{srf.name}.{attr}"] = FitParameter(f"{srf.name}.{attr}", StepParameter((srf.name,), attr), unit)
            if i == 0:
                short = {"stiffness": "wall_stiffness", "damping": "wall_damping", "mu": "mu"}[attr]
                out[short] = FitParameter(short, StepParameter((srf.name,), attr), unit)
    return out


def resolve_parameters(robot: Robot, surfaces: Sequence[PlaneContact], names: Sequence[str]) -> list[FitParameter]:
    """The :class:`FitParameter` of each name (case-insensitive where that is unambiguous: ``k1`` is ``K1``).

    Raises:
        ParameterError: an unknown or repeated name (``fit``), naming the valid ones.
    """
    table = parameter_names(robot, surfaces)
    out: list[FitParameter] = []
    if not names:
        raise ParameterError("fit", list(names), f"one or more of {', '.join(table)}")
    for name in names:
        hit = table.get(name)
        if hit is None:
            folded = [k for k in table if k.lower() == str(name).lower()]
            hit = table[folded[0]] if len(folded) == 1 else None
        if hit is None:
            raise ParameterError("fit", name, f"a parameter of robot {robot.name!r} and its surfaces: "
                                 f"{', '.join(table)}")
        if any(p.ref == hit.ref for p in out):
            raise ParameterError("fit", name, "each parameter once")
        out.append(hit)
    return out


# -- the model ------------------------------------------------------------------------------------------------
class _Replay:
    """A controller that holds the recorded command of each step (open loop)."""

    def __init__(self, tau: np.ndarray, active: dict[str, np.ndarray], dt: float, t0: float) -> None:
        self.tau, self.active, self.dt, self.t0 = tau, active, dt, t0

    def reset(self, robot: Robot, measurement: Measurement) -> None:
        """Nothing to reset."""

    def __call__(self, t: float, measurement: Measurement) -> Command:
        k = min(len(self.tau) - 1, max(0, int(round((t - self.t0) / self.dt))))
        return Command(tau=self.tau[k], active={n: a[k] for n, a in self.active.items()})


@dataclass
class _Segment:
    start: int
    stop: int  # exclusive
    q_ref: np.ndarray
    v_ref: np.ndarray

    def truncated(self, fraction: float) -> _Segment:
        """The segment's first ``fraction`` (at least twice :data:`ACCEL_SKIP` samples), same start state."""
        n = self.stop - self.start
        return _Segment(self.start, self.start + min(n, max(2 * ACCEL_SKIP, int(fraction * n))), self.q_ref,
                        self.v_ref)


class _Problem:
    """The residuals and their Jacobian over segments, for parameter values ``p`` and segment states ``ξ``."""

    def __init__(self, rec: Recording, robot: Robot, surfaces: list[PlaneContact], params: list[FitParameter],
                 channels: Sequence[str], segment: float, progress: Callable[[str], None] | None) -> None:
        self.rec, self.robot, self.surfaces, self.params = rec, robot, surfaces, params
        self.channels = list(channels)
        self.progress = progress
        self.nv = robot.nv
        self.added = _actuators(surfaces, rec.actuators)
        self.sim_ref = Simulator(robot, surfaces, None, dt=rec.dt, engine="reference", actuators=self.added)
        self.lin = StepLinearisation(self.sim_ref.setup)
        self.elements = owners(robot, [*self.lin.passive, *self.lin.surfaces])
        self.start_values = np.array([p.value(self.elements) for p in params])
        self.act_names = list(self.sim_ref.setup.actuators)
        self.steps = 0
        self.n_fun = self.n_jac = 0
        n = len(rec)
        seg = max(2, int(round(segment / rec.dt)))
        bounds = list(range(0, n - 1, seg))
        if len(bounds) > 1 and n - 1 - bounds[-1] < seg // 2:
            bounds.pop()
        bounds.append(n - 1)
        self.segments = [_Segment(a, b, *self._guess(a)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        # columns that never change (the planar robot's y axis) carry nothing and are left out
        self.columns = {c: np.flatnonzero(np.ptp(rec.channels[c], axis=0) > 0.0) for c in self.channels}
        self.weights = {c: 1.0 / _noise(rec, c) for c in self.channels}
        self.n_p = len(params)
        self.n_x = self.n_p + 2 * self.nv * len(self.segments)
        self.best_x: np.ndarray | None = None
        self.best_cost = math.inf
        self.fd_states = False
        self.python_sensitivities = False  # the sensitivity pass on the Python step even with a native twin (tests)
        self.threads = 1  # the segments' passes on this many threads (native path), each with its own twin
        self._lock = threading.Lock()  # the counters, written from those threads
        self._python_step = threading.Lock()  # the Python step's one workspace (a thread's fallback pass)
        self.state_costs: dict[int, float] = {}  # each segment's start-state cost of the last fit_states

    @classmethod
    def sub(cls, full: _Problem, params: list[FitParameter], keep: list[int]) -> _Problem:
        """The problem of some parameters on some segments, sharing ``full``'s model (its element values)."""
        prob = copy.copy(full)
        prob.params = list(params)
        prob.segments = [full.segments[j] for j in keep]
        prob.start_values = np.array([p.value(full.elements) for p in params])
        prob.n_p = len(params)
        prob.n_x = prob.n_p + 2 * prob.nv * len(prob.segments)
        prob.steps = prob.n_fun = prob.n_jac = 0
        prob.best_x, prob.best_cost = None, math.inf
        return prob

    def _count(self, steps: int = 0, n_fun: int = 0, n_jac: int = 0) -> None:
        """Add to the simulated steps and evaluations (from any thread)."""
        with self._lock:
            self.steps += steps
            self.n_fun += n_fun
            self.n_jac += n_jac

    def _map(self, fn: Callable[[Any, Any], Any], items: Sequence[Any]) -> list[Any]:
        """``fn(engine, item)`` for every item, in order, on up to :attr:`threads` threads.

        Each thread takes every n-th item and its own native twin (``engine``; None on the Python path, which runs
        on the calling thread). The native pass releases the GIL, so the segments' passes run in parallel; the
        parameters are not changed while they do.
        """
        n = min(self.threads, len(items)) if self.lin.engine == "native" else 1
        if n <= 1:
            return [fn(None, item) for item in items]
        engines = self.lin.native_twins(n)

        def work(k: int) -> list[tuple[int, Any]]:
            return [(i, fn(engines[k], items[i])) for i in range(k, len(items), n)]

        out: list[Any] = [None] * len(items)
        with ThreadPoolExecutor(max_workers=n) as pool:
            for fut in [pool.submit(work, k) for k in range(n)]:
                for i, value in fut.result():
                    out[i] = value
        return out

    def in_contact(self, seg: _Segment) -> bool:
        """Whether the force sensor reads more than noise in a segment (5 noise levels)."""
        if "ee_force" not in self.rec.channels:
            return False
        force = self.rec.channels["ee_force"][seg.start:seg.stop]
        return bool(np.max(np.abs(force) - 5.0 * _noise(self.rec, "ee_force")) > 0.0)

    # the start guess of a segment: encoders (local quadratic fit) and the flexible coordinates in equilibrium
    def _guess(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        robot, rec = self.robot, self.rec
        enc = rec.channels["encoders"]
        lo, hi = max(0, k - GUESS_HALF_WIDTH), min(len(rec) - 1, k + GUESS_HALF_WIDTH)
        tt = rec.t[lo:hi + 1] - rec.t[k]
        coef = np.polyfit(tt, enc[lo:hi + 1], 3)
        pos, vel = coef[3], coef[2]
        q = robot.q0.copy()
        v = np.zeros(robot.nv)
        if robot.root == "free_flyer":
            names = [robot.q_names[i] for i in robot.actuated]
            x, y, yaw = (pos[names.index(n)] for n in ("x_b", "y_b", "yaw_b"))
            quat = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, yaw))
            q[0], q[1] = x, y
            q[3:7] = quat.coeffs()
            for j, iv in enumerate(robot.actuated):
                if iv >= 6:
                    q[self._iq(iv)] = pos[j]
                    v[iv] = vel[j]
            dx, dy, dyaw = (vel[names.index(n)] for n in ("x_b", "y_b", "yaw_b"))
            v[0], v[1], v[5] = math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy, dyaw
        else:
            for j, iv in enumerate(robot.actuated):
                q[self._iq(iv)] = pos[j]
                v[iv] = vel[j]
        force = None
        if "ee_force" in rec.channels:
            force = np.mean(rec.channels["ee_force"][lo:hi + 1], axis=0)
        q = robot.static_equilibrium(q, ee_force=force)
        return (self._onto_contact(q, v, k) if ONTO_CONTACT else q), v

    def _onto_contact(self, q: np.ndarray, v: np.ndarray, k: int) -> np.ndarray:
        """Move the flexible coordinates (least norm) onto each surface's penetration of its measured force.

        The penetration is the measured normal force over the current stiffness; the encoders' noise alone puts the
        tool millimetres off the surface (:data:`ONTO_CONTACT`). Where the sensor measures no force but the guess
        lies inside a surface (the static equilibrium of start values far off: the spatial robot on tyres 50 % too
        soft rolls its tool 0.38 m into the wall), the guess is moved onto the surface: a start inside it diverges
        at the first step and leaves its fit without a gradient.
        """
        rec, robot, model = self.rec, self.robot, self.robot.model
        if "ee_force" not in rec.channels or robot.flexible.size == 0:
            return q
        lo, hi = max(0, k - GUESS_HALF_WIDTH), min(len(rec) - 1, k + GUESS_HALF_WIDTH)
        force = np.mean(rec.channels["ee_force"][lo:hi + 1], axis=0)
        sigma = float(np.max(_noise(rec, "ee_force")))
        data = model.createData()
        for srf in self.lin.surfaces:
            f_n = float(force @ srf.normal)
            pin.framesForwardKinematics(model, data, q)
            if f_n > 10.0 * sigma:
                target = f_n / srf.stiffness
            elif srf.penetration(data.oMf[srf.frame_id].translation) > 0.0:
                target = 0.0  # no force measured: a guess inside the surface (soft start values) is moved onto it
            else:
                continue
            for _ in range(3):
                pin.computeJointJacobians(model, data, q)
                pin.updateFramePlacements(model, data)
                depth = srf.penetration(data.oMf[srf.frame_id].translation)
                row = -(srf.normal @ np.asarray(pin.getFrameJacobian(model, data, srf.frame_id, RF))[:3])
                flex = row[robot.flexible]
                if not float(flex @ flex) > 0.0:
                    break
                step = np.zeros(model.nv)
                step[robot.flexible] = flex * (target - depth) / float(flex @ flex)
                q = pin.integrate(model, q, step)
        return q

    def _iq(self, iv: int) -> int:
        model = self.robot.model
        return next(model.joints[j].idx_q for j in range(1, model.njoints) if model.joints[j].idx_v == iv)

    def set_params(self, p: np.ndarray) -> None:
        """Parameter values into the model (the step's elements, and the robot's for its static equilibria)."""
        own = owners(self.robot, [*self.robot.force_elements, *self.surfaces])
        for par, value in zip(self.params, p, strict=True):
            for name in par.ref.elements:
                setattr(self.elements[name], par.ref.attr, float(value))
                setattr(own[name], par.ref.attr, float(value))

    def _state(self, seg: _Segment, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return pin.integrate(self.robot.model, seg.q_ref, xi[:self.nv]), seg.v_ref + xi[self.nv:]

    def _rows(self, seg: _Segment) -> dict[str, np.ndarray]:
        """The sample indices of each channel used in a segment (relative to its start)."""
        n = seg.stop - seg.start
        rows = {"encoders": np.arange(0, n), "base_acceleration": np.arange(min(ACCEL_SKIP, n), n),
                "ee_force": np.arange(1, n)}
        return {c: rows[c] for c in self.channels}

    def split(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        p = np.exp(np.clip(x[:self.n_p], -10.0, 10.0)) * self.start_values
        xis = [x[self.n_p + 2 * self.nv * j:self.n_p + 2 * self.nv * (j + 1)] for j in range(len(self.segments))]
        return p, xis

    # -- plain responses (native engine) ----------------------------------------------------------------
    def _native_sim(self) -> tuple[Robot, list[PlaneContact]]:
        robot = copy.copy(self.robot)
        robot.force_elements = [copy.deepcopy(e) for e in self.robot.force_elements]
        surfaces = copy.deepcopy(self.surfaces)
        by_name = owners(robot, [*robot.force_elements, *surfaces])
        for par in self.params:
            for name in par.ref.elements:
                setattr(by_name[name], par.ref.attr, getattr(self.elements[name], par.ref.attr))
        return robot, surfaces

    def _replay(self, a: int, b: int, q0: np.ndarray, v0: np.ndarray) -> tuple[Simulator, Result]:
        """The native engine from ``(q0, v0)`` at sample ``a`` to sample ``b - 1``, the recorded commands replayed."""
        rec = self.rec
        robot, surfaces = self._native_sim()
        ctrl = _Replay(rec.tau[a:b], {n: rec.active[n][a:b] for n in rec.active if n in self.act_names},
                       rec.dt, 0.0)
        sim = Simulator(robot, surfaces, ctrl, dt=rec.dt, actuators=self.added)
        res = sim.run(sim.reset(q0, v0), (b - a - 1) * rec.dt)
        self._count(steps=b - a - 1)
        return sim, res

    def simulate(self, seg: _Segment, xi: np.ndarray, engine: Any = None) -> dict[str, np.ndarray]:
        """The predicted channels of one segment (native engine, the recorded commands replayed).

        In one native call (:meth:`_native_channels`, on ``engine``: a twin of :meth:`_map`'s, default the first)
        where the step has a native twin; else through a :class:`Simulator` with a Python controller replaying the
        commands (:meth:`_replay`), the same numbers.
        """
        if self.lin.engine == "native":
            return self._native_channels(seg, xi, None, [], engine)[0]
        sim, res = self._replay(seg.start, seg.stop, *self._state(seg, xi))
        return _channels_of(sim, res, _active_of(res))

    def _commands(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """The recorded commands of samples ``a`` to ``b - 1``.

        The joints' (n, nv) and the active actuators' in the engine's order (n, n_active; an actuator the recording
        lacks commands zero).
        """
        rec, s = self.rec, self.lin.setup
        cols = [np.asarray(rec.active[nm][a:b], dtype=float).reshape(b - a, -1) if nm in rec.active
                else np.zeros((b - a, s.actuators[nm].size)) for nm in self.act_names]
        return (np.ascontiguousarray(rec.tau[a:b], dtype=float),
                np.ascontiguousarray(np.hstack(cols) if cols else np.zeros((b - a, 0))))

    def _native_pass(self, a: int, b: int, q0: np.ndarray, v0: np.ndarray, s0: np.ndarray | None,
                     refs: Sequence[StepParameter], engine: Any = None) -> dict[str, Any]:
        """``Engine.channel_pass`` of samples ``a`` to ``b - 1`` from ``(q0, v0)``, its steps counted.

        On ``engine`` (default the first twin). The caller looks at its ``status``.
        """
        lin = self.lin
        tau, active = self._commands(a, b)
        eng = lin._native_engine() if engine is None else engine
        out = eng.channel_pass(q0, v0, a, tau, active, np.zeros((0, 0)) if s0 is None else s0,
                               lin._element_indices(refs))
        self._count(steps=b - a if s0 is not None else b - a - 1)
        return dict(out)

    def _native_channels(self, seg: _Segment, xi: np.ndarray, s0: np.ndarray | None,
                         refs: Sequence[StepParameter], engine: Any = None
                         ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The channels of one segment replayed by the native twin (``Engine.channel_pass``).

        With ``s0``, also their derivatives along the sensitivities from ``S_0 = s0`` (in ``refs`` in its first
        columns).

        With ``s0`` the pass goes past the engine's limits, as the Python step does; where it reaches a state that
        is not finite, the Python step's pass answers instead (its numbers, not finite either).

        Raises:
            SimulationError: the plain replay diverged (the reference engine's message).
        """
        lin, n = self.lin, seg.stop - seg.start
        out = self._native_pass(seg.start, seg.stop, *self._state(seg, xi), s0, refs, engine)
        if out["status"] is not None:
            if s0 is not None:
                return self._python_sensitivities(seg, xi, bool(refs))
            raise divergence_error(lin.setup, None, out["status"])
        q = np.asarray(out["q"])
        enc = _encoders(self.robot)
        vals = {"encoders": enc.values(q), "base_acceleration": np.asarray(out["accel"])[:, 3:],
                "ee_force": np.asarray(out["force"])}
        if s0 is None:
            return vals, {}
        n_th, n3 = s0.shape[1], np.asarray(out["accel"]).shape[1]
        d_q = np.asarray(out["d_q"]).reshape(n, self.nv, n_th)
        ders = {"encoders": enc.jacobians(q) @ d_q,
                "base_acceleration": np.asarray(out["d_accel"]).reshape(n, n3, n_th)[:, 3:],
                "ee_force": np.asarray(out["d_force"]).reshape(n, 3, n_th)}
        return vals, ders

    def residual_segment(self, seg: _Segment, pred: dict[str, np.ndarray]) -> np.ndarray:
        rows = self._rows(seg)
        out = []
        for c in self.channels:
            cols = self.columns[c]
            meas = self.rec.channels[c][seg.start:seg.stop]
            out.append(((pred[c] - meas) * self.weights[c])[rows[c]][:, cols].ravel())
        return np.concatenate(out)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        p, xis = self.split(x)
        self.set_params(p)
        self._count(n_fun=1)

        def one(engine: Any, item: tuple[_Segment, np.ndarray]) -> np.ndarray:
            seg, xi = item
            try:
                return self.residual_segment(seg, self.simulate(seg, xi, engine))
            except (SimulationError, ParameterError):  # a trial point far off (diverged, non-finite): a large
                return np.full(self.n_rows(seg), 1e6)  # residual sends the step back

        r = np.concatenate(self._map(one, list(zip(self.segments, xis, strict=True))))
        cost = 0.5 * float(r @ r)
        if cost < self.best_cost:
            self.best_cost, self.best_x = cost, x.copy()
        return r

    def jacobian_fd(self, x: np.ndarray) -> list[np.ndarray]:
        """Forward differences of simulations (the anchors' method), by segment as :meth:`jacobian_blocks`.

        One perturbed simulation of every segment per parameter, one of its own segment per state column; the
        segments on :attr:`threads` threads, as the analytic Jacobian's.
        """
        self._count(n_jac=1)
        p, xis = self.split(x)
        self.set_params(p)
        items = list(zip(self.segments, xis, strict=True))

        def plain(engine: Any, item: tuple[_Segment, np.ndarray]) -> np.ndarray:
            return self.residual_segment(item[0], self.simulate(*item, engine))

        base = self._map(plain, items)
        blocks = [np.zeros((len(b), self.n_p + 2 * self.nv)) for b in base]
        for m in range(self.n_p):
            h = 1e-6
            xp = x.copy()
            xp[m] += h
            self.set_params(self.split(xp)[0])
            for blk, r, r0 in zip(blocks, self._map(plain, items), base, strict=True):
                blk[:, m] = (r - r0) / h
        self.set_params(p)

        def states(engine: Any, j: int) -> np.ndarray:
            seg, xi = items[j]
            cols = []
            for c in range(2 * self.nv):
                xp = xi.copy()
                xp[c] += 1e-7
                cols.append((self.residual_segment(seg, self.simulate(seg, xp, engine)) - base[j]) / 1e-7)
            return np.column_stack(cols)

        for blk, own in zip(blocks, self._map(states, list(range(len(items)))), strict=True):
            blk[:, self.n_p:] = own
        if self.progress is not None:
            self.progress(f"  finite differences: {len(items)} segments")
        return blocks

    def n_rows(self, seg: _Segment) -> int:
        """The number of residuals of a segment."""
        rows = self._rows(seg)
        return sum(len(rows[c]) * len(self.columns[c]) for c in self.channels)

    # -- sensitivities (native pass, or the Python step's) -----------------------------------------------
    def sensitivities(self, seg: _Segment, xi: np.ndarray, with_params: bool = True, engine: Any = None
                      ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Channels and their derivatives ``∂y/∂(p, ξ)`` (rows, m, n_p + 2nv) over one segment.

        In one native call (:meth:`_native_channels`) where the step has a native twin and no parameter is the
        payload (its derivative is the Python step's); else, or with :attr:`python_sensitivities`, step by step on
        the Python step (:class:`~fbmm.step_jacobian.StepLinearisation`). The two are equal to rounding
        (tests/test_identify.py).

        Without ``with_params`` the parameters' columns are left zero and the step is not differentiated in them
        (a start-state fit needs only the states').
        """
        refs = [p.ref for p in self.params] if with_params else []
        if self.lin.engine == "native" and not self.python_sensitivities and PAYLOAD not in refs:
            return self._native_channels(seg, xi, self._start_sensitivity(seg, xi), refs, engine)
        return self._python_sensitivities(seg, xi, with_params)

    def _start_sensitivity(self, seg: _Segment, xi: np.ndarray) -> np.ndarray:
        """``S_0 = ∂z_0/∂(p, ξ)`` (nz, n_p + 2nv): the start state's tangent increment and velocity."""
        lin, nv = self.lin, self.nv
        sl = lin.slices
        sens = np.zeros((lin.nz, self.n_p + 2 * nv))
        sens[sl["dq"], self.n_p:self.n_p + nv] = pin.dIntegrate(lin.model, seg.q_ref, xi[:nv], ARG1)
        sens[sl["v"], self.n_p + nv:] = np.eye(nv)
        return sens

    def _python_sensitivities(self, seg: _Segment, xi: np.ndarray, with_params: bool
                              ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """:meth:`sensitivities` step by step on the Python step (one thread at a time: one workspace)."""
        with self._python_step:
            return self._python_sensitivities_locked(seg, xi, with_params)

    def _python_sensitivities_locked(self, seg: _Segment, xi: np.ndarray, with_params: bool
                                     ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        lin, rec, robot = self.lin, self.rec, self.robot
        s = lin.setup
        model, nv, dt = lin.model, self.nv, rec.dt
        sl = lin.slices
        n_th = self.n_p + 2 * nv
        q, v = self._state(seg, xi)
        sens = self._start_sensitivity(seg, xi)
        refs = [p.ref for p in self.params] if with_params else []
        tau, active = self._commands(seg.start, seg.stop)
        n = seg.stop - seg.start
        n3 = 3 * (len(s.accel_ids) - 1)
        vals = {"encoders": np.zeros((n, len(robot.actuated))), "base_acceleration": np.zeros((n, n3)),
                "ee_force": np.zeros((n, 3))}
        ders = {c: np.zeros((n, vals[c].shape[1], n_th)) for c in vals}
        lat_val = np.zeros(lin.n_latency)
        lat_der = np.zeros((lin.n_latency, n_th))
        encoders = _encoders(robot)
        acc = np.zeros(3 * len(s.accel_ids))
        prev = np.zeros(3 * len(s.accel_ids))
        for i in range(n):
            k = seg.start + i
            vals["encoders"][i] = encoders.values(q)
            ders["encoders"][i] = encoders.jacobian(q) @ sens[sl["dq"]]
            jac = lin.jacobian(q, v, tau[i], active[i], k * dt, has_prev=i > 0, params=refs)
            self._count(steps=1)
            # the force sensor at this step: normal forces now, friction and AVEE of the previous step
            force, d_force = np.zeros(3), np.zeros((3, n_th))
            for j in s.ee_surfaces:
                c = lin.surfaces[j]
                fn, d_q, d_v = c.normal_force_derivatives(model, lin.data, q, v)
                d_fn = np.zeros(n_th)
                d_fn += d_q @ sens[sl["dq"]] + d_v @ sens[sl["v"]]
                if refs:
                    dp = c.normal_force_param_derivatives(model, lin.data, q, v)
                    for m, par in enumerate(self.params):
                        if c.name in par.ref.elements:
                            d_fn[m] += dp[par.ref.attr]
                force += fn * c.normal + lat_val[3 * j:3 * j + 3]
                d_force += np.outer(c.normal, d_fn) + lat_der[3 * j:3 * j + 3]
            if s.sensed:
                force += lat_val[-3:]
                d_force += lat_der[-3:]
            vals["ee_force"][i], ders["ee_force"][i] = force, d_force
            # the latency forces this step leaves (values from a friction solve at this state)
            assert jac.latency is not None
            lat_val = jac.latency
            lat_der = jac.latency_z @ sens
            new = jac.A @ sens
            if refs:
                lat_der[:, :self.n_p] += jac.latency_p
                new[:, :self.n_p] += jac.P
            sens = new
            # the accelerometers after this step's update
            pts = np.concatenate([pin.getFrameVelocity(model, lin.data, fid, RF).linear for fid in s.accel_ids])
            if i > 0:
                acc = acc + s.alpha * ((pts - prev) / dt - acc)
            prev = pts
            vals["base_acceleration"][i] = acc[3:]
            ders["base_acceleration"][i] = sens[sl["acc"]][3:]
            q, v = jac.q_next, jac.v_next
        return vals, ders

    def segment_jacobian(self, seg: _Segment, xi: np.ndarray, p: np.ndarray, with_params: bool = True,
                         engine: Any = None) -> np.ndarray:
        """The weighted Jacobian of one segment's residuals in ``(log p, ξ)`` (rows, n_p + 2nv)."""
        _, ders = self.sensitivities(seg, xi, with_params, engine)
        rows = self._rows(seg)
        mats = []
        for c in self.channels:
            d = (ders[c] * self.weights[c][None, :, None])[rows[c]][:, self.columns[c]]
            mats.append(d.reshape(-1, d.shape[-1]))
        blk = np.vstack(mats)
        blk[:, :self.n_p] *= p  # x is log(p / p_start)
        return blk

    def jacobian_blocks(self, x: np.ndarray) -> list[np.ndarray]:
        """The weighted Jacobian of :meth:`residuals`, by segment.

        Block ``j`` (its rows, n_p + 2nv) holds the columns of the parameters and of segment ``j``'s own start
        state, the only ones its residuals depend on.
        """
        p, xis = self.split(x)
        self.set_params(p)
        self._count(n_jac=1)
        t0 = time.perf_counter()
        blocks = self._map(lambda engine, item: self.segment_jacobian(item[0], item[1], p, engine=engine),
                           list(zip(self.segments, xis, strict=True)))
        if self.progress is not None:
            self.progress(f"  sensitivities: {len(self.segments)} segments ({time.perf_counter() - t0:.1f} s)")
        return blocks

    def dense(self, blocks: Sequence[np.ndarray]) -> np.ndarray:
        """The whole Jacobian (rows, n_x) of :meth:`jacobian_blocks`' blocks."""
        n_p, n_own = self.n_p, 2 * self.nv
        out = np.zeros((sum(b.shape[0] for b in blocks), self.n_x))
        row = 0
        for j, blk in enumerate(blocks):
            out[row:row + blk.shape[0], :n_p] = blk[:, :n_p]
            out[row:row + blk.shape[0], n_p + n_own * j:n_p + n_own * (j + 1)] = blk[:, n_p:]
            row += blk.shape[0]
        return out

    def fit_states(self, x: np.ndarray, max_nfev: int, skip: Sequence[int] = (),
                   before: Mapping[int, tuple[_Segment, np.ndarray]] | None = None) -> np.ndarray:
        """Each segment's start state fitted alone with the parameters held (segments ``skip`` kept as they are).

        On a growing horizon (:data:`HORIZONS` of the segment, each fit from the last's state): over a
        short horizon the open-loop response is close to linear in the start state, which a guess far off (the
        base's unmeasured roll rate) needs; the whole segment's fit then starts near its optimum.

        Two starts are fitted where the segment before has a fitted state (the one before it in this problem, or
        ``before[j]``: a segment of another stage and its state): the guess from the encoders, and the state that
        the segment before reaches at this one's start (:meth:`carried`), which knows the unmeasured base rates
        the encoders do not give; the fit with the lower cost is kept. At a contact onset the guess alone can
        end in a wrong basin (planar seed 1006, 50 % off: cost 9.1e6 where the noise gives about 1,700) that
        then pulls the stage's parameters to a wrong optimum.
        """
        p, xis = self.split(x)
        self.set_params(p)
        out = x.copy()
        fitted: dict[int, np.ndarray] = {}
        self.state_costs = {}
        # the guesses' fits depend on nothing else (on threads); the carried starts on the fit before (in order)
        todo = [j for j in range(len(self.segments)) if j not in skip]
        guessed = dict(zip(todo, self._map(lambda engine, j: self.fit_state_growing(
            self.segments[j], xis[j], p, max_nfev, engine), todo), strict=True))
        for j, (whole, xi) in enumerate(zip(self.segments, xis, strict=True)):
            if j in skip:
                fitted[j] = xi
                continue
            best, best_cost = guessed[j]
            prev = (before or {}).get(j)
            if j - 1 in fitted and self.segments[j - 1].stop == whole.start:
                prev = (self.segments[j - 1], fitted[j - 1])
            carried = None if prev is None else self.carried(prev[0], prev[1], whole)
            if carried is not None:
                z, cost = self.fit_state_growing(whole, carried, p, max_nfev)
                if cost < best_cost:
                    best, best_cost = z, cost
            fitted[j] = best
            self.state_costs[j] = best_cost
            out[self.n_p + 2 * self.nv * j:self.n_p + 2 * self.nv * (j + 1)] = best
            if self.progress is not None:
                self.progress(f"  start state of segment {j + 1}/{len(self.segments)}: cost {best_cost:.6g} "
                              f"(of {'2 starts' if carried is not None else '1 start'}) [{self.steps} steps]")
        return out

    def carried(self, prev: _Segment, xi: np.ndarray, seg: _Segment) -> np.ndarray | None:
        """The start state of ``seg`` that the segment ``prev`` (ending where it starts) reaches from ``xi``.

        Relative to ``seg``'s guess (``q_ref``, ``v_ref``); None if the simulation fails.
        """
        if prev.stop != seg.start:
            raise ValueError("carried: the segments are not consecutive")
        try:
            if self.lin.engine == "native":
                out = self._native_pass(prev.start, seg.start + 1, *self._state(prev, xi), None, [])
                if out["status"] is not None:
                    return None
                q_end, v_end = np.asarray(out["q"])[-1], np.asarray(out["v"])[-1]
            else:
                _, res = self._replay(prev.start, seg.start + 1, *self._state(prev, xi))
                q_end, v_end = np.asarray(res.q)[-1], np.asarray(res.v)[-1]
        except (SimulationError, ParameterError):
            return None
        if not (np.all(np.isfinite(q_end)) and np.all(np.isfinite(v_end))):
            return None
        return np.concatenate([pin.difference(self.robot.model, seg.q_ref, q_end), v_end - seg.v_ref])

    def fit_state_growing(self, seg: _Segment, xi: np.ndarray, p: np.ndarray, max_nfev: int, engine: Any = None
                          ) -> tuple[np.ndarray, float]:
        """One segment's start state fitted on the growing horizon, and its cost over the whole segment.

        The horizons are :data:`HORIZONS`, then the whole segment.
        """
        cost = math.nan
        for frac in (*HORIZONS, 1.0):
            xi, cost = self._fit_state(seg.truncated(frac), xi, p, max_nfev, engine)
        return xi, cost

    def noise_cost(self, seg: _Segment) -> float:
        """The cost the noise alone leaves on a segment: half its number of (noise-weighted) residuals."""
        return 0.5 * self.n_rows(seg)

    def _fit_state(self, seg: _Segment, xi: np.ndarray, p: np.ndarray, max_nfev: int, engine: Any = None
                   ) -> tuple[np.ndarray, float]:
        """One segment's start state by least squares over the segment ``seg``, and its cost.

        The parameters ``p`` are held.
        """
        def fun(z: np.ndarray) -> np.ndarray:
            self._count(n_fun=1)
            try:
                return self.residual_segment(seg, self.simulate(seg, z, engine))
            except (SimulationError, ParameterError):
                return np.full(self.n_rows(seg), 1e6)

        def jac(z: np.ndarray) -> np.ndarray:
            self._count(n_jac=1)
            if self.fd_states:
                base = fun(z)
                cols = []
                for c in range(z.size):
                    zp = z.copy()
                    zp[c] += 1e-7
                    cols.append((fun(zp) - base) / 1e-7)
                return np.column_stack(cols)
            return self.segment_jacobian(seg, z, p, with_params=False, engine=engine)[:, self.n_p:]

        sol = optimize.least_squares(fun, xi, jac=jac, method="lm", x_scale="jac", max_nfev=max_nfev)
        return np.asarray(sol.x), float(sol.cost)


def _noise(rec: Recording, channel: str) -> np.ndarray:
    """Per-column noise level of a channel: the recording's, or estimated from its second differences."""
    if channel not in rec.channels:
        raise ParameterError("channels", channel, f"channels the recording has: {', '.join(rec.channels)}")
    if rec.noise is not None and channel in rec.noise:
        sigma = np.asarray(rec.noise[channel], dtype=float)
    else:
        y = rec.channels[channel]
        sigma = np.std(y[2:] - 2 * y[1:-1] + y[:-2], axis=0) / math.sqrt(6.0)
    scale = float(np.max(sigma)) if sigma.size and np.max(sigma) > 0 else 1.0
    return np.maximum(sigma, 1e-3 * scale)  # a column with no signal and no noise (the planar robot's y)


# -- the fit --------------------------------------------------------------------------------------------------
@dataclass
class Fit:
    """The outcome of :func:`identify`.

    Attributes:
        names, units: The fitted parameters.
        start, estimate, stderr: Start values, estimates and standard errors (same units).
        correlation: The parameters' correlation matrix.
        identifiable: Per parameter, whether the recording determines it (see the module docstring).
        notes: Why a parameter is not identifiable, per name.
        singular_values: Of the scaled reduced Fisher matrix (largest first).
        residual_rms: Per channel, RMS of the residual per column (unweighted units); noise: the noise levels used.
        converged: Whether least_squares met its tolerances; message: its message. A converged fit may still be a
            misfit (:attr:`fits_noise`, :meth:`verdict`).
        cost: Final cost (half the weighted sum of squares); sigma2: residual variance per degree of freedom.
        steps: Simulated steps (plain and sensitivity passes); n_fun, n_jac: evaluations; wall: seconds.
        jacobian: ``"analytic"`` or ``"fd"``.
        truth: The recording's truth when it has one.
        states: Each segment's estimated initial ``(q, v)``.
        segments: The segments' sample ranges.
        stderr_iid: The standard errors of independent residuals of equal variance (``s²(JᵀJ)⁻¹``), beside
            ``stderr`` when that is the segments' sandwich.
        covariance: What ``stderr`` and ``correlation`` come from (:data:`COVARIANCES`).
    """

    names: list[str]
    units: list[str]
    start: np.ndarray
    estimate: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray
    identifiable: list[bool]
    notes: dict[str, str]
    singular_values: np.ndarray
    residual_rms: dict[str, np.ndarray]
    noise: dict[str, np.ndarray]
    converged: bool
    message: str
    cost: float
    sigma2: float
    steps: int
    n_fun: int
    n_jac: int
    wall: float
    jacobian: str
    truth: dict[str, float] | None = None
    states: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    segments: list[tuple[int, int]] = field(default_factory=list)
    stderr_iid: np.ndarray | None = None
    covariance: str = "iid"

    @property
    def fits_noise(self) -> bool:
        """Whether the residuals are at the noise level (:data:`MISFIT_VARIANCE`): False at a local minimum."""
        return bool(self.sigma2 <= MISFIT_VARIANCE)

    def verdict(self) -> str:
        """One line: whether the fit reached the noise, and what to do when it did not."""
        if self.fits_noise:
            return f"the residuals are at the noise level (variance {self.sigma2:.3g})"
        return (f"MISFIT: the residual variance is {self.sigma2:.3g} times the noise's (above {MISFIT_VARIANCE:g}): a "
                "local minimum or a model that cannot reproduce the recording; the standard errors do not hold; "
                "start from other values (--start)")

    def table(self) -> str:
        """The estimates ± standard error beside the start (and the truth when known), one line each."""
        lines = [f"{'parameter':<16} {'start':>12} {'estimate':>12} {'± SE':>10} {'truth':>12}  identifiable"]
        for i, name in enumerate(self.names):
            truth = "" if not self.truth or name not in self.truth else f"{self.truth[name]:12.5g}"
            flag = "yes" if self.identifiable[i] else f"NO: {self.notes.get(name, '')}"
            lines.append(f"{name:<16} {self.start[i]:12.5g} {self.estimate[i]:12.5g} {self.stderr[i]:10.3g} "
                         f"{truth:>12}  {flag}")
        if not self.fits_noise:
            lines.append(self.verdict())
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly numbers."""
        return {"parameters": [{"name": n, "unit": u, "start": float(s), "estimate": float(e), "stderr": float(se),
                                "identifiable": ok, "note": self.notes.get(n, ""),
                                "truth": None if not self.truth else self.truth.get(n)}
                               for n, u, s, e, se, ok in zip(self.names, self.units, self.start, self.estimate,
                                                             self.stderr, self.identifiable, strict=True)],
                "correlation": self.correlation.tolist(), "singular_values": self.singular_values.tolist(),
                "residual_rms": {k: v.tolist() for k, v in self.residual_rms.items()},
                "noise": {k: v.tolist() for k, v in self.noise.items()},
                "converged": self.converged, "message": self.message, "cost": self.cost, "sigma2": self.sigma2,
                "fits_noise": self.fits_noise, "verdict": self.verdict(),
                "simulated_steps": self.steps, "n_fun": self.n_fun, "n_jac": self.n_jac, "wall_s": self.wall,
                "jacobian": self.jacobian, "segments": self.segments, "covariance": self.covariance,
                "stderr_iid": None if self.stderr_iid is None else
                dict(zip(self.names, (float(x) for x in self.stderr_iid), strict=True))}


def _add_counts(counters: dict[str, int], prob: _Problem) -> None:
    """Add a (sub-)problem's simulated steps and evaluations (the keys of ``counters``) into ``counters``."""
    for key in counters:
        counters[key] += getattr(prob, key)


def _stiffness_scale(full: _Problem, own: list[FitParameter], free: list[int], state_nfev: int,
                     progress: Callable[[str], None] | None, counters: dict[str, int], fd: bool = False) -> float:
    """The common scale of the robot's stiffness parameters at which its free motion fits best; set into ``full``.

    A start far off puts the model's base modes at frequencies the recording does not have, and over a segment the
    response then drifts out of phase: no start state fits it (spatial robot, 50 % off: start-state costs
    3.6e6-5.2e10 where the noise gives about 4,500) and the stage's Levenberg-Marquardt leaves for a wrong optimum
    (docs/design.md §12). Every stiffness in :data:`STIFFNESS_ATTRS` among ``own`` is scaled by one factor (their
    ratios kept: the frequencies move together), each scale of :data:`STIFFNESS_SCALES` is scored by the
    start-state fits' cost on the first :data:`STIFFNESS_SEGMENTS` free segments (their own guesses), and the best
    is refined by ``2**(±1/4)``. Only when the given start does not fit them (a cost above :data:`UNFITTED_COST`
    times their noise cost): a start that fits (the planar experiment's, 50 % off) is kept and costs one scale.
    Returns the scale (1.0 with no stiffness among ``own``, or when no scale gives a finite cost); the profile's
    simulated steps and evaluations are added to ``counters``.
    """
    stiff = [p for p in own if p.ref.attr in STIFFNESS_ATTRS]
    if not stiff or not free:
        return 1.0
    prob = _Problem.sub(full, stiff, free[:STIFFNESS_SEGMENTS])
    prob.fd_states = fd  # the state fits' Jacobians as the fit's (finite differences for jacobian="fd")
    base = np.array([p.value(full.elements) for p in stiff])
    nv = full.nv

    def cost(scale: float) -> float:
        """The start-state fits' cost at ``scale``; infinite where the model has no equilibrium or fails."""
        prob.set_params(base * scale)
        try:
            for seg in prob.segments:
                seg.q_ref, seg.v_ref = full._guess(seg.start)
            fits = prob._map(lambda engine, seg: prob.fit_state_growing(seg, np.zeros(2 * nv), base * scale,
                                                                         state_nfev, engine), prob.segments)
        except (ModelError, SimulationError, ParameterError):
            return math.inf
        return float(sum(cost for _, cost in fits))

    at_start = cost(1.0)
    noise = sum(prob.noise_cost(seg) for seg in prob.segments)
    if at_start <= UNFITTED_COST * noise:  # the given start already fits the free motion: nothing to profile
        if progress is not None:
            progress(f"{', '.join(p.name for p in stiff)}: the given start fits the free motion (start-state cost "
                     f"{at_start:.6g}, noise about {noise:.6g}); no profile")
        _add_counts(counters, prob)
        return 1.0
    scores = {1.0: at_start, **{scale: cost(scale) for scale in STIFFNESS_SCALES if scale != 1.0}}
    best = min(scores, key=lambda k: scores[k])
    if math.isfinite(scores[best]):
        for scale in (best * 2.0 ** -0.25, best * 2.0 ** 0.25):
            scores[scale] = cost(scale)
        best = min(scores, key=lambda k: scores[k])
    if not math.isfinite(scores[best]):  # no scale fits at all: the given start stands
        best = 1.0
    prob.set_params(base * best)
    for seg in prob.segments:
        seg.q_ref, seg.v_ref = full._guess(seg.start)
    _add_counts(counters, prob)
    if progress is not None:
        progress(f"{', '.join(p.name for p in stiff)}: start at {best:.3g} times the given (the free segments' "
                 f"start-state cost {scores[best]:.6g}; at 1: {scores[1.0]:.6g}) [{prob.steps} steps]")
    return best


def _drop_unfitted(full: _Problem, prob: _Problem, x: np.ndarray, keep: list[int], names: list[FitParameter],
                   counters: dict[str, int], progress: Callable[[str], None] | None
                   ) -> tuple[_Problem, np.ndarray, list[int]]:
    """A warm-up stage's problem without its segments that no start state fits (:data:`UNFITTED_COST`).

    ``prob`` is the stage's problem on the segments ``keep`` of ``full`` after :meth:`_Problem.fit_states`, ``x`` its
    vector. Returns the problem, vector and segments without those whose start-state cost is above
    :data:`UNFITTED_COST` times their noise cost (half their residuals); the one nearest its limit is kept if none
    is below. Left out here, they are fitted again in stage 3. ``prob``'s counts go to ``counters`` when it is
    replaced.
    """
    limit = {j: UNFITTED_COST * prob.noise_cost(seg) for j, seg in enumerate(prob.segments)}
    good = [j for j in range(len(keep)) if prob.state_costs.get(j, 0.0) <= limit[j]]
    if len(good) == len(keep):
        return prob, x, keep
    if not good:
        good = [min(range(len(keep)), key=lambda j: prob.state_costs.get(j, math.inf) / limit[j])]
    if progress is not None:
        left = [keep[j] + 1 for j in range(len(keep)) if j not in good]
        progress(f"  left out of this stage (no start state fits them to {UNFITTED_COST:g} times the noise): "
                 f"segment(s) {', '.join(map(str, left))}")
    new_keep = [keep[j] for j in good]
    sub = _Problem.sub(full, names, new_keep)
    sub.fd_states = prob.fd_states
    _add_counts(counters, prob)
    n = 2 * prob.nv
    x_new = np.concatenate([x[:prob.n_p], *[x[prob.n_p + n * j:prob.n_p + n * (j + 1)] for j in good]])
    return sub, x_new, new_keep


def _threads(threads: int | None) -> int:
    """The ``threads`` argument of :func:`identify` and :func:`validate`: None is the machine's cores."""
    if threads is None:
        return os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ParameterError("threads", threads, "an integer >= 1")
    return threads


def identify(recording: Recording, fit: Sequence[str], *, start: Mapping[str, float] | None = None,
             channels: Sequence[str] = CHANNELS, segment: float = 0.5, jacobian: str = "analytic",
             max_nfev: int = 60, state_nfev: int = 20, staged: bool = True, robot: Robot | None = None,
             covariance: str = "hac", profile_stiffness: bool = True, threads: int | None = None,
             progress: Callable[[str], None] | None = None) -> Fit:
    """Fit the parameters ``fit`` to ``recording`` (see the module docstring).

    With ``staged`` (the default) the fit runs in three stages, each a ``least_squares`` (Levenberg–Marquardt) from
    the start states that :meth:`_Problem.fit_states` fits with the parameters held: (1) the robot's parameters
    (tyres, suspension) on the segments without contact (the force sensor reads noise there), (2) the surfaces'
    parameters on the segments with contact, the robot's held, (3) all of them on every segment, whose Jacobian
    gives the statistics. From a start far off, one joint fit wanders (the contact and friction parameters pull
    the segments' states away while the base's are wrong); the stages keep each sub-problem near its optimum.

    Args:
        recording: The recording.
        fit: Parameter names (:func:`parameter_names`).
        start: Start values by name (default: the recording's robot parameters and surfaces).
        channels: The measured channels to fit (:data:`CHANNELS`).
        segment: Segment length [s], at least 10 steps.
        jacobian: ``"analytic"`` (forward sensitivities) or ``"fd"`` (finite differences of simulations, each
            column perturbing one parameter or one segment's state; for comparison).
        max_nfev: Most residual evaluations of each stage's least_squares.
        state_nfev: Most residual evaluations of each segment's start-state fit.
        staged: Fit in the three stages above (else one joint fit).
        robot: The robot (default: ``fbmm.load_robot(recording.robot, **recording.robot_params)``).
        covariance: The error model of the standard errors (:data:`COVARIANCES`): ``"hac"`` (default), the
            sandwich with the Newey–West estimate of the residuals' correlation in time (:func:`_statistics`);
            ``"iid"``, independent residuals of one variance.
        profile_stiffness: Before stage 1, start the robot's stiffness parameters at the common scale of their
            start values that fits the free motion best (:func:`_stiffness_scale`); staged fits only.
        threads: The segments' simulations and sensitivity passes on this many threads, each with its own native
            twin of the step (default: the machine's cores, ``os.cpu_count()``). The same numbers on any count
            (each segment's pass is one thread's); 1 on the Python path.
        progress: Called with one line of text per evaluation.

    Returns:
        The :class:`Fit`. A fit that stops before converging (``max_nfev``, Ctrl-C) returns its best estimate with
        ``converged = False``.

    Raises:
        ParameterError: an unknown parameter or channel, a channel the recording lacks, a bad option.
    """
    t_start = time.perf_counter()
    if jacobian not in ("analytic", "fd"):
        raise ParameterError("jacobian", jacobian, "'analytic' or 'fd'")
    if covariance not in COVARIANCES:
        raise ParameterError("covariance", covariance, f"one of {', '.join(COVARIANCES)}")
    threads = _threads(threads)
    channels = list(channels)
    if not channels:
        raise ParameterError("channels", channels, f"one or more of {', '.join(CHANNELS)}")
    for c in channels:
        if c not in CHANNELS:
            raise ParameterError("channels", c, f"one or more of {', '.join(CHANNELS)}")
        if c not in recording.channels:
            raise ParameterError("channels", c, f"channels the recording has: {', '.join(recording.channels)}")
    if not (isinstance(segment, int | float) and segment >= 10 * recording.dt):
        raise ParameterError("segment", segment, f">= 10 steps ({10 * recording.dt:g} s)")
    if len(recording) < 20:
        raise ParameterError("recording", f"{len(recording)} samples", "at least 20 samples")
    base_robot = robot or load_robot(recording.robot, **recording.robot_params)
    robot = copy.copy(base_robot)  # private element and model copies: the caller's robot keeps its parameters
    robot.force_elements = [copy.deepcopy(e) for e in base_robot.force_elements]
    robot.model = base_robot.model.copy()  # the payload is the model's inertia
    robot.data = robot.model.createData()
    surfaces = _surfaces(robot, recording.surfaces)
    params = resolve_parameters(robot, surfaces, list(fit))
    elements = owners(robot, [*robot.force_elements, *surfaces])
    for name, value in dict(start or {}).items():
        ref = resolve_parameters(robot, surfaces, [name])[0].ref
        if isinstance(value, bool) or not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(f"start[{name!r}]", value, "a finite value > 0")
        for el_name in ref.elements:
            setattr(elements[el_name], ref.attr, float(value))
    for par in params:
        if not par.value(elements) > 0:
            raise ParameterError(f"start[{par.name!r}]", par.value(elements), "a start value > 0 (the fit is "
                                 "scaled by it)")
    friction_starts = {}
    for par in params:
        if par.ref.attr == "mu" and "ee_force" in recording.channels:
            srf = next(x for x in surfaces if x.name == par.ref.elements[0])
            mu0 = friction_ratio(recording, srf)
            if mu0 is not None:
                friction_starts[par.name] = (par.value(elements), mu0)
                srf.mu = mu0
                if progress is not None:
                    progress(f"{par.name}: starts from the recording's friction ratio {mu0:.4g} (given "
                             f"{friction_starts[par.name][0]:.4g})")
    start_values = np.array([par.value(elements) for par in params])
    full = _Problem(recording, robot, surfaces, params, channels, segment, progress)
    full.threads = threads
    counters = {"steps": 0, "n_fun": 0, "n_jac": 0}
    states: dict[int, np.ndarray] = {}
    interrupted = False
    converged, message = False, ""

    def stage(names: list[FitParameter], keep: list[int], label: str) -> tuple[_Problem, np.ndarray, bool, str]:
        nonlocal interrupted
        prob = _Problem.sub(full, names, keep)
        prob.fd_states = jacobian == "fd"
        if progress is not None:
            progress(f"stage {label}: {', '.join(p.name for p in names)} on {len(keep)} of "
                     f"{len(full.segments)} segments")
        x = np.zeros(prob.n_x)
        for j, idx in enumerate(keep):
            if idx not in states:  # guessed again with the parameters of the stages before
                seg = full.segments[idx]
                seg.q_ref, seg.v_ref = full._guess(seg.start)
            if idx in states:
                x[prob.n_p + 2 * prob.nv * j:prob.n_p + 2 * prob.nv * (j + 1)] = states[idx]
        ok, msg = False, "interrupted"
        try:
            before = {j: (full.segments[idx - 1], states[idx - 1]) for j, idx in enumerate(keep)
                      if idx - 1 in states and idx - 1 not in keep}
            x = prob.fit_states(x, state_nfev, skip=[j for j, idx in enumerate(keep) if idx in states], before=before)
            if label[0] in "12":  # a warm-up stage leaves out the segments no start state fits
                prob, x, keep = _drop_unfitted(full, prob, x, keep, names, counters, progress)
            for frac in HORIZONS:  # the parameters and states on a growing horizon, then on the whole segments
                short = _Problem.sub(full, names, keep)
                short.start_values = prob.start_values  # x holds log(p / the stage's start values)
                short.fd_states = prob.fd_states
                short.segments = [seg.truncated(frac) for seg in short.segments]
                if progress is not None:
                    progress(f"  horizon {frac:g} of each segment")
                x, _, _ = _least_squares(short, x, jacobian, max_nfev, progress, t_start, WARMUP_TOL)
                _add_counts(counters, short)
            if progress is not None:
                progress("  whole segments")
            x, ok, msg = _least_squares(prob, x, jacobian, max_nfev, progress, t_start,
                                        WARMUP_TOL if label[0] in "12" else LM_TOL)
        except KeyboardInterrupt:
            interrupted = True
            x = prob.best_x if prob.best_x is not None else x
        for j, idx in enumerate(keep):
            states[idx] = x[prob.n_p + 2 * prob.nv * j:prob.n_p + 2 * prob.nv * (j + 1)]
        prob.set_params(prob.split(x)[0])  # into the shared elements: the next stage starts there
        _add_counts(counters, prob)
        return prob, x, ok, msg

    every = list(range(len(full.segments)))
    if staged:
        contact = [j for j, seg in enumerate(full.segments) if full.in_contact(seg)]
        free = [j for j in every if j not in contact]
        own = [p for p in params if not any(n in {s.name for s in surfaces} for n in p.ref.elements)]
        wall = [p for p in params if p not in own]
        if own and free and wall:
            if profile_stiffness:
                try:
                    _stiffness_scale(full, own, free, state_nfev, progress, counters, jacobian == "fd")
                except KeyboardInterrupt:
                    interrupted = True
            if not interrupted:
                stage(own, free, "1 (robot, free motion)")
        if wall and contact and own and not interrupted:
            stage(wall, contact, "2 (surfaces, contact)")
    prob, x, converged, message = (full, np.zeros(0), False, "interrupted") if interrupted else \
        stage(params, every, "3 (all)" if staged else "joint")
    if interrupted:
        prob = _Problem.sub(full, params, every)
        x = np.concatenate([np.log(np.array([par.value(full.elements) for par in params]) / start_values),
                            *[states.get(j, np.zeros(2 * full.nv)) for j in every]])
        message = "interrupted: the best estimate so far is kept"
    else:
        x[:prob.n_p] += np.log(prob.start_values / start_values)  # the last stage's start is this fit's reference
    prob.start_values = start_values
    r = prob.residuals(x)
    jac_opt = prob.dense(prob.jacobian_blocks(x))
    for key in counters:
        counters[key] += getattr(prob, key) if interrupted else 0
    out = _statistics(prob, x, r, jac_opt, converged and not interrupted, message, time.perf_counter() - t_start,
                      jacobian, recording.truth, covariance)
    out.steps, out.n_fun, out.n_jac = counters["steps"] + prob.steps, counters["n_fun"], counters["n_jac"]
    return out


def friction_ratio(recording: Recording, surface: PlaneContact) -> float | None:
    """The median ratio of the force sensor's tangential to normal force where it reads contact, or None.

    Where the tool slides, it is the friction coefficient (Coulomb: ``|f_t| = μ f_n``); where it sticks, less. The
    fit of a ``mu`` starts from it: from a start far below the truth the contact segments' states drift and the
    fit stalls (docs/design.md §12).
    """
    force = recording.channels["ee_force"]
    f_n = force @ surface.normal
    f_t = np.linalg.norm(force - np.outer(f_n, surface.normal), axis=1)
    sigma = float(np.max(_noise(recording, "ee_force")))
    pressed = f_n > max(10.0 * sigma, 0.05 * float(np.max(f_n, initial=0.0)))
    if np.count_nonzero(pressed) < 20:
        return None
    return float(np.median(f_t[pressed] / f_n[pressed]))


#: The tolerances of the fit whose optimum is reported (the last stage's whole segments; MINPACK's and
#: :func:`block_levenberg_marquardt`'s stopping tests).
LM_TOL = {"ftol": 1e-10, "xtol": 1e-10, "gtol": 1e-10}
#: The tolerances of a fit that only gives the next its start: the growing horizons and the warm-up stages' whole
#: segments (docs/design.md §12). At LM_TOL these crept along flat valleys (spatial, the third stage's half
#: horizon: 43 evaluations, the cost within 1e-5 of its last value after 11); the last fit starts from where they
#: stop and reaches its optimum at LM_TOL.
WARMUP_TOL = {"ftol": 1e-5, "xtol": 1e-8, "gtol": 1e-8}


def _least_squares(prob: _Problem, x0: np.ndarray, jacobian: str, max_nfev: int,
                   progress: Callable[[str], None] | None, t_start: float,
                   tol: Mapping[str, float] = LM_TOL) -> tuple[np.ndarray, bool, str]:
    """One Levenberg–Marquardt fit of ``prob`` from ``x0``: its solution (the best point seen), success, message.

    To the tolerances ``tol``: :data:`LM_TOL`, or :data:`WARMUP_TOL` for a fit that only gives the next one its start.
    """
    names = [p.name for p in prob.params]

    def fun(x: np.ndarray) -> np.ndarray:
        r = prob.residuals(x)
        if progress is not None:
            shown = ", ".join(f"{n}={v:.6g}" for n, v in zip(names, prob.split(x)[0], strict=True))
            progress(f"evaluation {prob.n_fun}: cost {0.5 * float(r @ r):.6g} ({shown}) [{prob.steps} steps, "
                     f"{time.perf_counter() - t_start:.1f} s]")
        return r

    jac = prob.jacobian_blocks if jacobian == "analytic" else prob.jacobian_fd
    rows = [prob.n_rows(seg) for seg in prob.segments]
    if sum(rows) * prob.n_x ** 2 <= DENSE_LM_MAX:  # small: MINPACK's fewer evaluations win
        sol = optimize.least_squares(fun, x0, jac=lambda x: prob.dense(jac(x)), method="lm", x_scale="jac",
                                     max_nfev=max_nfev, **tol)
        x, cost, ok, msg = sol.x, float(sol.cost), bool(sol.status > 0), str(sol.message)
    else:
        x, cost, ok, msg = block_levenberg_marquardt(fun, jac, x0, rows, prob.n_p, 2 * prob.nv, max_nfev, tol)
    if prob.best_x is not None and prob.best_cost < cost:
        x = prob.best_x
    return x, ok, msg


#: The largest stage problem (rows × columns², the dense QR's cost) that MINPACK's ``lmder`` solves; a larger one
#: goes to :func:`block_levenberg_marquardt`. Two measurements set it: on the planar experiment (27,344 × 68,
#: 1.3e8) MINPACK's fits took a median 85 s against the block solver's 114 s (more evaluations in flat valleys),
#: on the spatial one (210,340 × 405, 3.5e10) 883 s against 347 s (MINPACK's QR 43 % of the time).
DENSE_LM_MAX = 1e9


def block_levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray],
                              jac: Callable[[np.ndarray], Sequence[np.ndarray]], x0: np.ndarray, rows: Sequence[int],
                              n_shared: int, n_own: int, max_nfev: int,
                              tol: Mapping[str, float] | None = None) -> tuple[np.ndarray, float, bool, str]:
    r"""Levenberg–Marquardt on a block-arrow least-squares problem; returns ``(x, cost, converged, message)``.

    ``x = (p, ξ_1, …, ξ_S)``: ``n_shared`` parameters seen by every residual block and ``n_own`` of each block's own
    (a segment's start state); block ``j`` has ``rows[j]`` residuals, which depend on ``p`` and ``ξ_j`` alone.
    ``jac(x)`` gives the blocks of the Jacobian in order, block ``j`` dense (``rows[j]``, ``n_shared + n_own``):
    the columns of ``p``, then those of ``ξ_j``. MINPACK's ``lmder`` (``scipy.optimize.
    least_squares(method="lm")``) factors the whole dense Jacobian at each iterate, ``O(m n²)`` with ``m`` all the
    samples (spatial: 210,340 × 405, 43 % of a fit's time); here each block is reduced by its own QR,
    ``J_j = Q_j R_j``, so ``‖J δ + r‖² = Σ_j ‖R_j δ_j + Q_jᵀ r_j‖² + ‖r_⊥‖²`` exactly, and the damped step
    ``min ‖R δ + c‖² + λ ‖D δ‖²`` is solved block by block: each ``ξ_j`` is eliminated by the QR of its own
    damped columns, which leaves a small problem in ``p`` alone (then ``ξ_j`` by back-substitution). The scaling
    ``D`` is the columns' norms (the largest seen, as MINPACK's ``x_scale="jac"``), ``λ`` follows Nielsen's rule on
    the gain ratio; the stopping tests are MINPACK's with ``tol`` (``ftol``, ``xtol``, ``gtol``; default
    :data:`LM_TOL`): the relative reduction of the cost, actual and predicted, below ``ftol``; the scaled step
    below ``xtol`` times the scaled ``x``; the largest cosine of the residual with a column below ``gtol``.
    ``max_nfev`` counts the residual evaluations.
    """
    tol = dict(LM_TOL if tol is None else tol)
    x = np.array(x0, dtype=float)
    offsets = np.concatenate([[0], np.cumsum(rows)]).astype(int)
    n = x.size
    r = fun(x)
    nfev = 1
    cost = 0.5 * float(r @ r)
    scale = np.zeros(n)
    lam, nu = -1.0, 2.0
    cols = [np.concatenate([np.arange(n_shared), np.arange(n_shared + n_own * j, n_shared + n_own * (j + 1))])
            for j in range(len(rows))]
    while True:
        blocks, rhs = [], []
        col_sq = np.zeros(n)
        gradient = np.zeros(n)  # Jᵀ r
        for j, blk in enumerate(jac(x)):
            idx = cols[j]
            col_sq[idx] += np.einsum("ij,ij->j", blk, blk)
            q_j, r_j = np.linalg.qr(blk)
            blocks.append(r_j)
            rhs.append(q_j.T @ r[offsets[j]:offsets[j + 1]])
            gradient[idx] += r_j.T @ rhs[-1]
        norms = np.sqrt(col_sq)
        scale = np.maximum(scale, np.where(norms > 0.0, norms, 1.0))
        c = np.concatenate(rhs)
        r_norm = math.sqrt(2.0 * cost)
        if r_norm == 0.0 or np.max(np.abs(gradient) / np.where(norms > 0.0, norms * r_norm, np.inf)) <= tol["gtol"]:
            return x, cost, True, "gtol: the residual is orthogonal to the Jacobian's columns"
        scaled = [blk / scale[idx] for blk, idx in zip(blocks, cols, strict=True)]  # in δ_s = D δ
        if lam < 0.0:
            lam = 1e-3 * float(np.max(col_sq / scale ** 2))
        while True:
            step_s = _damped_block_step(scaled, rhs, cols, n_shared, n_own, lam, n)
            step = step_s / scale
            predicted = 0.5 * float(c @ c) - 0.5 * sum(float(np.sum((a @ step_s[idx] + b) ** 2))
                                                       for a, b, idx in zip(scaled, rhs, cols, strict=True))
            x_new = x + step
            r_new = fun(x_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else math.inf
            actual = cost - cost_new
            rho = actual / predicted if predicted > 0.0 else -1.0
            small_step = float(np.linalg.norm(step_s)) <= tol["xtol"] * (float(np.linalg.norm(scale * x))
                                                                          + tol["xtol"])
            if rho > 0.0:  # accepted: less damping
                x, r, cost_old, cost = x_new, r_new, cost, cost_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if actual <= tol["ftol"] * cost_old and predicted <= tol["ftol"] * cost_old:
                    return x, cost, True, f"ftol: the cost's relative reduction is below {tol['ftol']:g}"
            else:  # rejected: more damping, the same point
                lam *= nu
                nu *= 2.0
            if small_step:
                return x, cost, True, f"xtol: the scaled step is below {tol['xtol']:g} of the scaled x"
            if nfev >= max_nfev:
                return x, cost, False, f"stopped at the evaluation limit ({max_nfev})"
            if rho > 0.0:
                break  # a new Jacobian at the accepted point


def _damped_block_step(scaled: Sequence[np.ndarray], rhs: Sequence[np.ndarray], cols: Sequence[np.ndarray],
                       n_shared: int, n_own: int, lam: float, n: int) -> np.ndarray:
    """``argmin_δ Σ_j ‖A_j δ[cols_j] + b_j‖² + λ ‖δ‖²`` for blocks ``A_j`` = [shared | own_j] (scaled reduced rows).

    Block ``j``'s own unknowns are eliminated by the QR of ``[A_j,own; √λ I]``: its first ``n_own`` rows give
    them from the shared ones, the rest is a problem in the shared unknowns alone; those are solved with their own
    damping, and each block's own unknowns by back-substitution.
    """
    root = math.sqrt(lam)
    shared_rows, shared_rhs, backs = [], [], []
    for a, b in zip(scaled, rhs, strict=True):
        own = np.vstack([a[:, n_shared:], root * np.eye(n_own)])
        q, t = np.linalg.qr(own, mode="complete")
        qs = q.T @ np.vstack([a[:, :n_shared], np.zeros((n_own, n_shared))])
        qb = q.T @ np.concatenate([b, np.zeros(n_own)])
        backs.append((t[:n_own], qs[:n_own], qb[:n_own]))
        shared_rows.append(qs[n_own:])
        shared_rhs.append(qb[n_own:])
    stacked = np.vstack([*shared_rows, root * np.eye(n_shared)])
    d_shared = scipy_linalg.lstsq(stacked, -np.concatenate([*shared_rhs, np.zeros(n_shared)]),
                                  lapack_driver="gelsy")[0] if n_shared else np.zeros(0)
    step = np.zeros(n)
    step[:n_shared] = d_shared
    for idx, (t, qs, qb) in zip(cols, backs, strict=True):
        step[idx[n_shared:]] = scipy_linalg.solve_triangular(t, -(qs @ d_shared + qb))
    return step


def _sample_scores(prob: _Problem, jac: np.ndarray, r: np.ndarray) -> list[np.ndarray]:
    """Per segment, the parameters' score of each sample with the segment's start state projected out.

    Row by row ``J̃_sᵀ r_s``, ``J̃_s = J_s,p − J_s,ξ (J_s,ξᵀ J_s,ξ)⁺ J_s,ξᵀ J_s,p`` (the segment's rows of the
    parameters' columns less what its own start state absorbs; the Schur complement of :func:`_statistics` is
    ``Σ_s J̃_sᵀ J̃_s``), summed over the channels' columns of each sample: (samples of the segment, n_p) each.
    """
    n_p, n2 = prob.n_p, 2 * prob.nv
    out, pos = [], 0
    for j, seg in enumerate(prob.segments):
        n = prob.n_rows(seg)
        j_p, j_s, r_s = jac[pos:pos + n, :n_p], jac[pos:pos + n, n_p + n2 * j:n_p + n2 * (j + 1)], r[pos:pos + n]
        coef = np.linalg.pinv(j_s.T @ j_s, rcond=1e-12, hermitian=True) @ (j_s.T @ j_p)
        per_row = (j_p - j_s @ coef) * r_s[:, None]
        rows = prob._rows(seg)
        sample = np.concatenate([np.repeat(rows[c], len(prob.columns[c])) for c in prob.channels])
        score = np.zeros((seg.stop - seg.start, n_p))
        np.add.at(score, sample, per_row)
        out.append(score)
        pos += n
    return out


def hac_bandwidth(scores: Sequence[np.ndarray]) -> int:
    """The Bartlett kernel's lag window by Andrews' (1991) AR(1) plug-in rule, from the samples' scores.

    Each score component's AR(1) coefficient ``ρ_a`` and innovation variance ``σ_a²`` (pooled over the segments)
    give ``α = Σ 4ρ²σ⁴/((1−ρ)⁶(1+ρ)²) / Σ σ⁴/(1−ρ)⁴`` and the window ``1.1447 (α T)^{1/3}`` (``T`` samples), at
    most the longest segment less one: residuals correlated over many samples widen it, white ones keep it short.
    """
    lagged = [(s[1:], s[:-1]) for s in scores if len(s) > 2]
    if not lagged:
        return 0
    now, before = np.vstack([a for a, _ in lagged]), np.vstack([b for _, b in lagged])
    den = np.sum(before * before, axis=0)
    rho = np.clip(np.divide(np.sum(now * before, axis=0), den, out=np.zeros_like(den), where=den > 0), -0.99, 0.99)
    var = np.mean((now - rho * before) ** 2, axis=0)
    top = float(np.sum(4 * rho ** 2 * var ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2)))
    bottom = float(np.sum(var ** 2 / (1 - rho) ** 4))
    total = sum(len(s) for s in scores)
    if not bottom > 0:
        return 0
    return int(min(max(len(s) for s in scores) - 1, math.floor(1.1447 * (top / bottom * total) ** (1 / 3))))


def hac_meat(scores: Sequence[np.ndarray], lags: int) -> np.ndarray:
    """Newey–West: ``Σ_s Σ_{|l| ≤ L} (1 − |l|/(L+1)) Σ_t g_t g_{t−l}ᵀ`` within each segment (segments independent)."""
    n_p = scores[0].shape[1] if scores else 0
    out = np.zeros((n_p, n_p))
    for g in scores:
        out += g.T @ g
        for lag in range(1, min(lags, len(g) - 1) + 1):
            gamma = g[lag:].T @ g[:-lag]
            out += (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    return out


def _residual_rms(prob: _Problem, r: np.ndarray) -> dict[str, np.ndarray]:
    """Per channel and column, the RMS of the (unweighted) residuals ``r`` of ``prob``."""
    res_rms: dict[str, list[np.ndarray]] = {c: [] for c in prob.channels}
    pos = 0
    for seg in prob.segments:
        rows = prob._rows(seg)
        for c in prob.channels:
            cols = prob.columns[c]
            blk = np.zeros((len(rows[c]), prob.rec.channels[c].shape[1]))
            blk[:, cols] = r[pos:pos + len(rows[c]) * len(cols)].reshape(len(rows[c]), len(cols)) / \
                prob.weights[c][cols]
            res_rms[c].append(blk)
            pos += len(rows[c]) * len(cols)
    return {c: np.sqrt(np.mean(np.vstack(v) ** 2, axis=0)) for c, v in res_rms.items()}


def _statistics(prob: _Problem, x: np.ndarray, r: np.ndarray, jac: np.ndarray, converged: bool, message: str,
                wall: float, kind: str, truth: dict[str, float] | None, covariance: str = "hac") -> Fit:
    """Standard errors, correlation, identifiability and residuals at the optimum ``x``.

    ``covariance`` (:data:`COVARIANCES`): ``"hac"``, the sandwich ``A⁻¹ B A⁻¹`` with ``A`` the reduced Fisher
    matrix and ``B`` the Newey–West estimate of the scores' covariance from the residuals sample by sample
    (correlated in time within a segment, independent between segments; :func:`hac_bandwidth`), or ``"iid"``,
    ``s² A⁻¹`` (independent residuals of one variance; the Cramér–Rao bound of a design). ``stderr_iid`` is
    the latter whichever is chosen.
    """
    n_p = prob.n_p
    dof = max(1, r.size - prob.n_x)
    sigma2 = float(r @ r) / dof
    sandwich = covariance == "hac"
    meat, lags = np.zeros((n_p, n_p)), 0
    if sandwich:
        scores = _sample_scores(prob, jac, r)
        lags = hac_bandwidth(scores)
        meat = (r.size / dof) * hac_meat(scores, lags)  # N/(N−K): the fitted parameters and states
    info = jac.T @ jac
    # the parameters' block of the inverse: the inverse of the Schur complement (states eliminated)
    a, b, d = info[:n_p, :n_p], info[:n_p, n_p:], info[n_p:, n_p:]
    d_inv = np.linalg.pinv(d, rcond=1e-12, hermitian=True)
    reduced = a - b @ d_inv @ b.T
    diag = np.diag(reduced).copy()
    names = [q.name for q in prob.params]
    p = np.exp(x[:n_p]) * prob.start_values
    notes: dict[str, str] = {}
    blind = diag <= 1e-12 * max(float(np.max(diag, initial=0.0)), 1e-300)
    for idx in np.flatnonzero(blind):
        notes[names[int(idx)]] = "the channels carry no information on it (zero sensitivity)"
    seen = np.flatnonzero(~blind)
    cov = np.full((n_p, n_p), np.nan)
    stderr_iid = np.full(n_p, np.inf)
    sv = np.zeros(0)
    if seen.size:
        scale = np.sqrt(diag[seen])
        scaled = reduced[np.ix_(seen, seen)] / np.outer(scale, scale)
        u, sv, _ = np.linalg.svd(scaled)
        weak = sv < SINGULAR_REL * sv[0]
        inv = np.linalg.pinv(scaled, rcond=SINGULAR_REL, hermitian=True)
        cov_iid = sigma2 * inv / np.outer(scale, scale) * np.outer(p[seen], p[seen])  # x = log(p/p_start): ∂p/∂x = p
        stderr_iid[seen] = np.sqrt(np.maximum(np.diag(cov_iid), 0.0))
        if sandwich:  # A⁻¹ B A⁻¹
            cov_x = inv @ (meat[np.ix_(seen, seen)] / np.outer(scale, scale)) @ inv / np.outer(scale, scale)
            cov[np.ix_(seen, seen)] = cov_x * np.outer(p[seen], p[seen])
        else:
            cov[np.ix_(seen, seen)] = cov_iid
        for k, idx in enumerate(seen):
            if any(weak[m] and abs(u[k, m]) > 0.3 for m in range(len(sv))):
                notes[names[int(idx)]] = ("lies along a direction the recording does not determine (singular value "
                                          f"{sv[-1] / sv[0]:.2g} of the largest)")
                cov[idx, :] = cov[:, idx] = np.nan
    stderr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    stderr[~np.isfinite(np.diag(cov))] = np.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(stderr, stderr)
    corr[~np.isfinite(corr)] = 0.0
    np.fill_diagonal(corr, 1.0)
    ok = []
    for i, name in enumerate(names):
        rel = stderr[i] / max(abs(p[i]), 1e-300)
        if name not in notes and not rel <= NOT_IDENTIFIABLE_REL_SE:
            notes[name] = f"standard error {100 * rel:.0f} % of the value"
        ok.append(name not in notes)
    rms = _residual_rms(prob, r)
    _, xis = prob.split(x)
    return Fit(names, [q.unit for q in prob.params], prob.start_values.copy(), p, stderr, corr, ok, notes, sv, rms,
               {c: 1.0 / prob.weights[c] for c in prob.channels}, converged, message, 0.5 * float(r @ r), sigma2,
               prob.steps, prob.n_fun, prob.n_jac, wall, kind,
               None if truth is None else {n: truth[n] for n in names if n in truth},
               [prob._state(seg, xi) for seg, xi in zip(prob.segments, xis, strict=True)],
               [(seg.start, seg.stop) for seg in prob.segments], stderr_iid,
               f"hac (Bartlett, {lags} lags)" if sandwich else "iid")


def predict(recording: Recording, fit: Fit, robot: Robot | None = None) -> dict[str, np.ndarray]:
    """The fitted model's channels over the fit's segments (NaN outside them), for figures."""
    robot = robot or load_robot(recording.robot, **recording.robot_params)
    surfaces = _surfaces(robot, recording.surfaces)
    params = resolve_parameters(robot, surfaces, fit.names)
    prob = _Problem(recording, robot, surfaces, params, list(fit.noise), 1e9, None)
    prob.set_params(fit.estimate)
    out = {c: np.full_like(recording.channels[c], np.nan) for c in fit.noise}
    model = robot.model
    for (a, b), (q0, v0) in zip(fit.segments, fit.states, strict=True):
        seg = _Segment(a, b, q0, v0)
        pred = prob.simulate(seg, np.zeros(2 * model.nv))
        for c in out:
            out[c][a:b] = pred[c]
    return out


@dataclass
class Validation:
    """How a fitted model predicts another recording (:func:`validate`).

    Attributes:
        error_over_noise: Per channel, the RMS of the prediction error over the noise level (1 where the model
            predicts to the noise; the columns' ratios averaged in the square); a channel that never changes in
            the recording (the force sensor without contact) is left out.
        residual_rms, noise: Per channel and column, the prediction error's RMS and the noise level.
        segments: The segments' sample ranges; steps: simulated steps.
    """

    error_over_noise: dict[str, float]
    residual_rms: dict[str, np.ndarray]
    noise: dict[str, np.ndarray]
    segments: list[tuple[int, int]]
    steps: int


def validate(recording: Recording, fit: Fit, *, channels: Sequence[str] | None = None, segment: float = 0.5,
             state_nfev: int = 20, robot: Robot | None = None, threads: int | None = None,
             progress: Callable[[str], None] | None = None) -> Validation:
    """The fitted model's prediction of ``recording`` (another motion, held out of the fit).

    The parameters are held at ``fit.estimate``; only each segment's start state is fitted (the base's deflection
    and rates are not measured, and the recorded torques replayed open loop do not hold the arm over a long
    horizon, docs/design.md §12), as :func:`identify` does. Only the start states see the recording: the
    prediction error then measures the parameters. ``threads`` as :func:`identify`'s.

    Raises:
        ParameterError: a channel the recording lacks, a bad ``segment`` or ``threads``.
    """
    threads = _threads(threads)
    channels = list(channels or fit.noise)
    for c in channels:
        if c not in recording.channels:
            raise ParameterError("channels", c, f"channels the recording has: {', '.join(recording.channels)}")
    if not (isinstance(segment, int | float) and segment >= 10 * recording.dt):
        raise ParameterError("segment", segment, f">= 10 steps ({10 * recording.dt:g} s)")
    robot = robot or load_robot(recording.robot, **recording.robot_params)
    surfaces = _surfaces(robot, recording.surfaces)
    params = resolve_parameters(robot, surfaces, fit.names)
    prob = _Problem(recording, robot, surfaces, params, channels, segment, progress)
    prob.threads = threads
    prob.set_params(fit.estimate)
    prob.start_values = np.asarray(fit.estimate, dtype=float).copy()
    for seg in prob.segments:  # guessed with the fitted parameters
        seg.q_ref, seg.v_ref = prob._guess(seg.start)
    x = prob.fit_states(np.zeros(prob.n_x), state_nfev)
    rms = _residual_rms(prob, prob.residuals(x))
    noise = {c: 1.0 / prob.weights[c] for c in channels}
    ratio = {c: float(np.sqrt(np.mean((rms[c][prob.columns[c]] / noise[c][prob.columns[c]]) ** 2)))
             for c in channels if prob.columns[c].size}  # a channel that never changes (no contact) carries nothing
    return Validation(ratio, rms, noise, [(s.start, s.stop) for s in prob.segments], prob.steps)


# -- files ----------------------------------------------------------------------------------------------------
def _columns(robot: Robot) -> list[tuple[str, str]]:
    """The CSV columns of a recording of ``robot`` with their units."""
    cols = [("t", "s")]
    names = _channel_names(robot)
    for iv, name in zip(robot.actuated, names["encoders"], strict=True):
        unit = "m" if name in ("x_b", "y_b") or _is_prismatic(robot, int(iv)) else "rad"
        cols.append((f"encoders.{name}", unit))
    cols += [(f"base_acceleration.{n}", "m/s^2") for n in names["base_acceleration"]]
    cols += [(f"ee_force.{n}", "N") for n in names["ee_force"]]
    for iv in robot.actuated:
        name = robot.q_names[iv]
        unit = "N" if name in ("x_b", "y_b") or _is_prismatic(robot, int(iv)) else "N*m"
        cols.append((f"tau.{name}", unit))
    return cols


def _is_prismatic(robot: Robot, iv: int) -> bool:
    """Whether velocity coordinate ``iv`` is a prismatic joint's (a free flyer's coordinates are not)."""
    model = robot.model
    jid = next((j for j in range(1, model.njoints) if model.joints[j].idx_v == iv and model.joints[j].nv == 1), None)
    return jid is not None and "P" in model.joints[jid].shortname()


def write_template(folder: str | Path, robot: Robot, surfaces: Sequence[Mapping[str, Any]] = ()) -> list[Path]:
    """Write ``recording.csv`` (the header, with units, and one row of zeros) and ``recording.json``.

    The JSON names the robot, its parameters (the starting guesses) and the surfaces (point, normal, stiffness,
    damping, mu, frame) of the experiment; the CSV's columns are ``t [s]``, ``encoders.<coordinate> [m|rad]``,
    ``base_acceleration.<point>.<axis> [m/s^2]``, ``ee_force.<axis> [N]`` and ``tau.<coordinate> [N|N*m]`` (the
    commands), one row per sample at the model's step.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cols = _columns(robot)
    csv_path = folder / "recording.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([f"{n} [{u}]" for n, u in cols])
        w.writerow(["0"] * len(cols))
    meta = {"robot": robot.name, "robot_params": robot.params, "surfaces": list(surfaces),
            "noise": None, "columns": {n: u for n, u in cols}}
    json_path = folder / "recording.json"
    json_path.write_text(json.dumps(meta, indent=2))
    return [csv_path, json_path]


def save_recording(rec: Recording, path: str | Path, robot: Robot) -> Path:
    """Write ``rec`` as a CSV (:func:`write_template`'s columns) and its JSON side file."""
    path = Path(path)
    cols = _columns(robot)
    data = [rec.t[:, None], rec.channels["encoders"], rec.channels["base_acceleration"], rec.channels["ee_force"],
            rec.tau[:, robot.actuated]]
    table = np.hstack(data)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([f"{n} [{u}]" for n, u in cols])
        for row in table:
            w.writerow([repr(float(x)) for x in row])
    meta = {"robot": rec.robot, "robot_params": rec.robot_params, "surfaces": rec.surfaces,
            "noise": None if rec.noise is None else {k: np.asarray(v).tolist() for k, v in rec.noise.items()},
            "truth": rec.truth, "actuators": rec.actuators}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    return path


def load_recording(path: str | Path, robot: str | None = None) -> Recording:
    """A recording from an fbmm result (``.npz`` + ``.json``) or a CSV with :func:`write_template`'s columns.

    A CSV's side file ``<name>.json`` gives the robot, its parameters and the surfaces (``robot`` overrides its
    robot name). Every column of the template must be there, with its unit in brackets.

    Raises:
        ParameterError: a missing column or unit, a wrong unit, uneven times.
        ResultFileError: a file that is not a recording.
    """
    path = Path(path)
    if not path.exists():
        raise ParameterError("recording", str(path), "an existing .npz result or .csv recording")
    if path.suffix == ".npz":
        return recording_from_result(load_result(path), noise=0.0)
    if path.suffix != ".csv":
        raise ParameterError("recording", str(path), "a .npz result or a .csv recording")
    side = path.with_suffix(".json")
    meta = json.loads(side.read_text()) if side.exists() else {}
    name = robot or meta.get("robot")
    if not name:
        raise ParameterError("robot", None, f"a robot name (--robot), or 'robot' in {side.name}")
    rob = load_robot(name, **(meta.get("robot_params") or {}))
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ResultFileError(f"{path.name} is empty")
    header = rows[0]
    parsed = {}
    for i, col in enumerate(header):
        col = col.strip()
        if not (col.endswith("]") and " [" in col):
            raise ParameterError("recording column", col, "'name [unit]', e.g. 't [s]'")
        n, u = col[:-1].split(" [", 1)
        parsed[n] = (i, u)
    table = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    out: dict[str, list[np.ndarray]] = {"encoders": [], "base_acceleration": [], "ee_force": [], "tau": []}
    for n, u in _columns(rob):
        if n not in parsed:
            raise ParameterError("recording", path.name, f"a column {n!r} [{u}] (see fbmm identify --template)")
        if parsed[n][1] != u:
            raise ParameterError(f"unit of {n}", parsed[n][1], f"[{u}]")
    t = table[:, parsed["t"][0]]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if len(t) < 2 or not np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-9) or dt <= 0:
        raise ParameterError("t", "uneven or decreasing times", "samples evenly spaced by the model's step")
    for n, _ in _columns(rob)[1:]:
        out[n.split(".", 1)[0]].append(table[:, parsed[n][0]])
    tau = np.zeros((len(t), rob.nv))
    tau[:, rob.actuated] = np.column_stack(out["tau"])
    channels = {c: np.column_stack(out[c]) for c in CHANNELS}
    noise = meta.get("noise")
    return Recording(t - t[0], dt, channels, tau, {}, name, dict(meta.get("robot_params") or {}),
                     list(meta.get("surfaces") or []),
                     None if not noise else {k: np.asarray(v) for k, v in noise.items()}, meta.get("truth"),
                     list(meta.get("actuators") or []))
