"""Scenarios: a robot, a surface, a trajectory and controllers put together (docs/design.md §2, issue 9).

``load_scenario(name, vibration=..., controller=..., **overrides)`` builds a :class:`Scenario`;
``run(scenario)`` simulates it. Every number a scenario uses is a named parameter in one table per
scenario (:data:`SCENARIO_PARAMS`), with its unit and its source: the paper's value, or an assumption
and its reason. ``fbmm info --scenario NAME`` prints that table; overrides are validated against it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import fbmm
from controllers import (
    AVCB,
    AVEE,
    PAPER_GAINS,
    SMIC,
    ArmDamping,
    Composite,
    EndpointCorrection,
    Impedance,
    SMICGains,
    VibrationGains,
)
from controllers.avee import avee_actuator
from controllers.task import DYNAMICS, TASK_FEEDBACK
from fbmm.errors import ParameterError
from fbmm.forces import PlaneContact
from fbmm.result import Result
from fbmm.robot import BUILTIN_PARAMS, Robot
from fbmm.sensors import SensorNoise, Sensors
from fbmm.simulator import MAX_STEPS
from fbmm.trajectory import (
    Circle,
    Constant,
    ConstantForce,
    ForceProfile,
    Line,
    MinimumJerk,
    Piecewise,
    Stack,
    Sum,
    Trajectory,
)
from fbmm.validation import check_control_period, check_params, nearest

__all__ = ["Scenario", "ScenarioParam", "SCENARIO_PARAMS", "VIBRATIONS", "CONTROLLERS", "load_scenario", "run",
           "simulator", "scenario_names", "register_scenario", "paper", "assume", "common_params", "build_controller",
           "build_sensors", "robot_params", "Acts", "robot_aliases", "resolve_names", "acting", "check_shared",
           "unknown_scenario"]

VIBRATIONS = ("none", "avcb", "avee", "arm")
#: Controllers that plan (sims.planning, extra "ocp"): the scenario is built with SMIC, which stays MPC's fallback.
PLANNERS = ("planned", "mpc")
CONTROLLERS = ("smic", "impedance", *PLANNERS)


@dataclass(frozen=True)
class Acts:
    """The cases a scenario parameter acts in; outside them, setting it would change nothing (issue 15).

    A parameter acts only with one vibration control (``vibration``), one main controller (``controller``), or when
    another parameter has a value (``param`` = ``value``); None: any. :func:`load_scenario` refuses a parameter set
    for a case it does not act in, naming the option that would use it.

    Attributes:
        what: What the parameter is, as the error says it (``"an AVEE gain"``).
        vibration, controller: The case's choice it needs, or None.
        param, value: The other parameter and the value it needs, or None.
    """

    what: str
    vibration: str | None = None
    controller: str | None = None
    param: str | None = None
    value: Any = None

    def holds(self, vibration: str, controller: str, params: dict[str, Any]) -> bool:
        """Whether the parameter acts in the case ``(vibration, controller)`` with the parameters ``params``.

        An SMIC setting acts with the planning controllers too: their guess (``planned``) and fallback (``mpc``).
        """
        return ((self.vibration is None or vibration == self.vibration)
                and (self.controller is None or controller == self.controller
                     or (self.controller == "smic" and controller in PLANNERS))
                and (self.param is None or params.get(self.param) == self.value))

    def needs(self) -> str:
        """The case it needs, with the ``fbmm`` option that selects it: ``vibration = 'avee' (--vibration avee)``."""
        out = []
        if self.vibration is not None:
            out.append(f"vibration = {self.vibration!r} (--vibration {self.vibration})")
        if self.controller is not None:
            out.append(f"controller = {self.controller!r} (--controller {self.controller})")
        if self.param is not None:
            out.append(f"{self.param} = {_shown(self.value)} (--set {self.param}={_shown(self.value)})")
        return " and ".join(out)

    def has(self, vibration: str, controller: str, params: dict[str, Any]) -> str:
        """What the case has instead: ``vibration = 'none'``."""
        out = []
        if self.vibration is not None and vibration != self.vibration:
            out.append(f"vibration = {vibration!r}")
        if self.controller is not None and controller != self.controller:
            out.append(f"controller = {controller!r}")
        if self.param is not None and params.get(self.param) != self.value:
            out.append(f"{self.param} = {_shown(params.get(self.param))}")
        return " and ".join(out)


def _shown(value: Any) -> str:
    """A value as it is typed after ``--set NAME=``: ``true``, ``slow``, ``0.5``."""
    return str(value).lower() if isinstance(value, bool) else f"{value:g}" if isinstance(value, float) else str(value)


#: Where the gains and settings of the optional parts of a case act (:class:`Acts`).
AVCB_GAIN = Acts("an AVCB gain", vibration="avcb")
AVEE_GAIN = Acts("an AVEE gain", vibration="avee")
ARM_DAMPING = Acts("an arm-damping setting", vibration="arm")
SMIC_ONLY = Acts("an SMIC gain (the impedance baseline uses only M_m, B_m, K_m and K_f)", controller="smic")
ENDPOINT = Acts("an end-point correction setting", param="endpoint_correction", value=True)
SLOW_FEEDBACK = Acts("an option of the slow task feedback", param="task_feedback", value="slow")


@dataclass(frozen=True)
class ScenarioParam:
    """A scenario parameter: default, unit, kind, source, and the cases it acts in.

    Kinds: ``positive``, ``nonnegative``, ``finite``, ``step``, ``int``, ``bool``, ``choice``; source: ``paper`` or
    ``assumption: reason``; ``acts``: an :class:`Acts` (None: it acts in every case).
    """

    default: Any
    unit: str
    kind: str
    source: str
    acts: Acts | None = None


def paper(default: Any, unit: str, kind: str = "positive", note: str = "", acts: Acts | None = None) -> ScenarioParam:
    """A table row whose value is the paper's (``note``: where the paper gives it)."""
    return ScenarioParam(default, unit, kind, "paper" + (f" ({note})" if note else ""), acts)


def assume(default: Any, unit: str, reason: str, kind: str = "positive", acts: Acts | None = None) -> ScenarioParam:
    """A table row whose value is our assumption, with its ``reason``."""
    return ScenarioParam(default, unit, kind, f"assumption: {reason}", acts)


_SMIC_DEFAULTS = SMICGains.default(1)
_VIBRATION_GAINS = {"avcb": AVCB_GAIN, "avee": AVEE_GAIN}
_GAIN_REASON = "SMIC default, see docs/controllers.md (the paper gives no impedance or sliding gains)"
_PAYLOAD_REASON = "a point mass at the EE frame (fbmm.Robot.payload, known to the model-based controllers); the " \
    "paper carries none"


def common_params() -> dict[str, ScenarioParam]:
    """The rows every scenario has: integration, SMIC and vibration-control gains, sensors."""
    return {
        "dt": assume(1e-3, "s", "integration step; 50-57x inside the explicit-stability limit 2/omega of the "
                     "stiffest element, the surface (docs/design.md §3.3)", kind="step"),
        "control_period": assume(1e-3, "s", "1 kHz controller, a common force-control rate"),
        "M_m": assume(float(_SMIC_DEFAULTS.M_m[0, 0]), "kg", _GAIN_REASON),
        "B_m": assume(float(_SMIC_DEFAULTS.B_m[0, 0]), "N·s/m", _GAIN_REASON),
        "K_m": assume(float(_SMIC_DEFAULTS.K_m[0, 0]), "N/m", _GAIN_REASON),
        "K_f": assume(1.0, "-", "force gain along the surface normal only (tangential 0, so friction does "
                       "not bias tangential tracking)"),
        "F1": assume(float(_SMIC_DEFAULTS.F1[0, 0]), "1/s", _GAIN_REASON, acts=SMIC_ONLY),
        "A": assume(float(_SMIC_DEFAULTS.A[0, 0]), "1/s", _GAIN_REASON, "finite", acts=SMIC_ONLY),
        "k_s": assume(float(_SMIC_DEFAULTS.k[0]), "m/s²", _GAIN_REASON, "nonnegative", acts=SMIC_ONLY),
        "alpha": assume(float(_SMIC_DEFAULTS.alpha[0]), "1/s", _GAIN_REASON, "nonnegative", acts=SMIC_ONLY),
        "beta": assume(float(_SMIC_DEFAULTS.beta[0]), "1/s²", _GAIN_REASON, "nonnegative", acts=SMIC_ONLY),
        "phi": assume(float(_SMIC_DEFAULTS.phi[0]), "m/s", _GAIN_REASON, acts=SMIC_ONLY),
        "force_feedforward": assume(True, "", "the SMIC / impedance torque subtracts J^T F_sensor, the measured "
                                    "surface force (the paper's model has no external force; docs/design.md §5)",
                                    "bool"),
        **{name: paper(value, unit, "nonnegative", gains.case, acts=_VIBRATION_GAINS[case])  # K_bI, ..., K_eP
           for case, gains in PAPER_GAINS.items()
           for name, value, unit in zip(gains.names, gains.gains.as_tuple(), VibrationGains.UNITS, strict=True)},
        "arm_zeta_heave": assume(0.05, "-", "arm damping (vibration = arm): damping ratio added to the vertical "
                                 "flexible coordinate; small, since the arm's vertical reaction in the task's null "
                                 "space is weak (coupling ~1 kg·m on the spatial robot, docs/controllers.md)",
                                 "nonnegative", ARM_DAMPING),
        "arm_zeta_roll": assume(0.3, "-", "arm damping: damping ratio added to the base roll, the nearly undamped "
                                "(zeta 0.05) 0.94 Hz mode of the spatial robot, which the drive's lateral "
                                "acceleration reaches strongly", "nonnegative", ARM_DAMPING),
        "arm_zeta_pitch": assume(0.05, "-", "arm damping: damping ratio added to the base pitch; small, since "
                                 "more destabilises the spatial robot's approach (docs/controllers.md)",
                                 "nonnegative", ARM_DAMPING),
        "arm_reaction_threshold": assume(0.5, "kg·m", "arm damping: smallest singular value of the base coupling "
                                         "in the task's null space below which its inverse is damped",
                                         acts=ARM_DAMPING),
        "arm_max_damping": assume(0.5, "kg·m", "arm damping: damping factor of the coupling's pseudo-inverse "
                                  "at a singular coupling (ArmDamping's default, the size of the spatial "
                                  "robot's threshold), so that a vanishing coupling asks for bounded motion",
                                  "nonnegative", ARM_DAMPING),
        "arm_washout": assume(0.1, "Hz", "arm damping: the base-path and posture PDs leave the damping motion "
                              "alone above this frequency and undo it below (well under the 0.9-3.5 Hz base "
                              "modes)", acts=ARM_DAMPING),
        "arm_highpass": assume(0.3, "Hz", "arm damping: high-pass on the deflection rate it acts on; an inertial "
                               "reaction cannot be sustained, so slow demands would drive the base away (below "
                               "the 0.9-3.5 Hz base modes)", "nonnegative", ARM_DAMPING),
        "endpoint_correction": assume(False, "", "inferred end-point correction of the reference (only with "
                                      "task_feedback = slow)", "bool"),
        "endpoint_cutoff": assume(0.5, "Hz", "end-point correction: low-pass cut-off on the deflection error, below "
                                  "the spatial robot's 0.94 Hz roll mode (0.7 Hz already destabilises it, "
                                  "docs/STUDIES.md §7)", acts=ENDPOINT),
        "endpoint_gain": assume(1.0, "-", "end-point correction: fraction of the deflection error corrected",
                                "nonnegative", ENDPOINT),
        "endpoint_ramp": assume(0.5, "s", "end-point correction: engaged at the first contact, its gain ramped up "
                                "over this time (the contact transient's length)", "nonnegative", ENDPOINT),
        "noise_q": assume(0.0, "m or rad", "noise-free sensors unless a study sets noise", "nonnegative"),
        "noise_v": assume(0.0, "m/s or rad/s", "noise-free sensors unless a study sets noise", "nonnegative"),
        "noise_force": assume(0.0, "N", "noise-free sensors unless a study sets noise", "nonnegative"),
        "noise_accel": assume(0.0, "m/s²", "noise-free sensors unless a study sets noise", "nonnegative"),
        "accel_cutoff": assume(50.0, "Hz", "accelerometer low-pass, well above the 3-4 Hz base modes"),
        "seed": assume(0, "", "seed of the sensor-noise generator", "int"),
    }


PLANAR_PARAMS: dict[str, ScenarioParam] = {
    "y_d": paper(0.8, "m", note="desired EE height on the roof, the paper's y is our z"),
    "F_d": paper(2.25, "N", note="desired contact force"),
    "wall_stiffness": paper(1000.0, "N/m", note="roof stiffness K"),
    "wall_damping": assume(0.0, "N·s/m", "the paper gives only a stiffness", "nonnegative"),
    "mu": assume(0.0, "-", "the paper considers friction only in the 10-DOF study", "nonnegative"),
    "duration": assume(4.0, "s", "the paper's figures span about 4 s"),
    "theta1_0": assume(1.2, "rad", "start with the elbow bent, EE 0.25 m below the roof", "finite"),
    "theta2_0": assume(-1.6, "rad", "start with the elbow bent, EE 0.25 m below the roof", "finite"),
    "approach_start": assume(0.3, "s", "rest before the approach", "nonnegative"),
    "approach_end": assume(1.85, "s", "minimum-jerk approach timed so contact happens near the paper's 1.6 s"),
    "speed": assume(0.05, "m/s", "vehicle and EE travel along x at constant speed (painting pass)", "finite"),
    "speed_ramp": assume(0.5, "s", "smooth start of the travel", "nonnegative"),
    "dynamics_model": assume("rigid", "", "the paper's slow (rigid-base) model in the torque law", "choice"),
    "task_feedback": assume("measured", "", "the EE position of the measured state", "choice"),
    "measured_normal": assume(True, "", "only used with task_feedback = slow", "bool", SLOW_FEEDBACK),
    **{f"robot_{k}": ScenarioParam(v.default, v.unit, v.kind, v.source) for k, v in BUILTIN_PARAMS["planar"].items()},
    "robot_payload": assume(0.0, "kg", _PAYLOAD_REASON, "nonnegative"),
    **common_params(),
    "arm_zeta_heave": assume(0.3, "-", "arm damping (vibration = arm): damping ratio added to the suspension y "
                             "(passive zeta 0.53)", "nonnegative", ARM_DAMPING),
    "arm_reaction_threshold": assume(0.02, "kg·m", "arm damping: below the planar robot's whole coupling "
                                     "(0.08-0.12 kg in the task's null space), so that the damping is delivered; "
                                     "docs/controllers.md", acts=ARM_DAMPING),
    "arm_highpass": assume(0.0, "Hz", "arm damping: none; the suspension's equilibrium does not move with the arm, "
                           "and a high-pass would leave a slow tail after the contact transient", "nonnegative",
                           ARM_DAMPING),
}

SPATIAL_PARAMS: dict[str, ScenarioParam] = {
    "y_d": paper(2.0, "m", note="desired EE position on the wall, world y"),
    "F_d": paper(2.5, "N", note="desired contact force F_dy"),
    "radius": paper(0.5, "m", note="circle traced on the wall"),
    "wall_stiffness": assume(1000.0, "N/m", "not given for the 10-DOF study; the planar study's value"),
    "wall_damping": assume(0.0, "N·s/m", "the paper gives only a stiffness", "nonnegative"),
    "mu": assume(0.3, "-", "the paper includes friction (a 'medium contact') but gives no value",
                  "nonnegative"),
    "duration": assume(10.0, "s", "contact transient plus one full circle"),
    "circle_centre_z": assume(4.0, "m", "circle centre height: reachable with the elbow bent"),
    "circle_centre_x": assume(0.0, "m", "circle centre in front of the turret", "finite"),
    "circle_start": assume(4.0, "s", "start the circle after the contact transient has been observed"),
    "circle_period": assume(5.0, "s", "a slow finishing pass (0.63 m/s peak)"),
    "circle_ramp": assume(1.0, "s", "smooth angular-speed ramp at the start of the circle", "nonnegative"),
    "approach_start": assume(0.3, "s", "rest before the approach", "nonnegative"),
    "approach_end": assume(2.5, "s", "minimum-jerk approach from the paper's start pose to the wall"),
    "dynamics_model": assume("flexible", "", "whole-model inversion: with the slow model the arm's reaction "
                              "pitches the soft base and the EE loop goes unstable (docs/controllers.md)", "choice"),
    "task_feedback": assume("slow", "", "EE task relative to the ideal rigid base: with the measured EE the "
                             "arm chases the base tilt and the internal (base) dynamics go unstable", "choice"),
    "measured_normal": assume(True, "", "with slow feedback, the normal row still uses the measured EE so the "
                               "impedance acts on the true penetration (force tracked)", "bool", SLOW_FEEDBACK),
    **{f"robot_{k}": ScenarioParam(v.default, v.unit, v.kind, v.source)
       for k, v in BUILTIN_PARAMS["spatial"].items()},
    "robot_payload": assume(0.0, "kg", _PAYLOAD_REASON, "nonnegative"),
    **common_params(),
}

#: Parameter tables by scenario name.
SCENARIO_PARAMS: dict[str, dict[str, ScenarioParam]] = {"planar": PLANAR_PARAMS, "spatial": SPATIAL_PARAMS}


@dataclass
class Scenario:
    """Everything a run needs. Build with :func:`load_scenario`; run with :func:`run` or :meth:`run`."""

    name: str
    vibration: str
    controller_kind: str
    params: dict[str, Any]
    robot: Robot
    q0: np.ndarray
    v0: np.ndarray
    surface: PlaneContact
    trajectory: Trajectory
    force: ForceProfile
    base_path: Trajectory | None
    controller: Any
    sensors: Sensors
    task_rows: list[int]
    extra_meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return float(self.params["dt"])

    @property
    def duration(self) -> float:
        """Simulated time [s]."""
        return float(self.params["duration"])

    def gains(self) -> dict[str, Any]:
        """The gains of this case (for reports)."""
        p = self.params
        g: dict[str, Any] = {"smic": {k: p[k] for k in ("M_m", "B_m", "K_m", "K_f", "F1", "A", "k_s", "alpha",
                                                          "beta", "phi")}}
        if self.controller_kind == "impedance":
            g = {"impedance": {k: p[k] for k in ("M_m", "B_m", "K_m", "K_f")}}
        if self.vibration in PAPER_GAINS:
            paper = PAPER_GAINS[self.vibration]
            g[self.vibration] = {name: p[name] for name in paper.names}
        if self.vibration == "arm":
            g["arm"] = {k: p[k] for k in ("arm_zeta_heave", "arm_zeta_roll", "arm_zeta_pitch")}
        if p["endpoint_correction"]:
            g["endpoint"] = {"cutoff": p["endpoint_cutoff"], "gain": p["endpoint_gain"]}
        return g

    def meta(self) -> dict[str, Any]:
        """Metadata stored in the result: enough to rebuild the scenario."""
        return {"scenario": {"name": self.name, "vibration": self.vibration, "controller": self.controller_kind,
                             "params": self.params},
                "F_d": float(self.params["F_d"]), "task_rows": self.task_rows, "gains": self.gains(),
                **self.extra_meta}

    def run(self, progress: Callable[[float], None] | None = None, **kwargs: Any) -> Result:
        """Simulate this scenario (see :func:`run`)."""
        return run(self, progress=progress, **kwargs)

    def describe(self) -> str:
        """The parameter table with sources (``fbmm info --scenario``)."""
        return describe_params(self.name, self.params)


def describe_params(name: str, values: dict[str, Any] | None = None) -> str:
    """Table of a scenario's parameters: value, unit and source (paper or assumption with reason)."""
    table = SCENARIO_PARAMS[name]
    values = values or {k: p.default for k, p in table.items()}
    width = max(len(k) for k in table)
    lines = [f"scenario {name!r}: {len(table)} parameters (paper values, and assumptions with their reasons)"]
    for key, spec in table.items():
        val = values[key]
        sval = f"{val:g}" if isinstance(val, float) else str(val)
        lines.append(f"  {key:<{width}}  {sval:>10} {spec.unit:<13} {spec.source}")
    return "\n".join(lines)


#: The values of the scenario parameters of kind ``choice``: the task controllers' options.
CHOICES = {"dynamics_model": DYNAMICS, "task_feedback": TASK_FEEDBACK}


def _validate(name: str, overrides: dict[str, Any]) -> dict[str, Any]:
    return check_params(SCENARIO_PARAMS[name], overrides, f"scenario {name!r}", choices=CHOICES)


def robot_aliases(name: str) -> dict[str, str]:
    """The robot's own parameter names scenario ``name`` accepts for its ``robot_<name>`` rows (``k`` → ``robot_k``).

    Only where the short name is not a scenario parameter itself, so that an alias never hides a row.
    """
    table = SCENARIO_PARAMS[name]
    return {k.removeprefix("robot_"): k for k in table
            if k.startswith("robot_") and k.removeprefix("robot_") not in table}


def resolve_names(name: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` with the robot's own names written as the scenario's (``{"k": 500}`` → ``{"robot_k": 500}``).

    Raises:
        ParameterError: an unknown scenario, or a parameter given under both names.
    """
    if name not in SCENARIO_PARAMS:
        raise unknown_scenario(name)
    aliases = robot_aliases(name)
    out: dict[str, Any] = {}
    given: dict[str, str] = {}
    for key, value in overrides.items():
        canonical = aliases.get(key, key)
        if canonical in out:
            raise ParameterError(key, value, f"one of {given[canonical]!r} and {key!r}, which name the same "
                                 f"parameter {canonical!r}")
        out[canonical], given[canonical] = value, key
    return out


def _inert(name: str, vibration: str, controller: str, params: Mapping[str, Any],
           keys: Iterable[str]) -> dict[str, ParameterError]:
    """The parameters among ``keys`` that act in no part of the case, each with the error that says so."""
    out: dict[str, ParameterError] = {}
    table = SCENARIO_PARAMS[name]
    for key in keys:
        acts = table[key].acts
        if acts is not None and not acts.holds(vibration, controller, dict(params)):
            has = acts.has(vibration, controller, dict(params))
            out[key] = ParameterError(
                key, params[key], f"a parameter of a case with {acts.needs()}",
                f"parameter {key!r} is {acts.what}: it acts only with {acts.needs()}, and this case has {has}, so "
                "setting it would change nothing")
    return out


def acting(name: str, vibration: str, controller: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` (names resolved) without the parameters that would change nothing in this case.

    For settings shared by several cases (``fbmm compare``, ``fbmm compare-damping``): each case gets the ones that
    act in it; :func:`check_shared` first makes sure that each acts in at least one.
    """
    resolved = resolve_names(name, overrides)
    params = _validate(name, resolved)
    inert = _inert(name, vibration, controller, params, resolved)
    return {k: v for k, v in resolved.items() if k not in inert}


def check_shared(name: str, cases: Sequence[tuple[str, str, Mapping[str, Any]]], overrides: Mapping[str, Any]) -> None:
    """Every parameter of ``overrides`` acts in at least one of ``cases`` (``(vibration, controller, extra)``).

    Raises:
        ParameterError: a parameter that would change nothing in any of the cases (the first case's message, and the
            cases), or a bad name or value.
    """
    resolved = resolve_names(name, overrides)
    first: dict[str, ParameterError] = {}
    somewhere: set[str] = set()
    for vibration, controller, extra in cases:
        params = _validate(name, {**resolved, **resolve_names(name, extra)})
        inert = _inert(name, vibration, controller, params, resolved)
        somewhere |= set(resolved) - set(inert)
        for key, error in inert.items():
            first.setdefault(key, error)
    for key in resolved:
        if key not in somewhere and key in first:
            labels = ", ".join(f"{v}/{c}" for v, c, _ in cases)
            raise ParameterError(key, first[key].value, first[key].valid,
                                 f"{first[key]} (in every case run here: {labels})")


def _smic_gains(p: dict[str, Any], dim: int, normal_row: int) -> SMICGains:
    k_f = np.zeros(dim)
    k_f[normal_row] = p["K_f"]
    return SMICGains(dim, M_m=p["M_m"], B_m=p["B_m"], K_m=p["K_m"], K_f=k_f, F1=p["F1"], F2=1.0, A=p["A"],
                     k=p["k_s"], alpha=p["alpha"], beta=p["beta"], phi=p["phi"])


def build_controller(kind: str, vibration: str, p: dict[str, Any], trajectory: Trajectory, force: ForceProfile,
                     base_path: Trajectory | None, surface: PlaneContact, normal_row: int, rows: list[int]) -> Any:
    """The case's controller from validated parameters ``p``: SMIC or the impedance baseline, with AVCB/AVEE.

    Args:
        kind: ``"smic"`` or ``"impedance"``.
        vibration: ``"none"``, ``"avcb"``, ``"avee"`` or ``"arm"``.
        p: The scenario's parameters.
        trajectory, force, base_path: The task references.
        surface: The contact surface (its normal for AVEE).
        normal_row: The task row along the surface normal (the force row).
        rows: The world rows of the task.
    """
    gains = _smic_gains(p, trajectory.dim, normal_row)
    opts = {"base_path": base_path, "task_rows": rows, "dynamics": p["dynamics_model"],
            "task_feedback": p["task_feedback"],
            "measured_rows": [normal_row] if p["task_feedback"] == "slow" and p["measured_normal"] else [],
            "force_feedforward": p["force_feedforward"]}
    if vibration == "arm":
        zeta = {k: p[f"arm_zeta_{k}"] for k in ("heave", "roll", "pitch")}
        opts["arm_damping"] = ArmDamping(zeta,
                                         reaction_threshold=p["arm_reaction_threshold"],
                                         max_damping=p["arm_max_damping"], washout=p["arm_washout"],
                                         highpass=p["arm_highpass"])
    if p["endpoint_correction"]:
        if p["task_feedback"] != "slow":
            raise ParameterError("endpoint_correction", True, "false unless task_feedback = 'slow' (the measured "
                                 "feedback already acts on the true EE)")
        opts["endpoint_correction"] = EndpointCorrection(p["endpoint_cutoff"], p["endpoint_gain"],
                                                         ramp=p["endpoint_ramp"])
    if kind == "smic":
        main: Any = SMIC(trajectory, force, gains, **opts)
    else:
        main = Impedance.from_gains(trajectory, force, gains, **opts)
    parts = [main]
    if vibration == "avcb":
        parts.append(AVCB(PAPER_GAINS["avcb"].gains_of(p)))
    elif vibration == "avee":
        parts.append(AVEE(surface.normal, trajectory, PAPER_GAINS["avee"].gains_of(p), task_rows=rows))
    return Composite(*parts) if len(parts) > 1 else main


def build_sensors(p: dict[str, Any]) -> Sensors:
    """The sensors of the ``noise_*``, ``seed`` and ``accel_cutoff`` parameters."""
    noise = SensorNoise(q=p["noise_q"], v=p["noise_v"], force=p["noise_force"], accel=p["noise_accel"])
    return Sensors(noise, seed=p["seed"], accel_cutoff=p["accel_cutoff"])


def robot_params(p: dict[str, Any]) -> dict[str, Any]:
    """The robot's parameters among a scenario's: the ``robot_<name>`` rows, without the prefix."""
    return {k.removeprefix("robot_"): v for k, v in p.items() if k.startswith("robot_")}


def _build_planar(p: dict[str, Any], vibration: str, kind: str) -> Scenario:
    robot = fbmm.load_robot("planar", **robot_params(p))
    q_start = robot.q0.copy()
    q_start[2], q_start[3] = p["theta1_0"], p["theta2_0"]
    q0 = robot.static_equilibrium(q_start)
    p0 = robot.ee_position(q0)
    if p["approach_end"] <= p["approach_start"]:
        raise ParameterError("approach_end", p["approach_end"], f"> approach_start = {p['approach_start']:g} s")
    if p0[2] >= p["y_d"] - p["F_d"] / p["wall_stiffness"]:
        raise ParameterError("theta1_0", p["theta1_0"], "a start pose with the EE below the roof")
    travel = Line([0.0], [p["speed"]], 0.0, ramp=p["speed_ramp"]) if p["speed"] else Constant([0.0])
    x_traj = _offset(travel, p0[0])
    z_traj = MinimumJerk([p0[2]], [p["y_d"]], p["approach_start"], p["approach_end"])
    trajectory = Stack([x_traj, z_traj])
    base_path = _offset(travel, q0[0])
    roof_height = p["y_d"] - p["F_d"] / p["wall_stiffness"]  # the EE at y_d presses F_d into the roof
    surface = PlaneContact([0.0, 0.0, roof_height], [0.0, 0.0, -1.0], p["wall_stiffness"], p["wall_damping"],
                           p["mu"], name="roof")
    force = ConstantForce([0.0, p["F_d"]])
    rows = [0, 2]
    ctrl = build_controller(kind, vibration, p, trajectory, force, base_path, surface, 1, rows)
    return Scenario("planar", vibration, kind, p, robot, q0, np.zeros(robot.nv), surface, trajectory, force,
                    base_path, ctrl, build_sensors(p), rows, {"roof_height": roof_height})


def _offset(traj: Trajectory, offset: float) -> Trajectory:
    return Sum([traj, Constant([offset])])


def _build_spatial(p: dict[str, Any], vibration: str, kind: str) -> Scenario:
    robot = fbmm.load_robot("spatial", **robot_params(p))
    q0 = robot.static_equilibrium(robot.q0)
    p0 = robot.ee_position(q0)
    wall_y = p["y_d"] - p["F_d"] / p["wall_stiffness"]
    if p0[1] >= wall_y:
        raise ParameterError("y_d", p["y_d"], f"a wall beyond the start EE position y = {p0[1]:.3f} m")
    if p["approach_end"] <= p["approach_start"]:
        raise ParameterError("approach_end", p["approach_end"], f"> approach_start = {p['approach_start']:g} s")
    if p["circle_start"] < p["approach_end"]:
        raise ParameterError("circle_start", p["circle_start"], f">= approach_end = {p['approach_end']:g} s")
    centre = np.array([p["circle_centre_x"], p["y_d"], p["circle_centre_z"]])
    start_pt = centre + np.array([p["radius"], 0.0, 0.0])
    approach = MinimumJerk(p0, start_pt, p["approach_start"], p["approach_end"])
    circle = Circle(centre, p["radius"], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], p["circle_period"], p["circle_start"],
                    ramp=p["circle_ramp"])
    trajectory = Piecewise([(0.0, approach), (p["circle_start"], circle)])
    surface = PlaneContact([0.0, wall_y, 0.0], [0.0, -1.0, 0.0], p["wall_stiffness"], p["wall_damping"], p["mu"],
                           name="wall")
    force = ConstantForce([0.0, p["F_d"], 0.0])
    rows = [0, 1, 2]
    ctrl = build_controller(kind, vibration, p, trajectory, force, None, surface, 1, rows)
    return Scenario("spatial", vibration, kind, p, robot, q0, np.zeros(robot.nv), surface, trajectory, force,
                    None, ctrl, build_sensors(p), rows, {"wall_y": wall_y})


_BUILDERS: dict[str, Callable[[dict[str, Any], str, str], Scenario]] = {
    "planar": _build_planar,
    "spatial": _build_spatial,
}


def register_scenario(name: str, params: dict[str, ScenarioParam],
                      builder: Callable[[dict[str, Any], str, str], Scenario]) -> None:
    """Add a scenario (its parameter table and builder) to the registry."""
    SCENARIO_PARAMS[name] = params
    _BUILDERS[name] = builder


def scenario_names() -> list[str]:
    """Names of the registered scenarios."""
    return list(_BUILDERS)


def unknown_scenario(name: Any) -> ParameterError:
    """The error for a scenario name that is not registered: the nearest names suggested, every name listed."""
    close = nearest(str(name), scenario_names())
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    return ParameterError("scenario", name, f"one of {', '.join(scenario_names())}",
                          f"unknown scenario {name!r}{hint}; valid: {', '.join(scenario_names())}")


def load_scenario(name: str, vibration: str = "none", controller: str = "smic", **overrides: Any) -> Scenario:
    """Build scenario ``name`` with the active vibration control ``vibration`` and main ``controller``.

    Args:
        name: One of :func:`scenario_names` (``"planar"``, ``"spatial"``, ...).
        vibration: ``"none"``, ``"avcb"`` (paper Case 1), ``"avee"`` (paper Case 2) or ``"arm"`` (the base
            damped through the arm's reaction, :class:`controllers.ArmDamping`).
        controller: ``"smic"`` (the paper's), ``"impedance"`` (baseline), ``"planned"`` or ``"mpc"`` (plans of
            :mod:`fbmm.ocp` on the scenario's task, :mod:`sims.planning`).
        **overrides: Parameters of the scenario's table (:data:`SCENARIO_PARAMS`), validated by name; a robot
            parameter also under the robot's own name (``k`` for ``robot_k``, :func:`robot_aliases`).

    Raises:
        ParameterError: unknown name, vibration, controller or parameter (the message suggests the nearest valid
            names), a bad value, or a parameter that acts in no part of this case (an AVEE gain without
            ``vibration="avee"``, :class:`Acts`): the message names the option that would use it.
    """
    if name not in _BUILDERS:
        raise unknown_scenario(name)
    if vibration not in VIBRATIONS:
        raise ParameterError("vibration", vibration, f"one of {list(VIBRATIONS)}")
    if controller not in CONTROLLERS:
        raise ParameterError("controller", controller, f"one of {list(CONTROLLERS)}")
    overrides = resolve_names(name, overrides)
    params = _validate(name, overrides)
    for error in _inert(name, vibration, controller, params, overrides).values():
        raise error
    check_control_period(params["control_period"], params["dt"], MAX_STEPS)
    if controller in PLANNERS:
        from sims.planning import with_planner  # crocoddyl: imported only for a planning controller

        return with_planner(_BUILDERS[name](params, vibration, "smic"), controller)
    return _BUILDERS[name](params, vibration, controller)


def actuators(scenario: Scenario) -> list[fbmm.Actuator]:
    """The actuators a scenario adds to its robot's.

    The paper's EE actuator (:func:`controllers.avee.avee_actuator`) on its surface, in every case, so that every
    case records the same channels (``active.avee`` is zero where no AVEE commands it).
    """
    return avee_actuator(scenario.robot, [scenario.surface])


def simulator(scenario: Scenario, **kwargs: Any) -> fbmm.Simulator:
    """The :class:`fbmm.Simulator` of ``scenario`` (``engine=``, limits: keyword arguments of the simulator).

    Its states start from ``scenario.q0, scenario.v0`` (``sim.reset(scenario.q0, scenario.v0)``).
    """
    return fbmm.Simulator(scenario.robot, scenario.surface, scenario.controller, scenario.sensors, scenario.dt,
                          scenario.params["control_period"], meta=scenario.meta(), actuators=actuators(scenario),
                          **kwargs)


def run(scenario: Scenario, progress: Callable[[float], None] | None = None, **kwargs: Any) -> Result:
    """Simulate ``scenario``; extra keyword arguments go to :func:`fbmm.simulate` (``record_every``, ...)."""
    return fbmm.simulate(scenario.robot, scenario.q0, scenario.v0, scenario.duration, scenario.dt,
                         scenario.controller, scenario.surface, sensors=scenario.sensors,
                         control_period=scenario.params["control_period"], progress=progress,
                         meta=scenario.meta(), actuators=actuators(scenario), **kwargs)
