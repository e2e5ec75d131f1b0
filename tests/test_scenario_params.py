"""Scenario parameters: each row acts where its table says, no silent no-ops, the robot's own names (issue 15).

The reference for "a parameter acts only in these cases" is the built scenario itself: changing the parameter in a
case its row says it acts in changes what is built (the controller, pickled), and changing it in any other case
changes nothing at all (built with the check switched off). So the table's ``acts`` column is tested against the
code that uses the parameters, not against a copy of the table.
"""

from __future__ import annotations

import inspect
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import fbmm
import sims
import sims.scenario as scenario_module
from controllers.arm_damping import ArmDamping
from sims.cli import main
from sims.reproduce import compare
from sims.scenario import CONTROLLERS, SCENARIO_PARAMS, VIBRATIONS, check_shared, load_scenario, robot_aliases
from sims.scenario_sweep import build_cases


def _built(sc: sims.Scenario) -> bytes:
    """Everything a run is built from but the parameter table: controller, sensors, surface, start state."""
    return pickle.dumps((sc.controller, sc.sensors, sc.surface, sc.q0, sc.robot.params))


def _changed(spec: Any) -> Any:
    if spec.kind == "bool":
        return not spec.default
    return float(spec.default) * 1.5 + 0.1


def _holding_case(spec: Any) -> tuple[str, str, dict[str, Any]]:
    acts = spec.acts
    extra: dict[str, Any] = {}
    if acts.param is not None:
        extra[acts.param] = acts.value
        if acts.param == "endpoint_correction":  # the correction itself needs the slow task feedback
            extra["task_feedback"] = "slow"
    return acts.vibration or "none", acts.controller or "smic", extra


def _conditional_rows(name: str) -> list[str]:
    return [k for k, spec in SCENARIO_PARAMS[name].items() if spec.acts is not None]


def test_every_optional_part_has_its_rows_marked() -> None:
    """The AVCB/AVEE gains, arm-damping and end-point settings, sliding-mode gains: marked in every scenario."""
    for name, table in SCENARIO_PARAMS.items():
        marked = set(_conditional_rows(name))
        expected = {k for k in table
                    if k.startswith(("K_b", "K_e", "arm_", "endpoint_")) and k != "endpoint_correction"}
        expected |= {"F1", "A", "k_s", "alpha", "beta", "phi", "measured_normal"}
        assert marked == expected, (name, sorted(marked ^ expected))


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_a_marked_row_acts_in_its_cases_and_nowhere_else(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    table = SCENARIO_PARAMS[name]
    for key in _conditional_rows(name):
        spec = table[key]
        vibration, controller, extra = _holding_case(spec)
        value = _changed(spec)
        assert _built(load_scenario(name, vibration, controller, **extra)) != \
            _built(load_scenario(name, vibration, controller, **extra, **{key: value})), f"{key} acts nowhere"
    monkeypatch.setattr(scenario_module, "_inert", lambda *a, **k: {})  # build what the check refuses
    for key in _conditional_rows(name):
        spec = table[key]
        for vibration in VIBRATIONS:
            for controller in CONTROLLERS:
                params = {k: p.default for k, p in table.items()}
                if spec.acts.holds(vibration, controller, params):
                    continue
                a = load_scenario(name, vibration, controller)
                b = load_scenario(name, vibration, controller, **{key: _changed(spec)})
                assert _built(a) == _built(b), f"{key} changes the {vibration}/{controller} case"


@pytest.mark.parametrize(("kwargs", "text"), [
    ({"K_eD": 14.0}, "'K_eD' is an AVEE gain: it acts only with vibration = 'avee' (--vibration avee), and this "
                     "case has vibration = 'none'"),
    ({"vibration": "avee", "K_bP": 1.0}, "AVCB gain: it acts only with vibration = 'avcb' (--vibration avcb)"),
    ({"arm_washout": 1.0}, "arm-damping setting: it acts only with vibration = 'arm' (--vibration arm)"),
    ({"controller": "impedance", "phi": 0.1}, "acts only with controller = 'smic' (--controller smic)"),
    ({"endpoint_gain": 0.5}, "acts only with endpoint_correction = true (--set endpoint_correction=true), and this "
                             "case has endpoint_correction = false"),
    ({"measured_normal": False}, "acts only with task_feedback = slow (--set task_feedback=slow)"),
])
def test_a_parameter_that_would_change_nothing_is_an_error(kwargs: dict[str, Any], text: str) -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        load_scenario("planar", **kwargs)
    assert text in str(info.value) and "would change nothing" in str(info.value)
    assert info.value.name in kwargs


def test_cli_names_the_option_that_would_use_the_gain(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "planar", "--set", "K_eD=14", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "AVEE gain" in err and "--vibration avee" in err
    assert not (tmp_path / "x" / "run.npz").exists()


def test_sweep_refuses_an_axis_that_changes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--grid", "K_eD=0,7,14"], ["--vibration", "avee", "--samples", "2", "--vary", "K_bD=1:10"],
                 ["--vibration", "avee", "--grid", "K_eD=0,7", "--set", "arm_washout=1"]):
        assert main(["sweep", "planar", *argv, "--out", str(tmp_path)]) == 2
        assert "would change nothing" in capsys.readouterr().err
    assert not (tmp_path / "results.csv").exists()
    with pytest.raises(fbmm.ParameterError, match="endpoint_cutoff"):  # an axis inert in half of the grid
        build_cases("spatial", "arm", grid_axes={"endpoint_correction": [False, True], "endpoint_cutoff": [0.3, 0.5]})


def test_shared_settings_go_to_the_cases_they_act_in() -> None:
    """``compare``: an AVEE gain set for all cases reaches the AVEE case only; one acting in no case is an error."""
    cmp_ = compare("planar", cases=("none", "avee"), duration=0.05, K_eD=14.0)
    assert cmp_["cases"]["avee"]["gains"]["avee"]["K_eD"] == 14.0
    assert "avee" not in cmp_["cases"]["none"]["gains"]
    with pytest.raises(fbmm.ParameterError, match=r"in every case run here: none/smic, avee/smic"):
        compare("planar", cases=("none", "avee"), duration=0.05, K_bD=14.0)
    check_shared("spatial", [("arm", "smic", {"endpoint_correction": True})], {"endpoint_cutoff": 0.3})


def test_the_robots_own_names_are_accepted() -> None:
    assert robot_aliases("planar")["k"] == "robot_k" and "k_s" not in robot_aliases("planar")
    by_alias = load_scenario("planar", k=500.0)
    assert by_alias.params["robot_k"] == 500.0 and by_alias.robot.params["k"] == 500.0
    assert _built(by_alias) == _built(load_scenario("planar", robot_k=500.0))
    with pytest.raises(fbmm.ParameterError, match="name the same parameter 'robot_k'"):
        load_scenario("planar", robot_k=400.0, k=500.0)
    cases = build_cases("planar", grid_axes={"k": [1000.0, 2000.0]})
    assert [c["robot_k"] for c in cases] == [1000.0, 2000.0] and all("k" not in c for c in cases)


@pytest.mark.parametrize(("name", "suggested"), [("durration", "'duration'"), ("K_ed", "'K_eD'"),
                                                 ("robot_kk", "'robot_k'")])
def test_an_unknown_name_gets_the_nearest_suggested(name: str, suggested: str) -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        load_scenario("planar", **{name: 1.0})
    msg = str(info.value)
    assert f"did you mean {suggested}" in msg
    assert all(k in msg for k in SCENARIO_PARAMS["planar"])  # and still every valid name


def test_force_feedforward_is_a_scenario_switch() -> None:
    """``force_feedforward=false``: the torque lacks exactly Jᵀ F_sensor (rigid model: τ = RNEA − Jᵀ F)."""
    on = load_scenario("planar")
    off = load_scenario("planar", force_feedforward=False)
    assert on.controller.force_feedforward is True and off.controller.force_feedforward is False
    robot = on.robot
    force = np.array([0.0, 0.0, 2.0])  # a roof pushing the EE down
    meas = fbmm.Measurement(t=1.7, q=on.q0.copy(), v=np.zeros(robot.nv), ee_force=force, in_contact=True,
                            ee_acceleration=np.zeros(3), base_acceleration=np.zeros((1, 3)))
    taus = []
    for sc in (on, off):
        sc.controller.reset(robot, meas)
        taus.append(sc.controller(1.7, meas).tau)
    data = robot.model.createData()
    jac = pin.computeFrameJacobian(robot.model, data, on.q0, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    np.testing.assert_allclose(taus[1] - taus[0], jac.T @ force, rtol=0, atol=1e-9)


def test_force_feedforward_off_runs_alike_on_both_engines() -> None:
    """The native kernel honours the switch: native and reference engines agree in contact (from 1.56 s)."""
    sc = load_scenario("planar", "avee", force_feedforward=False, duration=1.8)
    native = sims.run(sc)
    reference = fbmm.simulate(sc.robot, sc.q0, sc.v0, sc.duration, sc.dt, sc.controller, sc.surface,
                              sensors=sc.sensors, control_period=sc.params["control_period"], engine="reference")
    default = sims.run(load_scenario("planar", "avee", duration=1.8))
    assert native.metrics()["contact_onset_s"] is not None
    np.testing.assert_allclose(native.tau, reference.tau, rtol=1e-7, atol=1e-7)
    assert not np.allclose(native.tau, default.tau, atol=1e-6)  # and it is not the default run


@pytest.mark.parametrize("name", ["planar", "spatial", "ur5-wall", "panda-wall"])
def test_arm_damping_gets_its_own_max_damping(name: str) -> None:
    """``arm_max_damping`` is a row of its own, passed to ``ArmDamping`` (issue 27: the planar case got its
    reaction threshold, 0.02 kg·m, instead of the documented 0.5 kg·m)."""
    default = inspect.signature(ArmDamping).parameters["max_damping"].default
    row = SCENARIO_PARAMS[name]["arm_max_damping"]
    assert row.default == default == 0.5 and row.unit == "kg·m" and row.source
    damping = load_scenario(name, "arm").controller.arm_damping
    assert damping.max_damping == default
    assert damping.reaction_threshold == SCENARIO_PARAMS[name]["arm_reaction_threshold"].default
    assert load_scenario(name, "arm", arm_max_damping=0.2).controller.arm_damping.max_damping == 0.2
