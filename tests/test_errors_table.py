"""Every row of docs/errors.md is executed: it must raise the named exception with the quoted text."""

import io
import json
import re
import shlex
import zipfile
from pathlib import Path

import numpy as np
import pytest

import fbmm
import sims
from controllers import AVEE, SMIC, Composite, Impedance, SMICGains, VibrationGains
from fbmm.trajectory import MinimumJerk
from sims.cli import main

TABLE = Path(__file__).resolve().parent.parent / "docs" / "errors.md"
ROW = re.compile(r"^\| (\d+) \| (.+?) \| `(.+)` \| (\w+) \| `(.+)` \|$")


class CliError(Exception):
    """The fbmm command exited with code 2."""


def _rows():
    rows = [ROW.match(line) for line in TABLE.read_text().splitlines()]
    return [m.groups() for m in rows if m]


def test_table_has_at_least_30_rows():
    assert len(_rows()) >= 30


class _NaNController:
    def reset(self, robot, measurement):
        self.nv = robot.nv

    def __call__(self, t, measurement):
        tau = np.zeros(self.nv)
        if t > 0.004:
            tau[2] = np.nan
        return fbmm.Command(tau=tau)


class _HugeController:
    """Commands torques whose products overflow: the step must report divergence, not warn."""

    def reset(self, robot, measurement):
        self.nv = robot.nv

    def __call__(self, t, measurement):
        tau = np.full(self.nv, 1e300)
        return fbmm.Command(tau=tau * tau if t > 0.004 else np.zeros(self.nv))


class _Returns:
    """A controller returning a fixed object (a list, a Command of the wrong size, ...)."""

    def __init__(self, value):
        self.value = value

    def reset(self, robot, measurement):
        pass

    def __call__(self, t, measurement):
        return self.value


def _planar_result(path: str, mesh: str | None = None, drop: tuple[str, ...] = ()) -> Path:
    """A short planar run saved at ``path``, its vehicle given a visual ``mesh``, the series ``drop`` left out."""
    saved = fbmm.simulate(fbmm.load_robot("planar"), duration=0.01).save(path)
    meta_path = saved.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    if mesh is not None:
        meta["urdf"] = meta["urdf"].replace(
            '<link name="vehicle">', f'<link name="vehicle"><visual><geometry><mesh filename="{mesh}"/></geometry>'
            '</visual>', 1)
    meta_path.write_text(json.dumps(meta))
    with np.load(saved) as npz:
        arrays = {k: npz[k] for k in npz.files if k not in drop}
    np.savez(saved, **arrays)
    return saved


def _forged_npz(path: str, **claims: tuple[int, ...]) -> Path:
    """A result at ``path`` with a time series and members whose .npy headers claim the shapes ``claims``."""
    out = Path(path)
    out.with_suffix(".json").write_text(json.dumps({"schema": "fbmm-result/1"}))
    with zipfile.ZipFile(out, "w") as zf:
        for name, shape in {"t": (1,), **claims}.items():
            buf = io.BytesIO()
            np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
            zf.writestr(f"{name}.npy", buf.getvalue() + bytes(8))
    return out


def _roofed() -> fbmm.Simulator:
    """A passive planar simulator with a roof above the EE (one surface: one row of friction)."""
    return fbmm.Simulator(fbmm.load_robot("planar"), fbmm.PlaneContact([0, 0, 2.0], [0, 0, -1], stiffness=1000.0))


def _step_edited(**fields: object) -> None:
    """Step a State restored from a pickle whose core ``fields`` were replaced."""
    sim = _roofed()
    d = sim.reset().__getstate__()
    d["core"].update(fields)
    state = fbmm.State.__new__(fbmm.State)
    state.__setstate__(d)
    sim.step(state, 1)


def _step_edited_blob(blob: bytes) -> None:
    """Step a State restored from a pickle whose controller blob was replaced by ``blob``."""
    sim = fbmm.Simulator(fbmm.load_robot("planar"), controller=_Returns(fbmm.Command(tau=np.zeros(4))))
    d = sim.reset().__getstate__()
    d["controller"] = blob
    state = fbmm.State.__new__(fbmm.State)
    state.__setstate__(d)
    sim.step(state, 1)


def _linearised_maxwell() -> None:
    """The step's linearisation of a planar simulator with a force element with memory."""
    from fbmm.step_jacobian import StepLinearisation

    robot = fbmm.load_robot("planar")
    robot.add_force_element(fbmm.Maxwell("universe", [0.0, 0.0, 0.0], robot.ee_frame, [0.0, 0.0, 0.0], 1e3, 10.0))
    StepLinearisation(fbmm.Simulator(robot).setup)


def _core_written(**fields: object) -> None:
    """Step a native State after writing ``fields`` through ``state.core``."""
    sim = _roofed()
    state = sim.reset()
    for name, value in fields.items():
        setattr(state.core, name, value)
    sim.step(state, 1)


class _Gate:
    """Zero torques; its first call waits for ``release`` (so that a second thread meets the step in progress)."""

    def __init__(self) -> None:
        import threading

        self.inside, self.release = threading.Event(), threading.Event()

    def reset(self, robot, measurement):
        pass

    def __call__(self, t, measurement):
        if not self.inside.is_set():
            self.inside.set()
            self.release.wait(10)
        return fbmm.Command(tau=np.zeros(len(measurement.v)))

    def __deepcopy__(self, memo):
        return self


def _two_threads() -> None:
    """Step one State from a second thread while a first thread is inside its step."""
    import threading

    gate = _Gate()
    sim = fbmm.Simulator(fbmm.load_robot("planar"), controller=gate)
    state = sim.reset()
    worker = threading.Thread(target=sim.step, args=(state, 2))
    worker.start()
    gate.inside.wait(10)
    try:
        sim.step(state, 1)
    finally:
        gate.release.set()
        worker.join()


class _StepsItself:
    """A controller that steps the simulator calling it."""

    def reset(self, robot, measurement):
        pass

    def __call__(self, t, measurement):
        self.sim.step(self.other, 1)
        return fbmm.Command(tau=np.zeros(len(measurement.v)))


def _reentrant() -> None:
    sim = fbmm.Simulator(fbmm.load_robot("planar"), controller=_StepsItself())
    state = sim.reset()
    state.controller.sim, state.controller.other = sim, sim.reset()
    sim.step(state, 1)


class _Logs:
    """A controller logging ``probe(i)`` at its i-th call."""

    def __init__(self, probe):
        self.probe, self.i = probe, 0

    def reset(self, robot, measurement):
        pass

    def __call__(self, t, measurement):
        self.i += 1
        return fbmm.Command(tau=np.zeros(len(measurement.v)), info={"probe": self.probe(self.i)})


class _LateElement(fbmm.ForceElement):
    """A force element that reports a channel only from its first compute on."""

    def compute(self, model, data, q, v, t, tau):
        self.values = {"f": np.ones(1)}


def _vector_env(*args, **kwargs):
    """sims.gym.FbmmVectorEnv(*args, **kwargs), the last one made kept as ``_vector_env.last``."""
    import sims.gym  # gymnasium, an optional extra, imported only for these rows

    _vector_env.last = sims.gym.FbmmVectorEnv(*args, **kwargs)
    return _vector_env.last


def _late_element() -> None:
    robot = fbmm.load_robot("planar")
    robot.force_elements.append(_LateElement("late"))
    fbmm.simulate(robot, duration=0.01)


def _planned_unusable() -> None:
    """controllers.Planned given a plan whose solve failed, run for 20 ms (extra ``ocp``)."""
    from controllers.planned import Planned
    from fbmm.ocp import Plant
    from fbmm.ocp.solver import Plan

    sc = sims.load_scenario("planar")
    plant = Plant(sc.robot, sc.surface, sc.dt, n_steps=10)
    x0 = plant.state(sc.q0, sc.v0)
    plan = Plan(0.0, plant.interval, np.array([x0, x0]), np.zeros((1, plant.nu)), np.zeros((1, plant.nu, plant.ndx)),
                "failed", 0, float("nan"), float("inf"), 0.0, "FloatingPointError: a cost that cannot be evaluated")
    fbmm.simulate(sc.robot, sc.q0, sc.v0, 0.02, sc.dt, Planned(plant, plan), sc.surface, control_period=plant.interval)


@pytest.mark.parametrize("row", _rows(), ids=lambda r: f"{r[0]}-{r[1]}")
def test_row(row, tmp_path, monkeypatch, capsys):
    _, _, code, exc_name, text = row
    monkeypatch.chdir(tmp_path)

    def cli(args: str) -> None:
        rc = main(shlex.split(args.replace("OUT", str(tmp_path))))
        err = capsys.readouterr().err
        if rc == 2:
            assert err.count("\n") == 1 and "Traceback" not in err, err
            raise CliError(err)

    namespace = {
        "fbmm": fbmm, "sims": sims, "np": np, "SMIC": SMIC, "SMICGains": SMICGains, "Impedance": Impedance,
        "VibrationGains": VibrationGains, "AVEE": AVEE, "Composite": Composite, "MinimumJerk": MinimumJerk,
        "planar": fbmm.load_robot("planar"), "traj2": MinimumJerk([0.0, 0.0], [0.1, 0.1], 0.0, 1.0),
        "nan_controller": _NaNController(), "huge_controller": _HugeController(), "cli": cli,
        "returns": _Returns, "Path": Path, "planar_result": _planar_result, "forged_npz": _forged_npz,
        "step_edited": _step_edited, "core_written": _core_written, "step_edited_blob": _step_edited_blob,
        "linearised_maxwell": _linearised_maxwell,
        "two_threads": _two_threads,
        "reentrant": _reentrant, "logs": _Logs, "late_element": _late_element, "vector_env": _vector_env,
        "planned_unusable": _planned_unusable,
    }
    expected = CliError if exc_name == "CliError" else getattr(fbmm, exc_name)
    with pytest.raises(expected) as info:
        eval(code, namespace)  # noqa: S307 - the table's own code
    assert text in str(info.value), f"{str(info.value)!r} lacks {text!r}"
    if isinstance(info.value, fbmm.FbmmError):
        assert isinstance(info.value, ValueError)
