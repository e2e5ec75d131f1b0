"""Step time against arm size: a flexible base carrying an N-link arm, N = 2…30.

The robot is generated here as URDF text (:func:`chain_urdf`): a vehicle on a prismatic ``x`` joint, the
base on a vertical prismatic suspension joint ``y`` with an ``<fbmm_suspension>`` tag (k = 2000 N/m,
c = 100 N·s/m, the planar robot's), then N revolute links hanging down (0.2 m, 0.5 kg rods, joint axes
alternating y and x so the chain is spatial) and an ``ee`` frame at the tip; ``fbmm.Robot`` is built from the
text. Start: every arm joint at ±0.1 rad (alternating), the suspension unstretched, at rest.

passive
    ``fbmm.simulate`` with no controller and no surface.
closed loop
    the same with :class:`JointPD` (through fbmm's ``Controller`` protocol): joint-space PD about the start
    pose with gains shaped by the start inertia, plus gravity compensation
    (``pinocchio.computeGeneralizedGravity``), on the actuated coordinates (vehicle and arm); SMIC needs an
    end-effector task and a surface, which this family does not have.
floor
    the passive kernel floor of ``bench_step.py`` (forwardKinematics(q, v), updateFramePlacements,
    computeJointJacobians, aba) and the closed-loop floor (adds the time variation of the Jacobians, crba and
    nonLinearEffects), on the same model.

Each step time is the difference of two run lengths (best of ``--repeats`` passes, each pass sweeping every
N once, so that a burst of load hits neighbouring N of one pass, not every repeat of one N), as in
``bench_step.py``, in
wall time and in process CPU time (``..._cpu_us``: robust to the waits of a shared machine). Each series is
fitted with ``cost = a + b·N`` (``numpy.polyfit``); the report gives a, b, R², the RMS and the largest
relative residual, and a second fit ``a + b·N + c·N²``: its ``c``, its RMS residual and
``(quadratic − linear) / linear`` at the largest N, so that "linear in N" can be judged.

Usage::

    python benchmarks/bench_scaling.py [--quick] [--json PATH] [--repeats N] [--dt DT] [--n-max N]

JSON keys: ``benchmark, quick, dt, repeats, durations_s, link, suspension, controller, floor_calls,
passive_floor_calls, sizes, series, closed_loop_status, fits, versions, machine, source``; ``series[name]``
lists µs per step for each N in ``sizes`` (names: ``passive_us``, ``closed_loop_us``, ``passive_floor_us``,
``floor_us`` and their ``..._cpu_us`` twins); ``fits[name]`` has ``a_us, b_us_per_link, r_squared,
rms_residual_us, max_rel_residual, quad_c_us_per_link2, quad_rms_residual_us, quad_minus_linear_at_n_max``.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin

import fbmm
from fbmm.controller import Command, Measurement

LINK = {"length_m": 0.2, "mass_kg": 0.5, "radius_m": 0.02}
SUSPENSION = {"k": 2000.0, "c": 100.0}
#: PD gains about the start pose: natural frequency [rad/s] and damping ratio (gains shaped by the inertia).
PD_OMEGA, PD_ZETA = 10.0, 0.7


def bench_step() -> ModuleType:
    """The sibling ``bench_step`` module (its timing helpers are reused)."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    return importlib.import_module("bench_step")


def chain_urdf(n: int, length: float = LINK["length_m"], mass: float = LINK["mass_kg"],
               radius: float = LINK["radius_m"]) -> str:
    """URDF text of the flexible base with an ``n``-link arm."""
    i_rod = mass * length**2 / 12.0
    i_axial = mass * radius**2 / 2.0
    parts = [
        f'<robot name="chain{n}">',
        f'  <fbmm_suspension joint="y" k="{SUSPENSION["k"]}" c="{SUSPENSION["c"]}"/>',
        '  <link name="world"/>',
        '  <link name="vehicle"><inertial><mass value="5.0"/>'
        '<inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial></link>',
        '  <link name="base"><inertial><mass value="2.5"/>'
        '<inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial></link>',
        '  <joint name="x" type="prismatic"><parent link="world"/><child link="vehicle"/><axis xyz="1 0 0"/>'
        '<limit effort="1000" lower="-100" upper="100" velocity="10"/></joint>',
        '  <joint name="y" type="prismatic"><parent link="vehicle"/><child link="base"/><axis xyz="0 0 1"/>'
        '<limit effort="0" lower="-1" upper="1" velocity="10"/></joint>',
    ]
    parent = "base"
    for i in range(1, n + 1):
        axis = "0 1 0" if i % 2 else "1 0 0"
        origin = "0 0 0" if i == 1 else f"0 0 {-length:g}"
        parts += [
            f'  <link name="link{i}"><inertial><origin xyz="0 0 {-length / 2:g}"/><mass value="{mass:g}"/>'
            f'<inertia ixx="{i_rod:g}" ixy="0" ixz="0" iyy="{i_rod:g}" iyz="0" izz="{i_axial:g}"/></inertial></link>',
            f'  <joint name="theta{i}" type="revolute"><parent link="{parent}"/><child link="link{i}"/>'
            f'<origin xyz="{origin}"/><axis xyz="{axis}"/>'
            '<limit effort="100" lower="-6.2832" upper="6.2832" velocity="10"/></joint>',
        ]
        parent = f"link{i}"
    parts += [
        '  <link name="ee"/>',
        f'  <joint name="ee_joint" type="fixed"><parent link="{parent}"/><child link="ee"/>'
        f'<origin xyz="0 0 {-length:g}"/></joint>',
        "</robot>",
    ]
    return "\n".join(parts)


def chain_robot(n: int) -> fbmm.Robot:
    """``fbmm.Robot`` of :func:`chain_urdf`, with the start pose as ``q0``."""
    robot = fbmm.Robot(f"chain{n}", chain_urdf(n))
    q0 = robot.q0.copy()
    for k, iv in enumerate(robot.arm):
        q0[iv] = 0.1 if k % 2 == 0 else -0.1
    robot.q0 = q0
    return robot


class JointPD:
    """Joint-space PD about the start pose plus gravity compensation, on the actuated coordinates.

    Gains shaped by the joint-space inertia at the start, ``K_p = ω² M_aa``, ``K_d = 2 ζ ω M_aa`` (``M_aa``
    the actuated block; :data:`PD_OMEGA`, :data:`PD_ZETA`), so every mode of the held arm has about the same
    frequency (scalar gains would make the light distal links of a long chain stiff for explicit steps).
    """

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        """Take the start pose as the set point; compute the gains."""
        self.model = robot.model
        self.data = robot.model.createData()
        self.q_ref = measurement.q.copy()
        self.act = np.asarray(robot.actuated)
        mass = pin.crba(self.model, self.data, self.q_ref)
        mass = np.triu(mass) + np.triu(mass, 1).T
        m_aa = mass[np.ix_(self.act, self.act)]
        self.kp = PD_OMEGA**2 * m_aa
        self.kd = 2.0 * PD_ZETA * PD_OMEGA * m_aa
        self.tau = np.zeros(self.model.nv)

    def __call__(self, t: float, measurement: Measurement) -> Command:
        """``τ_a = g_a(q) + K_p (q_ref − q)_a − K_d v_a`` (fixed base: ``q`` and ``v`` have the same size)."""
        q, v = measurement.q, measurement.v
        gravity = pin.computeGeneralizedGravity(self.model, self.data, q)
        act = self.act
        tau = np.zeros(self.model.nv)
        tau[act] = gravity[act] + self.kp @ (self.q_ref[act] - q[act]) - self.kd @ v[act]
        return Command(tau=tau)

    def __repr__(self) -> str:
        return f"JointPD(omega={PD_OMEGA:g}, zeta={PD_ZETA:g})"


def fit(sizes: Sequence[int], cost_us: Sequence[float]) -> dict[str, float]:
    """Linear fit ``a + b·N`` with its residuals, and how far a quadratic fit departs from it."""
    n = np.asarray(sizes, dtype=float)
    y = np.asarray(cost_us, dtype=float)
    b, a = np.polyfit(n, y, 1)
    res = y - (a + b * n)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    out = {"a_us": float(a), "b_us_per_link": float(b),
           "r_squared": 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else 1.0,
           "rms_residual_us": float(np.sqrt(np.mean(res**2))),
           "max_rel_residual": float(np.max(np.abs(res) / np.abs(y)))}
    if len(n) >= 3:
        quad = np.polyfit(n, y, 2)
        line_at_max = a + b * n.max()
        out["quad_c_us_per_link2"] = float(quad[0])
        out["quad_rms_residual_us"] = float(np.sqrt(np.mean((y - np.polyval(quad, n)) ** 2)))
        out["quad_minus_linear_at_n_max"] = float((np.polyval(quad, n.max()) - line_at_max) / line_at_max)
    return out


def run(quick: bool = False, repeats: int | None = None, dt: float = 1e-3, n_max: int = 30) -> dict[str, Any]:
    """Measure every arm size; returns the JSON-ready report."""
    bs = bench_step()
    sizes = [2, 3, 5] if quick else list(range(2, n_max + 1))
    durations = (0.02, 0.05) if quick else (0.5, 1.5)
    repeats = repeats or (1 if quick else 5)
    iterations = 200 if quick else 5000
    steps = [int(round(d / dt)) for d in durations]
    series: dict[str, list[float]] = {k: [] for k in (
        "passive_us", "closed_loop_us", "passive_floor_us", "floor_us",
        "passive_cpu_us", "closed_loop_cpu_us", "passive_floor_cpu_us", "floor_cpu_us")}
    robots = {n: chain_robot(n) for n in sizes}
    inf = [float("inf"), float("inf")]
    # best[n][kind] = [wall, cpu] minimum over the passes, per run length (kind: passive/closed x short/long) or
    # per floor iteration. The passes sweep every N once each, so a burst of load on the shared machine hits one
    # pass of a few neighbouring N rather than every repeat of the same N.
    best: dict[int, dict[str, list[float]]] = {n: {} for n in sizes}
    status: dict[int, str] = {}
    for _ in range(repeats):
        for n in sizes:
            robot, b = robots[n], best[n]
            controller = JointPD()
            cases = {"passive": lambda d, r=robot: fbmm.simulate(r, duration=d, dt=dt),
                     "closed": lambda d, r=robot, c=controller: fbmm.simulate(r, duration=d, dt=dt, controller=c)}
            for kind, sim in cases.items():
                sim(10 * dt)  # warm-up
                for i, d in enumerate(durations):
                    wall, cpu, result = bs.best_time(lambda d=d, sim=sim: sim(d), 1)
                    key = f"{kind}{i}"
                    b[key] = [min(b.get(key, inf)[0], wall), min(b.get(key, inf)[1], cpu)]
                    if kind == "closed":
                        status[n] = result.meta["status"]
            for kind, passive in (("floor", False), ("passive_floor", True)):
                f = bs.kernel_floor(robot, iterations, 1, passive=passive)
                b[kind] = [min(b.get(kind, inf)[0], f["us"]), min(b.get(kind, inf)[1], f["cpu_us"])]
    for n in sizes:
        b = best[n]
        for kind, label in (("passive", "passive"), ("closed", "closed_loop")):
            step = bs.per_step([tuple(b[f"{kind}0"]), tuple(b[f"{kind}1"])], steps, dt)
            series[f"{label}_us"].append(step["step_us"])
            series[f"{label}_cpu_us"].append(step["step_cpu_us"])
        for kind in ("floor", "passive_floor"):
            series[f"{kind}_us"].append(b[kind][0])
            series[f"{kind}_cpu_us"].append(b[kind][1])
    return {
        "benchmark": "bench_scaling", "quick": quick, "dt": dt, "repeats": repeats, "durations_s": list(durations),
        "link": LINK, "suspension": SUSPENSION,
        "controller": f"JointPD: joint-space PD about the start pose + gravity compensation, K_p = {PD_OMEGA:g}² M_aa, "
                      f"K_d = 2·{PD_ZETA:g}·{PD_OMEGA:g}·M_aa (M_aa: actuated block of M at the start)",
        "floor_calls": bs.FLOOR_CALLS, "passive_floor_calls": bs.PASSIVE_FLOOR_CALLS,
        "sizes": sizes, "series": series, "closed_loop_status": [status[n] for n in sizes],
        "fits": {name: fit(sizes, values) for name, values in series.items()},
        "versions": bs.versions(), "machine": bs.machine(), "source": bs.source(),
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (CPU time; the fits of both wall and CPU time)."""
    s = report["series"]
    d = report["durations_s"]
    lines = [f"step time [µs, process CPU time] vs arm links N, dt = {report['dt']:g} s (runs {d[0]:g}/{d[1]:g} s, "
             f"best of {report['repeats']}); closed loop = joint PD + gravity compensation",
             f"{'N':>4}{'nv':>5}{'passive':>10}{'closed':>10}{'p.floor':>10}{'floor':>10}"]
    for k, n in enumerate(report["sizes"]):
        lines.append(f"{n:>4}{n + 2:>5}{s['passive_cpu_us'][k]:>10.1f}{s['closed_loop_cpu_us'][k]:>10.1f}"
                     f"{s['passive_floor_cpu_us'][k]:>10.2f}{s['floor_cpu_us'][k]:>10.2f}")
    lines.append(f"{'fit a + b·N':<20}{'a [µs]':>9}{'b [µs/N]':>10}{'R²':>8}{'rms res':>9}{'max rel':>9}"
                 f"{'c [µs/N²]':>11}{'quad rms':>10}{'quad-lin':>10}")
    for name, f in report["fits"].items():
        lines.append(f"{name:<20}{f['a_us']:>9.2f}{f['b_us_per_link']:>10.3f}{f['r_squared']:>8.4f}"
                     f"{f['rms_residual_us']:>9.2f}{f['max_rel_residual']:>9.3f}"
                     f"{f.get('quad_c_us_per_link2', float('nan')):>11.4f}"
                     f"{f.get('quad_rms_residual_us', float('nan')):>10.2f}"
                     f"{f.get('quad_minus_linear_at_n_max', float('nan')):>10.3f}")
    lines.append("quad-lin: (quadratic fit - linear fit) / linear fit at the largest N")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    bs = bench_step()
    ap = bs.parser(__doc__, "tiny sizes (a smoke test, not a measurement)", "best of N passes (default 5, quick 1)")
    ap.add_argument("--dt", type=float, default=1e-3, help="integration step [s] (default 1e-3)")
    ap.add_argument("--n-max", type=int, default=30, help="largest arm (default 30)")
    args = bs.parse(ap, argv, "repeats")
    if args.n_max < 4:
        ap.error("--n-max must be >= 4")
    report = run(quick=args.quick, repeats=args.repeats, dt=args.dt, n_max=args.n_max)
    return bs.publish(report, format_table, args.json)

if __name__ == "__main__":
    sys.exit(main())
