"""The native controller kernels against the Python controllers they are built from (the oracle).

References: the Python classes of ``controllers/`` called back from the same engine (``native_controller=False``)
— per kernel from random states (one controller call, to 1e-12) and over whole runs of every scenario (the
metrics to 1e-9) — and a Composite whose Python part runs through the callback while the rest is native.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import fbmm
import sims
from controllers import AVEE, Composite
from fbmm.controller import Command, Measurement

RNG = np.random.default_rng(13)

SHORT: dict[str, dict[str, Any]] = {
    "planar": {"duration": 1.9},
    "spatial": {"duration": 2.6},
    "ur5-wall": {"duration": 1.5},
    "panda-wall": {"duration": 1.5},
}


def pair(sc: sims.Scenario, **kw: Any) -> tuple[fbmm.Simulator, fbmm.Simulator]:
    """The scenario's closed loop with the native kernel and with the Python controller, both in the native engine."""
    def make(native: bool) -> fbmm.Simulator:
        return fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                              native_controller=native, meta=sc.meta(), **kw)

    a, b = make(True), make(False)
    assert a._engine.controller_kernel is not None and b._engine.controller_kernel is None
    return a, b


def close(x: np.ndarray, y: np.ndarray, tol: float) -> bool:
    """Equal to ``tol`` relative to the array's scale (entries that are rounding residues, such as the unactuated
    rows of a whole-model inverse at 1e-11 N of 4e3 N, are judged on that scale)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return x.shape == y.shape and bool(np.all(np.abs(x - y) <= tol * (1.0 + np.max(np.abs(y), initial=0.0))))


@pytest.mark.parametrize(("name", "vibration", "controller", "options"), [
    ("planar", "none", "smic", {}),
    ("planar", "avee", "smic", {}),
    ("planar", "avcb", "impedance", {}),
    ("planar", "avee", "smic", {"dynamics_model": "flexible"}),
    ("spatial", "avee", "smic", {}),  # whole-model inversion, slow feedback with the measured normal row
    ("spatial", "avcb", "impedance", {"task_feedback": "measured"}),
    ("ur5-wall", "avee", "smic", {}),
    # arm damping (the base damped through the arm's reaction) and the end-point correction
    ("planar", "arm", "smic", {}),
    ("planar", "arm", "smic", {"dynamics_model": "flexible"}),
    ("spatial", "arm", "smic", {"endpoint_correction": True}),  # high-pass, slow feedback, washout of the drive
    ("ur5-wall", "arm", "impedance", {}),
])
def test_kernel_command_matches_python_on_random_states(name: str, vibration: str, controller: str,
                                                        options: dict[str, Any]) -> None:
    """The first two controller calls from random states (in and out of contact, random times)."""
    sc = sims.load_scenario(name, vibration, controller, **options)
    native, python = pair(sc)
    robot = sc.robot
    q_eq = robot.static_equilibrium(sc.q0)
    for trial in range(6):
        q = pin.integrate(robot.model, q_eq, RNG.normal(0.0, 0.02, robot.nv))
        v = RNG.normal(0.0, 0.2, robot.nv)
        k = int(RNG.integers(0, int(sc.duration / sc.dt)))
        a, b = native.reset(q, v), python.reset(q, v)
        for st in (a, b):
            d = st.to_dict()
            d["k"] = k
            st.core.load_dict(d)
        for call in range(2):
            native.step(a, 1)
            python.step(b, 1)
            da, db = a.to_dict(), b.to_dict()
            tol = 1e-12 if call == 0 else 1e-10  # the second call starts from states one step apart by rounding
            assert close(da["tau_cmd"], db["tau_cmd"], tol), (trial, call, da["tau_cmd"] - db["tau_cmd"])
            assert close(da["active_cmd"], db["active_cmd"], tol), (trial, call)
        states_a = native.controller_state(a)
        states_b = python.controller_state(b)
        assert sorted(states_a) == sorted(states_b)
        for key in states_a:
            assert close(states_a[key], states_b[key], 1e-9), key


CASES = [(name, vib, ctrl) for name in ("planar", "spatial", "ur5-wall", "panda-wall")
         for vib in ("none", "avcb", "avee") for ctrl in ("smic", "impedance")]


#: Relative tolerance of the metrics: 1e-9, except those of the sticking friction force, which is the solution of
#: an ill-conditioned step (f = −G⁻¹ w / dt: a slip-velocity rounding of 1e-13 m/s is 1e-9 N for the 10 kg of
#: tangential inertia at dt = 1 ms), so it carries the trajectories' rounding amplified by ~1e4.
FRICTION_METRICS = {"peak_friction_force_N"}


@pytest.mark.slow
@pytest.mark.parametrize(("name", "vibration", "controller"), CASES)
def test_every_scenario_gives_the_python_metrics(name: str, vibration: str, controller: str) -> None:
    assert_same_run(sims.load_scenario(name, vibration, controller, **SHORT[name]), ("q", "v", "tau", "info.e"))


#: Arm damping on every robot that has it (and the end-point correction where the task feedback is slow).
ARM_CASES = [("planar", "smic", {}), ("planar", "impedance", {}), ("spatial", "smic", {"endpoint_correction": True}),
             ("ur5-wall", "smic", {}), ("panda-wall", "impedance", {})]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "controller", "options"), ARM_CASES)
def test_arm_damping_runs_give_the_python_metrics(name: str, controller: str, options: dict[str, Any]) -> None:
    """Whole runs with arm damping: the metrics and every logged signal (``rho_des``, ``x_ref``, ...)."""
    sc = sims.load_scenario(name, "arm", controller, **{**SHORT[name], **options})
    keys = assert_same_run(sc, ("q", "v", "tau"))
    assert "info.rho_des" in keys and ("info.x_ref" in keys) == bool(options.get("endpoint_correction"))


def assert_same_run(sc: sims.Scenario, arrays: tuple[str, ...]) -> list[str]:
    """The scenario's run with the native kernel and with the Python controller: the same metrics (1e-9) and
    ``arrays`` plus every ``info.`` signal (1e-8); returns the recorded keys."""
    native, python = pair(sc)
    ra = native.run(native.reset(sc.q0, sc.v0), sc.duration)
    rb = python.run(python.reset(sc.q0, sc.v0), sc.duration)
    assert ra.contact_normal_force.max() > 0
    ma, mb = ra.metrics(), rb.metrics()
    assert sorted(ma) == sorted(mb)

    def compare(x: Any, y: Any, key: str) -> None:
        if isinstance(x, dict):
            for k in x:
                compare(x[k], y[k], f"{key}.{k}")
        elif isinstance(x, list):
            for i, (u, w) in enumerate(zip(x, y, strict=True)):
                compare(u, w, f"{key}[{i}]")
        elif isinstance(x, float):
            tol = 1e-8 if key.split(".")[0] in FRICTION_METRICS else 1e-9
            assert y is not None and abs(x - y) <= tol * max(1.0, abs(x)), (key, x, y)
        else:
            assert x == y, key

    for key in ma:
        compare(ma[key], mb[key], key)
    assert sorted(ra.arrays) == sorted(rb.arrays)
    for key in [*arrays, *(k for k in rb.arrays if k.startswith("info."))]:
        assert close(ra.arrays[key], rb.arrays[key], 1e-8), key
    return sorted(rb.arrays)


class PythonAVEE(AVEE):
    """AVEE written again in Python (a subclass: not the built-in class, so it runs through the callback)."""


def test_composite_with_a_python_part_runs_the_rest_natively() -> None:
    sc = sims.load_scenario("planar", "avee", duration=1.9)
    smic, avee = sc.controller.parts
    mixed = Composite(smic, PythonAVEE(avee.normal, avee.trajectory, avee.gains, task_rows=avee.task_rows))
    sim = fbmm.Simulator(sc.robot, sc.surface, mixed, sc.sensors, sc.dt, sc.params["control_period"])
    native = sim._engine.controller_kernel
    assert native is not None and sim._engine._python_parts == [1]
    ref = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                         engine="reference")
    a = sim.run(sim.reset(sc.q0, sc.v0), sc.duration)
    b = ref.run(ref.reset(sc.q0, sc.v0), sc.duration)
    assert b.arrays["active.avee"].max() > 0
    for key in ("q", "v", "tau", "active.avee", "info.s", "info.y_e"):
        assert close(a.arrays[key], b.arrays[key], 1e-10), key
    assert sorted(sim.controller_state(sim.reset(sc.q0, sc.v0))) == ["SMIC[0].Z", "SMIC[0].s", "SMIC[0].s_int",
                                                                    "SMIC[0].z_dot"]


class Recorder:
    """A plain Python controller: no repr of its own."""

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.nv = robot.nv

    def __call__(self, t: float, measurement: Measurement) -> Command:
        return Command(tau=np.zeros(self.nv))


def test_metadata_names_every_part_and_its_gains() -> None:
    sc = sims.load_scenario("planar", "avee", duration=0.01)
    res = sims.run(sc)
    text = res.meta["controller"]
    assert "SMIC(" in text and "AVEE(K_eI=0.6, K_eD=7, K_eP=1)" in text and "K_m=400" in text
    assert "object at 0x" not in text
    res = fbmm.simulate(sc.robot, sc.q0, duration=0.01, controller=Recorder(2.5))
    assert res.meta["controller"] == "Recorder(gain=2.5)"
