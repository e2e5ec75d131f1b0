"""MuJoCo's ``mj_step`` on the same two robots, passive, beside fbmm's passive step.

The MuJoCo models come from the generated URDFs (``urdf/planar.urdf``, ``urdf/spatial.urdf``) through
MuJoCo's own URDF importer, after removing fbmm's ``<fbmm_*>`` tags and adding a
``<mujoco><compiler discardvisual="true" fusestatic="false" balanceinertia="false"/></mujoco>`` element
(``fusestatic="false"`` keeps the spatial base as its own body instead of merging it into the world;
``balanceinertia="false"`` keeps the inertias as written).

planar
    ``mujoco.MjModel.from_xml_string`` on the URDF (fixed base, the prismatic vehicle ``x`` and suspension
    ``y`` come from the URDF); the suspension is MuJoCo's joint spring: ``jnt_stiffness[y] = k``,
    ``dof_damping[y] = c``, ``qpos_spring[y] = 0`` (fbmm's rest position).
spatial
    the URDF importer cannot give the root link a free joint, so the same URDF text is parsed into an
    ``mujoco.MjSpec`` (``MjSpec.from_string``, the same importer), a free joint is added to ``base`` and each
    ``<fbmm_tyre>`` becomes a site at the tyre point on the base plus a world site ``ANCHOR_HEIGHT`` metres
    above it, joined by a spatial tendon with stiffness ``K2``, damping ``c_t`` and spring length equal to
    the anchor height (zero force at the tyre's unloaded height; bilateral, as fbmm's default tyre). The
    base hangs from the four long springs (in tension, so laterally a 100 m pendulum with a 20 s period:
    an anchor below would put the spring in compression and make the base laterally unstable); the force
    stays vertical to within ``lateral offset / ANCHOR_HEIGHT``. The tyre's ``K1·δ²`` term is omitted (at
    the static load it is 0.1 % of the force).

Both: integrator ``Euler`` (semi-implicit, as fbmm's), ``timestep = dt``, contacts and joint limits
disabled (``opt.disableflags``: fbmm has neither in a passive run), ``mjDSBL_EULERDAMP`` set so that
damping is explicit as in fbmm; the start state is fbmm's ``robot.q0`` at rest.

Checks of the MuJoCo model: total mass equal to Pinocchio's; joint-space mass matrix at ``q0`` equal to
``pinocchio.crba``; static equilibrium (arm joints held by stiff joint springs, run until settled): the
planar suspension deflection equals ``-m g / k`` within 1 % and the spatial mean tyre compression
``M g / (4 K2)`` within 1 %; and the largest difference of the passive trajectories of MuJoCo and fbmm
(spatial with ``K1 = 0``) over ``TRACK_S`` seconds.

Timing: µs per ``mj_step`` called from a Python loop and per step of ``mj_step(m, d, nstep)`` (MuJoCo's
own loop), best of ``--repeats`` over ``--steps`` steps (>= 10000), and fbmm's passive step measured in
the same process two ways: ``fbmm.simulate`` (a run that records every channel at every step, timed as in
``bench_step.py``: the difference of two run lengths, best of ``--repeats`` each), and ``Simulator.step(state,
n)`` (fbmm's own loop without a recorder, as ``mj_step(m, d, nstep)`` keeps no trajectory: the like-for-like
figure for MuJoCo's loop; the difference of the same two step counts), and their ratios. The two fbmm runs
are 1 s and ``1 s + steps·dt`` long, so the difference times as many steps as each ``mj_step`` measurement
(20 000 by default): with 1 s against 3 s, as before, a few milliseconds of difference carried the machine's
jitter (spatial ratios of 0.77–1.13 in five runs within a minute).

Usage::

    python benchmarks/bench_mujoco.py [--quick] [--json PATH] [--repeats N] [--steps N] [--dt DT]

JSON keys: ``benchmark, quick, dt, steps, repeats, model_notes, robots, versions, machine, source``;
``robots[name]`` has ``nq, nv, mj_nq, mj_nv, mj_step_us, mj_step_nstep_us, fbmm_passive_step_us,
fbmm_over_mj_step, fbmm_over_mj_step_nstep, fbmm_step_us, fbmm_step_over_mj_step_nstep`` (each also as
``..._cpu...``: process CPU time) and ``checks`` (``mass_equal, mass_matrix_max_rel_diff, static_rel_error,
static_within_1pc, track_max_abs_diff, ...``).
"""

from __future__ import annotations

import importlib
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

import fbmm
from fbmm.description import URDF_DIR, parse_force_tags, strip_force_tags

ROBOTS = ("planar", "spatial")
#: Height [m] of the world anchors of the spatial tyre tendons above the tyre points.
ANCHOR_HEIGHT = 100.0
#: Length [s] of the trajectory comparison with fbmm.
TRACK_S = 0.5
COMPILER = '<mujoco><compiler discardvisual="true" fusestatic="false" balanceinertia="false"/></mujoco>'
DISABLE = (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
           | mujoco.mjtDisableBit.mjDSBL_EULERDAMP)

MODEL_NOTES = {
    "import": "MuJoCo URDF importer on urdf/<robot>.urdf with <fbmm_*> tags removed and " + COMPILER,
    "planar": "MjModel.from_xml_string; fixed base; suspension = jnt_stiffness[y] = k, dof_damping[y] = c, "
              "qpos_spring[y] = 0",
    "spatial": f"MjSpec.from_string (same importer) + free joint on base; each tyre = site on base + world site "
               f"{ANCHOR_HEIGHT:g} m above, spatial tendon stiffness K2, damping c_t, springlength = anchor "
               "height; K1 omitted",
    "options": "integrator Euler, timestep dt, disableflags CONTACT | LIMIT | EULERDAMP, gravity -9.81 z",
}


def bench_step() -> ModuleType:
    """The sibling ``bench_step`` module (its passive-step measurement is reused)."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    return importlib.import_module("bench_step")


def importable_urdf(urdf: str) -> str:
    """``urdf`` without fbmm's tags, with the MuJoCo compiler element."""
    root = ET.fromstring(strip_force_tags(urdf).encode())
    root.insert(0, ET.fromstring(COMPILER))
    return ET.tostring(root, encoding="unicode")


def _options(model: mujoco.MjModel, dt: float) -> None:
    model.opt.timestep = dt
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    model.opt.disableflags |= int(DISABLE)
    model.jnt_limited[:] = 0


def build_planar(urdf: str, dt: float, hold: dict[str, float] | None = None) -> mujoco.MjModel:
    """The planar model; ``hold``: joint name -> angle held by a stiff spring (equilibrium check)."""
    (tag,) = [t for t in parse_force_tags(urdf) if t.kind == "suspension"]
    model = mujoco.MjModel.from_xml_string(importable_urdf(urdf))
    j = model.joint(tag.get("joint")).id
    model.jnt_stiffness[j] = float(tag.get("k"))
    model.dof_damping[model.jnt_dofadr[j]] = float(tag.get("c"))
    model.qpos_spring[model.jnt_qposadr[j]] = 0.0
    for name, angle in (hold or {}).items():
        jh = model.joint(name).id
        model.jnt_stiffness[jh] = 2000.0
        model.dof_damping[model.jnt_dofadr[jh]] = 20.0
        model.qpos_spring[model.jnt_qposadr[jh]] = angle
    _options(model, dt)
    return model


def build_spatial(urdf: str, dt: float, hold: dict[str, float] | None = None) -> mujoco.MjModel:
    """The spatial model (free base, four tyre tendons); ``hold`` as in :func:`build_planar`."""
    spec = mujoco.MjSpec.from_string(importable_urdf(urdf))
    base = None
    for tag in parse_force_tags(urdf):
        if tag.kind != "tyre":
            continue
        link = spec.body(tag.get("link"))
        if base is None:
            base = link
            base.add_freejoint()
        point = [float(tag.get(a)) for a in "xyz"]
        name = tag.get("name")
        link.add_site(name=name, pos=point)
        # The base starts at the world origin with identity orientation: the point's world position is `point`,
        # and the tyre is unloaded at world height z (the tag's z, fbmm's z0).
        spec.worldbody.add_site(name=f"{name}_anchor", pos=[point[0], point[1], float(tag.get("z")) + ANCHOR_HEIGHT])
        tendon = spec.add_tendon(name=f"{name}_spring")
        tendon.stiffness = [float(tag.get("K2")), 0.0, 0.0]
        tendon.damping = [float(tag.get("c")), 0.0, 0.0]
        tendon.springlength = [ANCHOR_HEIGHT, ANCHOR_HEIGHT]
        tendon.wrap_site(name)
        tendon.wrap_site(f"{name}_anchor")
    for name, angle in (hold or {}).items():
        joint = spec.joint(name)
        joint.stiffness = [5000.0, 0.0, 0.0]
        joint.damping = [100.0, 0.0, 0.0]
        joint.springref = angle
    model = spec.compile()
    _options(model, dt)
    return model


BUILDERS = {"planar": build_planar, "spatial": build_spatial}


def qpos_from_pinocchio(model: mujoco.MjModel, robot: fbmm.Robot, q: np.ndarray) -> np.ndarray:
    """MuJoCo ``qpos`` of Pinocchio configuration ``q`` (free flyer: xyz + quaternion w first)."""
    qpos = model.qpos0.copy()
    pm = robot.model
    for jid in range(1, pm.njoints):
        j = pm.joints[jid]
        qs = q[j.idx_q:j.idx_q + j.nq]
        if robot.root == "free_flyer" and jid == 1:
            free = [i for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_FREE][0]
            a = model.jnt_qposadr[free]
            qpos[a:a + 3] = qs[:3]
            qpos[a + 3:a + 7] = [qs[6], qs[3], qs[4], qs[5]]
        else:
            a = model.jnt_qposadr[model.joint(pm.names[jid]).id]
            qpos[a:a + j.nq] = qs
    return qpos


def q_from_mujoco(model: mujoco.MjModel, robot: fbmm.Robot, qpos: np.ndarray) -> np.ndarray:
    """Inverse of :func:`qpos_from_pinocchio`."""
    pm = robot.model
    q = np.zeros(pm.nq)
    for jid in range(1, pm.njoints):
        j = pm.joints[jid]
        if robot.root == "free_flyer" and jid == 1:
            free = [i for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_FREE][0]
            a = model.jnt_qposadr[free]
            w, x, y, z = qpos[a + 3:a + 7]
            q[:7] = [*qpos[a:a + 3], x, y, z, w]
        else:
            a = model.jnt_qposadr[model.joint(pm.names[jid]).id]
            q[j.idx_q:j.idx_q + j.nq] = qpos[a:a + j.nq]
    return q


def reset(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray) -> None:
    """Start state: ``qpos`` at rest."""
    mujoco.mj_resetData(model, data)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)


def time_mj_step(model: mujoco.MjModel, qpos: np.ndarray, steps: int, repeats: int) -> dict[str, float]:
    """Best time per step [µs], wall and CPU: ``mj_step`` from a Python loop, and ``mj_step(..., nstep)``."""
    data = mujoco.MjData(model)
    step = mujoco.mj_step
    best = {"python_loop": [np.inf, np.inf], "nstep": [np.inf, np.inf]}
    reset(model, data, qpos)
    step(model, data, 100)  # warm-up
    for _ in range(repeats):
        for kind in best:
            reset(model, data, qpos)
            c0, t0 = time.process_time(), time.perf_counter()
            if kind == "nstep":
                step(model, data, steps)
            else:
                for _ in range(steps):
                    step(model, data)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            best[kind] = [min(best[kind][0], wall / steps), min(best[kind][1], cpu / steps)]
            if not np.all(np.isfinite(data.qpos)):
                raise RuntimeError("MuJoCo passive run became non-finite")
    return {"mj_step_us": best["python_loop"][0] * 1e6, "mj_step_cpu_us": best["python_loop"][1] * 1e6,
            "mj_step_nstep_us": best["nstep"][0] * 1e6, "mj_step_nstep_cpu_us": best["nstep"][1] * 1e6}


def full_mass_matrix(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """MuJoCo's joint-space inertia at ``qpos``."""
    data = mujoco.MjData(model)
    reset(model, data, qpos)
    out = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, out)
    return out


def settle(model: mujoco.MjModel, qpos: np.ndarray, seconds: float) -> mujoco.MjData:
    """Data after ``seconds`` of passive simulation from ``qpos``."""
    data = mujoco.MjData(model)
    reset(model, data, qpos)
    mujoco.mj_step(model, data, int(round(seconds / model.opt.timestep)))
    return data


def checks(name: str, urdf: str, robot: fbmm.Robot, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
    """Sanity checks of the MuJoCo model against Pinocchio / fbmm."""
    pm = robot.model
    qpos0 = qpos_from_pinocchio(model, robot, robot.q0)
    mass_mj, mass_pin = float(np.sum(model.body_mass)), robot.total_mass
    m_mj = full_mass_matrix(model, qpos0)
    m_pin = pin.crba(pm, pm.createData(), robot.q0)
    m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
    # MuJoCo's dofs are in its joint order; map Pinocchio's v order onto it.
    perm = np.zeros(pm.nv, dtype=int)
    for jid in range(1, pm.njoints):
        j = pm.joints[jid]
        mj_j = ([i for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_FREE][0]
                if robot.root == "free_flyer" and jid == 1 else model.joint(pm.names[jid]).id)
        perm[j.idx_v:j.idx_v + j.nv] = np.arange(model.jnt_dofadr[mj_j], model.jnt_dofadr[mj_j] + j.nv)
    m_mj = m_mj[np.ix_(perm, perm)]
    out: dict[str, Any] = {
        "mass_mujoco_kg": mass_mj, "mass_pinocchio_kg": mass_pin, "mass_equal": abs(mass_mj - mass_pin) < 1e-9,
        "mass_matrix_max_rel_diff": float(np.max(np.abs(m_mj - m_pin)) / np.max(np.abs(m_pin))),
    }
    g = 9.81
    arm = {pm.names[jid]: float(robot.q0[pm.joints[jid].idx_q]) for jid in range(1, pm.njoints)
           if pm.joints[jid].idx_v in robot.arm}
    held = BUILDERS[name](urdf, dt, hold=arm)
    data = settle(held, qpos0, 30.0)
    if name == "planar":
        (el,) = [e for e in robot.force_elements if hasattr(e, "joint")]
        jid = pm.getJointId(el.joint)
        carried = sum(pm.inertias[i].mass for i in range(jid, pm.njoints) if i == jid or _below(pm, i, jid))
        expected = -carried * g / el.k
        got = float(data.qpos[held.jnt_qposadr[held.joint(el.joint).id]])
        out.update({"static_deflection_m": got, "expected_minus_mg_over_k_m": expected,
                    "static_rel_error": abs(got - expected) / abs(expected)})
    else:
        tyres = [e for e in robot.force_elements if hasattr(e, "K2")]
        z = [float(data.site_xpos[held.site(t.name).id][2]) for t in tyres]
        compression = float(np.mean([t.z0 - zi for t, zi in zip(tyres, z, strict=True)]))
        expected = mass_pin * g / (4 * tyres[0].K2)
        out.update({"mean_tyre_compression_m": compression, "expected_Mg_over_4K2_m": expected,
                    "static_rel_error": abs(compression - expected) / expected})
    out["static_within_1pc"] = out["static_rel_error"] < 0.01
    out.update(track(name, robot, model, dt))
    return out


def _below(model: pin.Model, jid: int, ancestor: int) -> bool:
    while jid > 0:
        jid = model.parents[jid]
        if jid == ancestor:
            return True
    return False


def track(name: str, robot: fbmm.Robot, model: mujoco.MjModel, dt: float) -> dict[str, Any]:
    """Largest difference of the passive trajectories (fbmm with ``K1 = 0``) over :data:`TRACK_S`."""
    ref = fbmm.load_robot(name, K1=0.0) if name == "spatial" else robot
    result = fbmm.simulate(ref, duration=TRACK_S, dt=dt)
    data = mujoco.MjData(model)
    reset(model, data, qpos_from_pinocchio(model, robot, robot.q0))
    worst = 0.0
    q_fbmm = np.asarray(result.q)
    for k in range(1, len(q_fbmm)):
        mujoco.mj_step(model, data)
        diff = pin.difference(ref.model, q_fbmm[k], q_from_mujoco(model, robot, data.qpos))
        worst = max(worst, float(np.max(np.abs(diff))))
    travel = float(np.max(np.abs(pin.difference(ref.model, q_fbmm[0], q_fbmm[-1]))))
    return {"track_s": TRACK_S, "track_max_abs_diff": worst, "track_max_travel": travel}


def run(quick: bool = False, repeats: int | None = None, steps: int | None = None,
        dt: float = 1e-3) -> dict[str, Any]:
    """Measure both robots; returns the JSON-ready report."""
    repeats = repeats or (1 if quick else 5)
    steps = steps or (1000 if quick else 20000)
    passive_durations = (0.05, 0.15) if quick else (1.0, 1.0 + steps * dt)  # as many steps as mj_step is timed
    bs = bench_step()
    robots: dict[str, Any] = {}
    for name in ROBOTS:
        urdf = (URDF_DIR / f"{name}.urdf").read_text()
        robot = fbmm.load_robot(name)
        model = BUILDERS[name](urdf, dt)
        qpos0 = qpos_from_pinocchio(model, robot, robot.q0)
        mj = time_mj_step(model, qpos0, steps, repeats)
        passive = bs.passive_step(robot, passive_durations, dt, repeats)
        stepped = bs.unrecorded_step(robot, tuple(int(round(d / dt)) for d in passive_durations), dt, repeats)
        robots[name] = {
            "nq": robot.nq, "nv": robot.nv, "mj_nq": int(model.nq), "mj_nv": int(model.nv), **mj,
            "fbmm_passive_step_us": passive["step_us"], "fbmm_passive_step_cpu_us": passive["step_cpu_us"],
            "fbmm_over_mj_step": passive["step_us"] / mj["mj_step_us"],
            "fbmm_over_mj_step_cpu": passive["step_cpu_us"] / mj["mj_step_cpu_us"],
            "fbmm_over_mj_step_nstep": passive["step_us"] / mj["mj_step_nstep_us"],
            "fbmm_over_mj_step_nstep_cpu": passive["step_cpu_us"] / mj["mj_step_nstep_cpu_us"],
            "fbmm_step_us": stepped["step_us"], "fbmm_step_cpu_us": stepped["step_cpu_us"],
            "fbmm_step_over_mj_step_nstep": stepped["step_us"] / mj["mj_step_nstep_us"],
            "fbmm_step_over_mj_step_nstep_cpu": stepped["step_cpu_us"] / mj["mj_step_nstep_cpu_us"],
            "fbmm_passive_runs_s": passive["runs_s"], "fbmm_passive_durations_s": list(passive_durations),
            "checks": checks(name, urdf, robot, model, dt),
        }
    return {"benchmark": "bench_mujoco", "quick": quick, "dt": dt, "steps": steps, "repeats": repeats,
            "model_notes": MODEL_NOTES, "robots": robots, "versions": bs.versions(), "machine": bs.machine(),
            "source": bs.source()}


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (wall time, CPU time in brackets)."""
    lines = [f"passive step, dt = {report['dt']:g} s: MuJoCo mj_step (best of {report['repeats']} x "
             f"{report['steps']} steps) vs fbmm (difference of two step counts); wall time [CPU time]",
             f"{'robot':<9}{'nv':>3}{'mj_step':>16}{'nstep':>16}{'fbmm run':>16}{'fbmm step':>16}{'run/mj':>14}"
             f"{'run/nstep':>14}{'step/nstep':>14}",
             f"{'':<9}{'':>3}{'[µs]':>16}{'[µs]':>16}{'[µs]':>16}{'[µs]':>16}"]
    for name, r in report["robots"].items():
        lines.append(f"{name:<9}{r['nv']:>3}{r['mj_step_us']:>8.2f} [{r['mj_step_cpu_us']:>5.2f}]"
                     f"{r['mj_step_nstep_us']:>8.2f} [{r['mj_step_nstep_cpu_us']:>5.2f}]"
                     f"{r['fbmm_passive_step_us']:>8.2f} [{r['fbmm_passive_step_cpu_us']:>5.2f}]"
                     f"{r['fbmm_step_us']:>8.2f} [{r['fbmm_step_cpu_us']:>5.2f}]"
                     f"{r['fbmm_over_mj_step']:>7.2f} [{r['fbmm_over_mj_step_cpu']:>4.2f}]"
                     f"{r['fbmm_over_mj_step_nstep']:>7.2f} [{r['fbmm_over_mj_step_nstep_cpu']:>4.2f}]"
                     f"{r['fbmm_step_over_mj_step_nstep']:>7.2f} [{r['fbmm_step_over_mj_step_nstep_cpu']:>4.2f}]")
    lines.append(f"{'checks':<12}{'mass MuJoCo/Pin [kg]':>22}{'M(q0) rel diff':>16}{'static':>12}{'expected':>12}"
                 f"{'rel err':>10}{'track max':>11}")
    for name, r in report["robots"].items():
        c = r["checks"]
        got = c.get("static_deflection_m", c.get("mean_tyre_compression_m"))
        exp = c.get("expected_minus_mg_over_k_m", c.get("expected_Mg_over_4K2_m"))
        lines.append(f"{name:<12}{c['mass_mujoco_kg']:>12.3f} / {c['mass_pinocchio_kg']:<7.3f}"
                     f"{c['mass_matrix_max_rel_diff']:>16.1e}{got:>12.5f}{exp:>12.5f}"
                     f"{100 * c['static_rel_error']:>9.3f}%{c['track_max_abs_diff']:>11.1e}")
    lines.append("mj_step: called from a Python loop; nstep: mj_step(m, d, nstep) (MuJoCo's loop, no trajectory "
                 "kept); fbmm run: fbmm.simulate, every channel recorded at every step; fbmm step: "
                 "Simulator.step(state, n), fbmm's own loop with no recorder (the like-for-like of nstep)")
    lines.append("static: planar "
                 "suspension deflection vs -m g / k, spatial mean tyre compression vs M g / (4 K2) [m]; track: max "
                 f"|q_MuJoCo - q_fbmm| over {TRACK_S:g} s of the passive run")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    bs = bench_step()
    ap = bs.parser(__doc__, "tiny sizes (a smoke test, not a measurement)", "best of N (default 5, quick 1)")
    ap.add_argument("--steps", type=int, default=None, help="mj_step calls per timing (default 20000)")
    ap.add_argument("--dt", type=float, default=1e-3, help="time step [s] (default 1e-3)")
    args = bs.parse(ap, argv, "repeats", "steps")
    report = run(quick=args.quick, repeats=args.repeats, steps=args.steps, dt=args.dt)
    return bs.publish(report, format_table, args.json)

if __name__ == "__main__":
    sys.exit(main())
