"""The excitation experiment of identification and the glue of ``fbmm identify`` (issue 31, docs/design.md §12).

The experiment is the paper's task run as a test a real robot can do safely, in three phases that excite what
is to be identified: a minimum-jerk swing of the arm from its start pose to the surface (it rocks the base on its
tyres or suspension: the base's stiffness and damping), a press onto the surface under SMIC force control (the
surface's stiffness) and a slide along it (the friction coefficient). :func:`excitation` builds it from the
scenario tables (``planar``: the roof with μ = 0.3, a 0.05 m/s slide; ``spatial``: the wall and the circle);
:func:`write_motion` writes what a robot replays: the EE reference and the commanded joint torques of the
simulated run, sample by sample. :func:`design` says which parameters the experiment determines: the standard
errors the fit would have at the truth (the Cramér–Rao bound of the experiment at the given noise).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm import identify as ident
from fbmm.errors import ParameterError
from fbmm.result import Result
from sims.modal import analyse
from sims.scenario import Scenario, load_scenario, run

__all__ = ["EXPERIMENTS", "excitation", "scenario_truth", "synthetic_recording", "write_motion", "design",
           "scenario_overrides_of", "FIT_DEFAULTS"]

#: The overrides of the paper scenario that make each robot's excitation experiment.
EXPERIMENTS: dict[str, dict[str, Any]] = {"planar": {"mu": 0.3}, "spatial": {}}
#: The parameters the experiment is designed to identify.
FIT_DEFAULTS = {"planar": ["k", "c", "wall_stiffness", "mu"], "spatial": ["K1", "K2", "c_t", "wall_stiffness", "mu"]}


def excitation(robot: str = "spatial", **overrides: Any) -> Scenario:
    """The excitation experiment of ``robot`` (``planar`` or ``spatial``), no vibration control.

    Raises:
        ParameterError: another robot, or a bad scenario override.
    """
    if robot not in EXPERIMENTS:
        raise ParameterError("robot", robot, f"one of {', '.join(EXPERIMENTS)} (the robots with an excitation "
                             "experiment)")
    return load_scenario(robot, "none", "smic", **{**EXPERIMENTS[robot], **overrides})


def scenario_truth(scenario: Scenario) -> dict[str, float]:
    """The values of the identifiable parameters in ``scenario`` (names of :func:`fbmm.identify.parameter_names`)."""
    robot = scenario.robot
    table = ident.parameter_names(robot, [scenario.surface])
    elements = ident.owners(robot, [*robot.force_elements, scenario.surface])
    return {name: par.value(elements) for name, par in table.items()}


def synthetic_recording(scenario: Scenario, noise: float = 0.01, seed: int = 0) -> tuple[ident.Recording, Result]:
    """Run ``scenario`` (native engine, every step recorded) and read it as the sensors would, with noise."""
    result = run(scenario)
    return ident.recording_from_result(result, noise=noise, seed=seed, truth=scenario_truth(scenario)), result


def write_motion(scenario: Scenario, result: Result, path: str | Path) -> Path:
    """Write the experiment for hardware as a CSV, one row per step of the simulated run.

    Columns: ``t [s]``, the EE reference ``ee_ref.x/y/z [m]`` and the commanded ``tau.<coordinate>`` [N or N·m].
    """
    path = Path(path)
    robot = scenario.robot
    t = np.asarray(result.t)
    ref = scenario.trajectory.sample(t)[0]
    cols = ["t [s]"] + [f"ee_ref.{'xyz'[r]} [m]" for r in scenario.task_rows] + \
        [f"tau.{robot.q_names[i]} [{'N' if robot.q_names[i] in ('x', 'x_b', 'y_b') else 'N*m'}]"
         for i in robot.actuated]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for k in range(len(t)):
            w.writerow([f"{t[k]:.6f}", *(f"{x:.9g}" for x in ref[k]),
                        *(f"{x:.9g}" for x in np.asarray(result.tau[k])[robot.actuated])])
    return path


def design(scenario: Scenario, fit: Sequence[str], noise: float = 0.01, segment: float = 0.5,
           progress: Callable[[str], None] | None = None) -> ident.Fit:
    """Which parameters the experiment determines: the fit's statistics at the truth (true states and values).

    The Jacobian at the truth with the noise levels of ``noise`` times each channel's RMS gives the standard error
    the fit would reach (Cramér–Rao), and the identifiability verdicts, without fitting.
    """
    rec, result = synthetic_recording(scenario, noise=0.0)
    robot = scenario.robot
    surfaces = ident._surfaces(robot, rec.surfaces)
    params = ident.resolve_parameters(robot, surfaces, list(fit))
    rec.noise = {c: noise / 0.01 * np.asarray(v) for c, v in (rec.noise or {}).items()}
    prob = ident._Problem(rec, robot, surfaces, params, ident.CHANNELS, segment, progress)
    xis = [np.concatenate([pin.difference(robot.model, seg.q_ref, result.q[seg.start]),
                           result.v[seg.start] - seg.v_ref]) for seg in prob.segments]
    x = np.concatenate([np.zeros(prob.n_p), *xis])
    r = prob.residuals(x)
    jac = prob.dense(prob.jacobian_blocks(x))
    out = ident._statistics(prob, x, r, jac, True, "design at the truth", 0.0, "analytic", rec.truth, "iid")
    # at the truth the residual is the model's rounding: the standard errors are those of unit weighted noise
    scale = np.sqrt(1.0 / max(out.sigma2, 1e-300))
    out.stderr = out.stderr * scale
    out.sigma2 = 1.0
    for i, name in enumerate(out.names):
        rel = out.stderr[i] / abs(out.estimate[i])
        note = out.notes.get(name, "")
        if rel > ident.NOT_IDENTIFIABLE_REL_SE and not note.startswith("lies along"):
            out.notes[name] = f"standard error {100 * rel:.0f} % of the value"
        elif rel <= ident.NOT_IDENTIFIABLE_REL_SE and note.startswith("standard error"):
            out.notes.pop(name)
        out.identifiable[i] = name not in out.notes
    return out


def scenario_overrides_of(robot: str, values: Mapping[str, float]) -> dict[str, float]:
    """Fitted values as overrides of the robot's scenario, for ``fbmm modes`` on the fitted model.

    ``K1`` → ``robot_K1``, ``<surface>.stiffness`` → ``wall_stiffness``.
    """
    out: dict[str, float] = {}
    for name, value in values.items():
        attr = name.split(".", 1)[1] if "." in name else None
        if attr is not None:
            out[{"stiffness": "wall_stiffness", "damping": "wall_damping", "mu": "mu"}[attr]] = float(value)
        elif name in ("wall_stiffness", "wall_damping", "mu"):
            out[name] = float(value)
        else:
            out[f"robot_{name}"] = float(value)
    return out


def write_report(fit: ident.Fit, recording: ident.Recording, out: Path, robot: str, *, figure: bool = True,
                 modes: bool = True) -> dict[str, Any]:
    """Write ``fit.json``, ``table.txt``, ``fit.png`` (measured vs fitted) and the fitted model's modes."""
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"fit": fit.to_dict(), "table": fit.table()}
    (out / "table.txt").write_text(fit.table() + "\n")
    if figure:
        pred = ident.predict(recording, fit)
        from matplotlib.figure import Figure  # matplotlib (extra "plot"): imported only when a figure is asked for

        chans = list(fit.noise)
        fig = Figure(figsize=(10, 2.6 * len(chans)))
        axes = fig.subplots(len(chans), 1, sharex=True, squeeze=False)
        for ax, c in zip(axes[:, 0], chans, strict=True):
            for j in range(recording.channels[c].shape[1]):
                line, = ax.plot(recording.t, recording.channels[c][:, j], lw=0.5, alpha=0.5)
                ax.plot(recording.t, pred[c][:, j], lw=1.0, color=line.get_color())
            ax.set_ylabel(c)
        axes[-1, 0].set_xlabel("t [s]")
        axes[0, 0].set_title("measured (thin) and fitted (thick)")
        fig.tight_layout()
        fig.savefig(out / "fit.png", dpi=110)
        report["figure"] = str(out / "fit.png")
    if modes and robot in EXPERIMENTS:
        ma = analyse(robot, "none", "smic", **{**EXPERIMENTS[robot],
                                              **scenario_overrides_of(robot, dict(zip(fit.names, fit.estimate,
                                                                                      strict=True)))})
        report["modes"] = [m.to_dict() for m in ma.modes if m.frequency_hz <= 100.0]
        report["modes_table"] = ma.table(100.0)
        (out / "modes.txt").write_text(ma.table(100.0) + "\n")
    (out / "fit.json").write_text(json.dumps(report, indent=2, default=_json))
    return report


def _json(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
