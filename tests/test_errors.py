"""Bad inputs raise the right fbmm exception naming the parameter; divergence and result-file errors."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fbmm
from fbmm.controller import Command, Measurement
from fbmm.errors import FbmmError, ParameterError, ResultFileError, SimulationDiverged
from fbmm.robot import BUILTIN_PARAMS


@pytest.fixture(scope="module")
def planar() -> fbmm.Robot:
    return fbmm.load_robot("planar")


@pytest.fixture(scope="module")
def spatial() -> fbmm.Robot:
    return fbmm.load_robot("spatial")


def test_error_hierarchy() -> None:
    for cls in (fbmm.ModelError, ParameterError, fbmm.SimulationError, SimulationDiverged, ResultFileError):
        assert issubclass(cls, FbmmError) and issubclass(cls, ValueError)


@pytest.mark.parametrize("robot", ["planar", "spatial"])
def test_unknown_robot_parameter_lists_the_valid_names(robot: str) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.load_robot(robot, stiffness=3.0)
    assert info.value.name == "stiffness"
    for valid in BUILTIN_PARAMS[robot]:
        assert valid in str(info.value)


@pytest.mark.parametrize("name", ["m_v", "m_b", "m1", "L2", "I1", "k"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "heavy", True])
def test_bad_planar_physical_value(name: str, value: object) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.load_robot("planar", **{name: value})
    assert info.value.name == name
    assert repr(name) in str(info.value)


@pytest.mark.parametrize(("name", "value"), [("m4", -5.0), ("L3", 0.0), ("I2", math.nan), ("K2", 0.0),
                                             ("K1", -1.0), ("c_t", -0.1), ("b", math.inf), ("unilateral", 1.0)])
def test_bad_spatial_value(name: str, value: object) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.load_robot("spatial", **{name: value})
    assert info.value.name == name


def test_nonnegative_parameters_accept_zero() -> None:
    assert fbmm.load_robot("planar", c=0.0, h_s=0.0).params["c"] == 0.0
    assert fbmm.load_robot("spatial", K1=0.0, c_t=0.0).params["K1"] == 0.0


def test_bad_force_element_arguments() -> None:
    with pytest.raises(ParameterError, match="'k'"):
        fbmm.LinearSuspension("y", k=-1.0, c=1.0)
    with pytest.raises(ParameterError, match="'c'"):
        fbmm.LinearSuspension("y", k=1.0, c=math.nan)
    with pytest.raises(ParameterError, match="'K2'"):
        fbmm.Tyre("base", np.zeros(3), K1=0.0, K2=0.0, c=1.0)
    with pytest.raises(ParameterError, match="'wall stiffness'"):
        fbmm.PlaneContact([0, 0, 0], [0, 0, 1], stiffness=0.0)
    with pytest.raises(ParameterError, match="'mu'"):
        fbmm.PlaneContact([0, 0, 0], [0, 0, 1], stiffness=1e4, mu=-0.1)
    with pytest.raises(ParameterError, match="'surface normal'"):
        fbmm.PlaneContact([0, 0, 0], [0, 0, 0], stiffness=1e4)
    with pytest.raises(ParameterError, match="'surface point'"):
        fbmm.PlaneContact([0, 0], [0, 0, 1], stiffness=1e4)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf, 0.2, "fast"])
def test_bad_dt(planar: fbmm.Robot, dt: object) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=1.0, dt=dt)
    assert info.value.name == "dt"


def test_dt_longer_than_duration(planar: fbmm.Robot) -> None:
    with pytest.raises(ParameterError, match="duration") as info:
        fbmm.simulate(planar, duration=0.01, dt=0.05)
    assert info.value.name == "dt"


@pytest.mark.parametrize("duration", [0.0, -1.0, math.nan, math.inf, None])
def test_bad_duration(planar: fbmm.Robot, duration: object) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=duration)
    assert info.value.name == "duration"


@pytest.mark.parametrize(("kw", "name", "says"), [
    ({"q0": np.zeros(3)}, "q0", "nq = 4"), ({"q0": np.zeros(5)}, "q0", "nq = 4"), ({"v0": np.zeros(2)}, "v0", "nv = 4"),
    ({"q0": np.array([0.0, math.nan, 0.0, 0.0])}, "q0", "finite"),
    ({"v0": np.array([0.0, 0.0, math.inf, 0.0])}, "v0", "finite"),
])
def test_bad_initial_state(planar: fbmm.Robot, kw: dict, name: str, says: str) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=0.01, **kw)
    assert info.value.name == name
    assert says in str(info.value)


def test_non_unit_quaternion(spatial: fbmm.Robot) -> None:
    q = spatial.q0.copy()
    q[3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(ParameterError, match="quaternion") as info:
        fbmm.simulate(spatial, q, duration=0.01)
    assert info.value.name == "q0"
    with pytest.raises(ParameterError):
        fbmm.simulate(spatial, np.zeros(10), duration=0.01)  # nv-sized q


@pytest.mark.parametrize("record_every", [0, -2, 1.5, True, "2"])
def test_bad_record_every(planar: fbmm.Robot, record_every: object) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=0.01, record_every=record_every)
    assert info.value.name == "record_every"


@pytest.mark.parametrize("period", [1.5e-3, 0.0, -1e-3, math.nan, 1e-4])
def test_bad_control_period(planar: fbmm.Robot, period: float) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=0.01, dt=1e-3, control_period=period)
    assert info.value.name == "control_period"


def test_bad_surface_argument(planar: fbmm.Robot) -> None:
    with pytest.raises(ParameterError) as info:
        fbmm.simulate(planar, duration=0.01, surface="roof")  # type: ignore[arg-type]
    assert info.value.name == "surface"


class NaNAfter:
    """Zero torque, then NaN on the arm from step ``k_bad`` on."""

    def __init__(self, k_bad: int, index: int = 2) -> None:
        self.k_bad, self.index = k_bad, index

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.nv, self.k = robot.nv, 0

    def __call__(self, t: float, measurement: Measurement) -> Command:
        tau = np.zeros(self.nv)
        if self.k >= self.k_bad:
            tau[self.index] = math.nan
        self.k += 1
        return Command(tau=tau)


def test_nan_torque_raises_simulation_diverged_with_partial_result(planar: fbmm.Robot) -> None:
    dt = 1e-3
    with pytest.raises(SimulationDiverged) as info:
        fbmm.simulate(planar, duration=0.1, dt=dt, controller=NaNAfter(5))
    exc = info.value
    # the torque of step 5 makes v_6 non-finite: step 6 at t = 6 dt
    assert exc.step == 6
    assert exc.time == pytest.approx(6 * dt, abs=1e-15)
    assert exc.coordinate in planar.q_names
    assert exc.coordinate in str(exc) and "6" in str(exc)
    res = exc.result
    assert isinstance(res, fbmm.Result)
    assert len(res) == exc.step  # samples 0..5, all finite
    assert res.meta["status"] == "diverged"
    np.testing.assert_allclose(res.t, np.arange(6) * dt, rtol=0, atol=1e-15)
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.v))


def test_nan_on_an_unactuated_entry_is_ignored(planar: fbmm.Robot) -> None:
    """Command.tau entries of flexible coordinates are ignored by the simulator, NaN included."""
    res = fbmm.simulate(planar, duration=0.01, controller=NaNAfter(0, index=1))
    assert np.all(np.isfinite(res.q))
    assert np.all(res.tau[:, 1] == 0.0)


def test_configuration_names_follow_pinocchios_q_layout(spatial: fbmm.Robot) -> None:
    """A q entry is named from the joint that owns it in Pinocchio's q layout, not by its place in v order.

    A free flyer's q has 7 entries (position, quaternion x, y, z, w) for 6 in v: after the quaternion the v-ordered
    names are one off, and inside it they name body-axis rates that q does not hold.
    """
    setup = fbmm.Simulator(spatial, engine="reference").setup
    model = spatial.model
    names = [setup.configuration_name(i) for i in range(spatial.nq)]
    assert names[:7] == ["x_b", "y_b", "z_b", "quat_x", "quat_y", "quat_z", "quat_w"]
    for jid in range(2, model.njoints):  # every arm joint: its own q entry, by Pinocchio's idx_q
        assert names[model.joints[jid].idx_q] == model.names[jid]
    assert names[7] == spatial.q_names[6] != spatial.q_names[7]  # where the v-ordered list would be wrong


@pytest.mark.parametrize("iq, name", [(4, "quat_y"), (7, "theta1")])
def test_nan_in_q_is_reported_with_its_configuration_name(spatial: fbmm.Robot, monkeypatch: pytest.MonkeyPatch,
                                                          iq: int, name: str) -> None:
    """A step whose integrated q is non-finite while v is finite names the q entry (here forced by a patched
    ``pinocchio.integrate``: a finite step cannot make q alone non-finite)."""
    import pinocchio as pin

    integrate = pin.integrate

    def poisoned(model, q, dv):
        out = np.array(integrate(model, q, dv))
        out[iq] = math.nan
        return out

    sim = fbmm.Simulator(spatial, engine="reference")
    state = sim.reset(spatial.q0, spatial.v0)
    monkeypatch.setattr(pin, "integrate", poisoned)
    with pytest.raises(SimulationDiverged) as info:
        sim.step(state, 1)
    assert info.value.coordinate == name and repr(name) in str(info.value)


# --- results ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def result() -> fbmm.Result:
    robot = fbmm.load_robot("planar")
    roof = fbmm.PlaneContact([0, 0, 0.8], [0, 0, -1], stiffness=1e4, damping=10.0, mu=0.2)
    return fbmm.simulate(robot, duration=0.05, dt=1e-3, surface=roof, meta={"scenario": {"name": "test"}})


def test_result_round_trip(tmp_path: Path, result: fbmm.Result) -> None:
    path = result.save(tmp_path / "run.npz")
    assert path.is_file() and path.with_suffix(".json").is_file()
    back = fbmm.load_result(path)
    assert sorted(back.arrays) == sorted(result.arrays)
    for key, arr in result.arrays.items():
        np.testing.assert_array_equal(back.arrays[key], arr)
        assert back.arrays[key].dtype == arr.dtype
    assert back.meta == json.loads(json.dumps(result.meta))
    assert back.meta["scenario"] == {"name": "test"}
    assert back.meta["urdf"] == result.meta["urdf"]
    assert len(back) == len(result) == 51


def test_truncated_npz(tmp_path: Path, result: fbmm.Result) -> None:
    path = result.save(tmp_path / "run.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ResultFileError, match="run.npz"):
        fbmm.load_result(path)


@pytest.mark.parametrize(("content", "text"), [
    (lambda data: bytes(range(256)) * 2, "it is not a .npz (zip) archive"),
    (lambda data: b"garbage\n", "it is not a .npz (zip) archive"),
    (lambda data: data[:300], "the archive is truncated or corrupted"),
    (lambda data: b"\x93NUMPY" + data[6:], "it is not a .npz (zip) archive"),  # a .npy header, not a zip
    ("object", "its series 't' holds Python objects, not numbers"),
])
def test_garbage_npz_is_named_without_numpys_advice(tmp_path: Path, result: fbmm.Result, content: Any,
                                                    text: str) -> None:
    """Never numpy's ``allow_pickle`` hint (unpickling a stranger's file runs its code), never a raw TypeError."""
    path = result.save(tmp_path / "run.npz")
    if content == "object":
        np.savez(path, t=np.array([object()], dtype=object))
    else:
        path.write_bytes(content(path.read_bytes()))
    with pytest.raises(ResultFileError) as info:
        fbmm.load_result(path)
    msg = str(info.value)
    assert msg.startswith("run.npz is not a readable fbmm result: ") and text in msg
    assert "allow_pickle" not in msg and "pickle.load" not in msg


def test_corrupted_json(tmp_path: Path, result: fbmm.Result) -> None:
    path = result.save(tmp_path / "run.npz")
    meta = path.with_suffix(".json")
    meta.write_text(meta.read_text()[:40])
    with pytest.raises(ResultFileError, match="run.json"):
        fbmm.load_result(path)
    meta.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ResultFileError):
        fbmm.load_result(path)


@pytest.mark.parametrize("schema", ["fbmm-result/0", None, 3])
def test_wrong_schema(tmp_path: Path, result: fbmm.Result, schema: object) -> None:
    path = result.save(tmp_path / "run.npz")
    meta_path = path.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    if schema is None:
        del meta["schema"]
    else:
        meta["schema"] = schema
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ResultFileError, match="schema"):
        fbmm.load_result(path)
    meta_path.write_text("[1, 2, 3]")  # valid JSON, not a result
    with pytest.raises(ResultFileError, match="schema"):
        fbmm.load_result(path)


def test_missing_result_files(tmp_path: Path, result: fbmm.Result) -> None:
    with pytest.raises(ResultFileError, match="does not exist"):
        fbmm.load_result(tmp_path / "nothing.npz")
    path = result.save(tmp_path / "run.npz")
    path.with_suffix(".json").unlink()
    with pytest.raises(ResultFileError, match="run.json"):
        fbmm.load_result(path)


@pytest.mark.parametrize("dt", [5e-7, 0.2, 0.0, -1e-3, math.nan])
def test_dt_has_one_range_in_every_layer(planar: fbmm.Robot, dt: float) -> None:
    """The scenario table, Simulator and simulate refuse the same dt with the same range (one check_dt)."""
    from sims.scenario import load_scenario

    messages = set()
    for call in (lambda: load_scenario("planar", dt=dt), lambda: fbmm.Simulator(planar, dt=dt),
                 lambda: fbmm.simulate(planar, duration=1.0, dt=dt)):
        with pytest.raises(ParameterError) as info:
            call()
        assert info.value.name == "dt"
        messages.add(info.value.valid)
    assert messages == {"a step in [1e-06, 0.1] s"}


def test_dt_range_ends_are_accepted_everywhere(planar: fbmm.Robot) -> None:
    from sims.scenario import load_scenario

    for dt in (1e-6, 0.1):
        assert load_scenario("planar", dt=dt, control_period=0.1).dt == dt
        assert fbmm.Simulator(planar, dt=dt).dt == dt
