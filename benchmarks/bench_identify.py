"""Identification (``fbmm.identify``): the analytic fit against the same fit with finite-difference Jacobians.

case
    the excitation experiment of ``--robot`` (``sims.identify.excitation``: approach, press and slide; planar: the
    roof with mu = 0.3, 4 s; spatial: the wall, 10 s, or ``--duration``), recorded at every step by the native
    engine, read as the encoders, the base IMU and the force sensor would, with white noise of ``--noise`` times
    each channel's RMS (seed ``--seed``). The fitted parameters (planar ``k, c, wall_stiffness, mu``; spatial
    ``K1, K2, c_t, wall_stiffness, mu``) start ``--offset`` off the truth, alternately above and below.
fits
    ``jacobian="analytic"`` (forward sensitivities through the step) and ``jacobian="fd"`` (forward differences
    of simulations: one perturbed simulation of every segment per parameter and one of its segment per state
    column, the anchors' method), the same stages, segments and tolerances. For each: simulated steps (plain
    and sensitivity passes; a sensitivity step costs more than a plain one), wall time, residual evaluations,
    Jacobians, the estimates, their standard errors and relative errors against the truth, and whether it
    converged. ``--payload KG`` puts that point mass at the robot's EE and fits ``payload`` beside the others
    (its derivative is on the Python step: the sensitivity steps of such a fit are the slower path).
    ``--seeds N`` adds the coverage count of the analytic fit over N noise seeds: for each parameter, in how many
    the ±2σ interval covers the truth (a parameter the fit reports not identifiable never counts), with the fit's
    standard errors (the HAC sandwich) and with the iid formula's (``covered_iid``), one line per
    seed on stderr.
per step
    the cost of one plain step (native engine, the recorded commands replayed by a Python controller, with the
    channels computed) and one sensitivity step (the Python step's Jacobian with the parameters, in contact with
    friction where the recording has it), from one segment each.

Usage::

    python benchmarks/bench_identify.py [--robot planar|spatial] [--json PATH] [--seeds N] [--jobs N] [--no-fd]
        [--payload KG] [--threads N] [--held-out | --held-out-from JSON]

JSON keys: ``benchmark, robot, duration_s, noise, offset, truth, start, fits, payload_kg, per_step, coverage, versions,
machine, source``; ``fits[analytic|fd]`` has ``steps, wall_s, n_fun, n_jac, converged, message, estimate,
stderr, stderr_iid, rel_error, sigma2, fits_noise, covariance``; ``coverage`` has ``seeds, finished, covered,
covered_iid, fits_noise, per_seed`` (with ``--json`` the file is rewritten as each seed finishes, so a run cut off
keeps the seeds it finished, ``finished`` of ``seeds``); with ``--held-out`` (or only it, ``--held-out-from
JSON``) ``held_out`` has ``motion, noise_seed, fitted, start``, each of the last two ``error_over_noise`` (per
channel: the prediction's RMS error over the noise, ``identify.validate``), ``steps, wall_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step as bs  # noqa: E402 - the sibling script's versions/machine/source

from fbmm import identify as ident  # noqa: E402
from sims import identify as experiment  # noqa: E402


def _fit(rec: ident.Recording, names: list[str], start: dict[str, float], kind: str, segment: float,
         verbose: bool, threads: int | None = None) -> dict[str, Any]:
    fit = ident.identify(rec, names, start=start, jacobian=kind, segment=segment, threads=threads,
                         progress=(lambda m: print(m, file=sys.stderr, flush=True)) if verbose else None)
    truth = np.array([rec.truth[n] for n in names])
    return {"steps": fit.steps, "wall_s": fit.wall, "n_fun": fit.n_fun, "n_jac": fit.n_jac,
            "converged": fit.converged, "message": fit.message,
            "estimate": dict(zip(names, fit.estimate.tolist(), strict=True)),
            "stderr": dict(zip(names, fit.stderr.tolist(), strict=True)),
            "rel_error": dict(zip(names, ((fit.estimate - truth) / truth).tolist(), strict=True)),
            "within_2sigma": dict(zip(names, (np.abs(fit.estimate - truth) <= 2 * fit.stderr).tolist(),
                                      strict=True)),
            "stderr_iid": dict(zip(names, np.asarray(fit.stderr_iid).tolist(), strict=True)),
            "within_2sigma_iid": dict(zip(names, (np.abs(fit.estimate - truth)
                                                  <= 2 * np.asarray(fit.stderr_iid)).tolist(), strict=True)),
            "covariance": fit.covariance,
            "identifiable": dict(zip(names, fit.identifiable, strict=True)), "sigma2": fit.sigma2,
            "fits_noise": fit.fits_noise}


def per_step(rec: ident.Recording, names: list[str], segment: float) -> dict[str, Any]:
    """Milliseconds per plain step and per sensitivity step, on the segment with the most contact."""
    robot = ident.load_robot(rec.robot, **rec.robot_params)
    surfaces = ident._surfaces(robot, rec.surfaces)
    prob = ident._Problem(rec, robot, surfaces, ident.resolve_parameters(robot, surfaces, names), ident.CHANNELS,
                          segment, None)
    seg = prob.segments[-1]
    xi = np.zeros(2 * robot.nv)
    n = seg.stop - seg.start - 1
    t0 = time.perf_counter()
    prob.simulate(seg, xi)
    plain = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    prob.sensitivities(seg, xi)
    sens = (time.perf_counter() - t0) / (n + 1)
    return {"segment": [seg.start, seg.stop], "in_contact": prob.in_contact(seg), "plain_ms": 1e3 * plain,
            "sensitivity_ms": 1e3 * sens, "ratio": sens / plain}


#: The held-out motion of each robot (scenario overrides): another approach, and on the spatial robot another
#: circle; recorded with another noise seed (``--held-out``).
HELD_OUT = {"planar": {"approach_end": 1.6}, "spatial": {"approach_end": 2.2, "circle_period": 4.0}}


def held_out(robot: str, names: list[str], estimate: dict[str, float], start: dict[str, float], noise: float,
             duration: float | None, segment: float, payload: float = 0.0) -> dict[str, Any]:
    """The fitted model's prediction of a held-out recording (:data:`HELD_OUT`'s motion, noise seed 1).

    ``identify.validate`` holds the parameters at ``estimate`` and fits only each segment's start state; the same
    with the fit's start values beside it (what the prediction error of a model 50 % off is).
    """
    overrides = {**HELD_OUT[robot], **({} if duration is None else {"duration": duration}),
                 **({"robot_payload": payload} if payload > 0.0 else {})}
    rec, _ = experiment.synthetic_recording(experiment.excitation(robot, **overrides), noise=noise, seed=1)
    out: dict[str, Any] = {"motion": overrides, "noise_seed": 1}
    for key, values in (("fitted", estimate), ("start", start)):
        fit = SimpleNamespace(names=list(names), estimate=np.array([values[n] for n in names]),
                              noise=dict.fromkeys(ident.CHANNELS))
        t0 = time.perf_counter()
        val = ident.validate(rec, fit, segment=segment)  # type: ignore[arg-type]  # names, estimate, noise
        out[key] = {"error_over_noise": val.error_over_noise, "steps": val.steps, "wall_s": time.perf_counter() - t0}
    return out


def _coverage_fit(robot: str, overrides: dict[str, Any], noise: float, seed: int, names: list[str],
                  start: dict[str, float], segment: float, threads: int | None) -> dict[str, Any]:
    """One seed of the coverage count (a worker process's task with ``--jobs``)."""
    r, _ = experiment.synthetic_recording(experiment.excitation(robot, **overrides), noise=noise, seed=seed)
    return _fit(r, names, start, "analytic", segment, False, threads)


def run(robot: str = "planar", duration: float | None = None, noise: float = 0.01, offset: float = 0.5,
        seed: int = 0, seeds: int = 0, fd: bool = True, segment: float = 0.5, verbose: bool = False,
        jobs: int = 1, checkpoint: Callable[[dict[str, Any]], None] | None = None,
        payload: float = 0.0, threads: int | None = None) -> dict[str, Any]:
    """Measure; returns the JSON-ready report (``jobs`` processes fit the coverage seeds).

    ``checkpoint`` is called with the report so far after each coverage seed (the JSON a run cut off keeps).
    With ``payload`` [kg] > 0 the robot carries that EE payload and the fit has ``payload`` as well.
    """
    measured = {"versions": bs.versions(), "machine": bs.machine(), "source": bs.source()}  # the code loaded now
    overrides: dict[str, Any] = {} if duration is None else {"duration": duration}
    names = list(experiment.FIT_DEFAULTS[robot])
    if payload > 0.0:
        overrides["robot_payload"] = payload
        names.append("payload")
    scenario = experiment.excitation(robot, **overrides)
    rec, _ = experiment.synthetic_recording(scenario, noise=noise, seed=seed)
    truth = {n: rec.truth[n] for n in names}
    start = {n: truth[n] * (1 + offset if i % 2 == 0 else 1 - offset) for i, n in enumerate(names)}
    fits = {"analytic": _fit(rec, names, start, "analytic", segment, verbose, threads)}
    if fd:
        fits["fd"] = _fit(rec, names, start, "fd", segment, verbose, threads)
        fits["fd_over_analytic_steps"] = fits["fd"]["steps"] / fits["analytic"]["steps"]
        fits["fd_over_analytic_wall"] = fits["fd"]["wall_s"] / fits["analytic"]["wall_s"]

    def report(coverage: dict[str, Any] | None) -> dict[str, Any]:
        return {"benchmark": "bench_identify", "robot": robot, "duration_s": scenario.duration, "noise": noise,
                "offset": offset, "segment_s": segment, "truth": truth, "start": start, "fits": fits,
                "payload_kg": payload, "threads": threads, "coverage_threads": seed_threads, "per_step": steps,
                "coverage": coverage, **measured}

    steps = per_step(rec, names, segment)
    # the coverage seeds' fits share the cores among the jobs
    seed_threads = threads if threads is not None else max(1, (os.cpu_count() or 1) // jobs)
    coverage = None
    if seeds:
        outs: dict[int, dict[str, Any]] = {}
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_coverage_fit, robot, overrides, noise, 1000 + s, names, start, segment,
                                   seed_threads): 1000 + s
                       for s in range(seeds)}
            for fut in as_completed(futures):  # a line per seed as it finishes
                out = outs[futures[fut]] = fut.result()
                print(f"seed {futures[fut]}: " + ", ".join(f"{n} {100 * out['rel_error'][n]:+.3f} % "
                                                          f"({'in' if out['within_2sigma'][n] else 'OUT'}"
                                                          f"{'' if out['identifiable'][n] else ', not identifiable'})"
                                                          for n in names)
                      + f"; sigma2 {out['sigma2']:.3f}{'' if out['fits_noise'] else ' (misfit)'}, "
                        f"{out['wall_s']:.0f} s", file=sys.stderr, flush=True)
                if checkpoint is not None:  # a run cut off keeps the seeds it finished
                    checkpoint(report(_coverage(names, seeds, outs)))
        coverage = _coverage(names, seeds, outs)
    return report(coverage)


def _coverage(names: list[str], seeds: int, outs: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """The coverage counts over the seeds in ``outs`` (``finished`` of ``seeds``)."""
    counts, counts_iid, per_seed = dict.fromkeys(names, 0), dict.fromkeys(names, 0), []
    for key in sorted(outs):
        out = outs[key]
        for n in names:
            # a parameter reported not identifiable has an interval of no use (often infinite): never a cover
            counts[n] += int(out["within_2sigma"][n] and out["identifiable"][n])
            counts_iid[n] += int(out["within_2sigma_iid"][n] and out["identifiable"][n])
        per_seed.append({"seed": key, **{k: out[k] for k in ("converged", "fits_noise", "rel_error", "stderr",
                                                              "stderr_iid", "sigma2", "steps", "wall_s",
                                                              "covariance")}})
    return {"seeds": seeds, "finished": len(outs), "covered": counts, "covered_iid": counts_iid,
            "fits_noise": sum(int(out["fits_noise"]) for out in outs.values()), "per_seed": per_seed}


def format_table(report: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [f"{report['robot']}: {report['duration_s']:g} s excitation, noise {100 * report['noise']:g} % RMS, "
             f"start {100 * report['offset']:g} % off"]
    for kind in ("analytic", "fd"):
        f = report["fits"].get(kind)
        if f is None:
            continue
        errs = ", ".join(f"{n} {100 * e:+.3f} % (±{2 * f['stderr'][n] / abs(report['truth'][n]) * 100:.2f} %)"
                         for n, e in f["rel_error"].items())
        lines.append(f"{kind:<9} {f['steps']:>9} steps {f['wall_s']:8.1f} s  {f['n_fun']} evaluations, "
                     f"{f['n_jac']} Jacobians, {'converged' if f['converged'] else 'NOT converged'}; {errs}")
    if "fd_over_analytic_steps" in report["fits"]:
        lines.append(f"fd / analytic: {report['fits']['fd_over_analytic_steps']:.2f}x the steps, "
                     f"{report['fits']['fd_over_analytic_wall']:.2f}x the wall time")
    p = report["per_step"]
    lines.append(f"per step: plain {p['plain_ms']:.3f} ms, sensitivity {p['sensitivity_ms']:.3f} ms "
                 f"({p['ratio']:.0f}x; segment {p['segment']}, {'in contact' if p['in_contact'] else 'free'})")
    if report["coverage"]:
        c = report["coverage"]
        lines.append(f"coverage over {c['seeds']} seeds (HAC): " + ", ".join(f"{n} {k}/{c['seeds']}"
                                                                          for n, k in c["covered"].items()))
        lines.append(f"coverage over {c['seeds']} seeds (iid): " + ", ".join(f"{n} {k}/{c['seeds']}"
                                                                          for n, k in c["covered_iid"].items()))
        lines.append(f"fits to the noise (residual variance <= {ident.MISFIT_VARIANCE:g}): {c['fits_noise']}/"
                     f"{c['seeds']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", choices=("planar", "spatial"), default="planar")
    ap.add_argument("--duration", type=float, help="experiment duration [s] (default: the scenario's)")
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--offset", type=float, default=0.5, help="start offset, fraction of the truth (default 0.5)")
    ap.add_argument("--segment", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=0, help="coverage over N more noise seeds (analytic fits)")
    ap.add_argument("--jobs", type=int, default=1, help="processes for the coverage seeds (default 1)")
    ap.add_argument("--no-fd", action="store_true", help="skip the finite-difference fit")
    ap.add_argument("--verbose", action="store_true", help="progress lines on stderr")
    ap.add_argument("--json", type=Path, metavar="PATH", help="write the report as JSON")
    ap.add_argument("--held-out", action="store_true", help="also predict a held-out recording (another motion, "
                    "another noise seed) with the analytic fit's estimate")
    ap.add_argument("--held-out-from", type=Path, metavar="JSON", help="only the held-out prediction, with the "
                    "estimate and start of an earlier report of this benchmark (same --robot)")
    ap.add_argument("--payload", type=float, default=0.0, metavar="KG", help="the robot carries this EE payload "
                    "and the fit has 'payload' too (default 0: none)")
    ap.add_argument("--threads", type=int, metavar="N", help="each fit's threads (identify's threads; default: the "
                    "cores, shared among the --jobs of a coverage count)")
    args = ap.parse_args(argv)
    if args.threads is not None and args.threads < 1:
        ap.error(f"--threads must be at least 1 (got {args.threads})")
    if args.payload < 0.0:
        ap.error(f"--payload must be >= 0 kg (got {args.payload})")
    if args.jobs < 1:
        ap.error(f"--jobs must be at least 1 (got {args.jobs})")
    def write(report: dict[str, Any]) -> None:
        if args.json is not None:
            args.json.write_text(json.dumps(report, indent=2, default=str))

    if args.held_out_from is not None:
        earlier = json.loads(args.held_out_from.read_text())
        if earlier.get("robot") != args.robot:
            ap.error(f"--held-out-from: that report is of robot {earlier.get('robot')!r}, not {args.robot!r}")
        names = list(earlier["fits"]["analytic"]["estimate"])
        report = {"benchmark": "bench_identify", "robot": args.robot, "from": str(args.held_out_from),
                  "estimate": earlier["fits"]["analytic"]["estimate"],
                  "held_out": held_out(args.robot, names, earlier["fits"]["analytic"]["estimate"], earlier["start"],
                                       args.noise, args.duration, args.segment, args.payload),
                  "versions": bs.versions(), "machine": bs.machine(), "source": bs.source()}
        print(json.dumps(report["held_out"], indent=2))
        write(report)
        return 0
    report = run(args.robot, args.duration, args.noise, args.offset, args.seed, args.seeds, not args.no_fd,
                 args.segment, args.verbose, args.jobs, checkpoint=write, payload=args.payload, threads=args.threads)
    if args.held_out:
        names = list(report["fits"]["analytic"]["estimate"])
        report["held_out"] = held_out(args.robot, names, report["fits"]["analytic"]["estimate"], report["start"],
                                      args.noise, args.duration, args.segment, args.payload)
    print(format_table(report))
    write(report)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
