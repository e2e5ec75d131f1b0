"""Bad controller and scenario parameters raise ``fbmm.ParameterError`` naming the parameter."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import fbmm
from controllers import AVCB, AVEE, SMIC, Impedance, SMICGains, VibrationGains
from fbmm.trajectory import Constant, ConstantForce
from sims.scenario import PLANAR_PARAMS, load_scenario

TRAJ = Constant([0.0, 0.5])

CONTROLLER_CASES: dict[str, tuple[Callable[[], Any], str]] = {
    "SMIC gains of the wrong dimension": (lambda: SMIC(TRAJ, gains=SMICGains.default(3)), "gains"),
    "SMIC gains not an SMICGains": (lambda: SMIC(TRAJ, gains={"K_m": 400.0}), "gains"),  # type: ignore[arg-type]
    "SMIC z0 of the wrong dimension": (lambda: SMIC(TRAJ, z0=[1.0, 2.0, 3.0]), "z0"),
    "SMIC z0 not finite": (lambda: SMIC(TRAJ, z0=[np.nan, 0.0]), "z0"),
    "Impedance indefinite M_m": (lambda: Impedance(TRAJ, M_m=[[1.0, 2.0], [2.0, 1.0]]), "M_m"),
    "Impedance negative M_m": (lambda: Impedance(TRAJ, M_m=-1.0), "M_m"),
    "Impedance asymmetric B_m": (lambda: Impedance(TRAJ, B_m=[[40.0, 1.0], [0.0, 40.0]]), "B_m"),
    "Impedance zero K_m": (lambda: Impedance(TRAJ, K_m=0.0), "K_m"),
    "Impedance negative K_f": (lambda: Impedance(TRAJ, K_f=[-1.0, 1.0]), "K_f"),
    "Impedance M_m of the wrong shape": (lambda: Impedance(TRAJ, M_m=np.eye(3)), "M_m"),
    "AVEE zero normal": (lambda: AVEE([0.0, 0.0, 0.0], TRAJ), "normal"),
    "AVEE normal of 2 numbers": (lambda: AVEE([0.0, 1.0], TRAJ), "normal"),
    "AVEE trajectory not a Trajectory": (lambda: AVEE([0.0, 0.0, 1.0], [0.0, 0.5]), "trajectory"),  # type: ignore[arg-type]
    "VibrationGains negative K_I": (lambda: VibrationGains(-1.0, 0.0, 0.0), "K_I"),
    "VibrationGains negative K_D": (lambda: VibrationGains(0.0, -7.0, 0.0), "K_D"),
    "VibrationGains NaN K_P": (lambda: VibrationGains(0.0, 0.0, float("nan")), "K_P"),
    "VibrationGains bool": (lambda: VibrationGains(True, 0.0, 0.0), "K_I"),
    "VibrationGains negative scale": (lambda: VibrationGains(1.0, 1.0, 1.0).scaled(-2.0), "gain scale"),
    "dynamics string": (lambda: SMIC(TRAJ, dynamics="soft"), "dynamics"),
    "task_feedback string": (lambda: Impedance(TRAJ, task_feedback="fast"), "task_feedback"),
    "negative base K_p": (lambda: SMIC(TRAJ, base_gains=(-1.0, 20.0)), "base_gains[0]"),
    "negative base K_d": (lambda: Impedance(TRAJ, base_gains=(100.0, -20.0)), "base_gains[1]"),
    "negative posture gain": (lambda: SMIC(TRAJ, posture_gains=(-25.0, 10.0)), "posture_gains[0]"),
    "zero singular threshold": (lambda: SMIC(TRAJ, singular_threshold=0.0), "singular_threshold"),
    "SMIC trajectory not a Trajectory": (lambda: SMIC([0.0, 0.5]), "trajectory"),  # type: ignore[arg-type]
    "Impedance trajectory not a Trajectory": (lambda: Impedance(lambda t: t), "trajectory"),  # type: ignore[arg-type]
    "force of the wrong dimension": (lambda: SMIC(TRAJ, ConstantForce([0.0, 0.0, 1.0])), "force"),
    "force not a ForceProfile": (lambda: SMIC(TRAJ, [0.0, 1.0]), "force"),  # type: ignore[arg-type]
}


@pytest.mark.parametrize("case", list(CONTROLLER_CASES))
def test_controller_parameter_errors_name_the_parameter(case: str) -> None:
    build, name = CONTROLLER_CASES[case]
    with pytest.raises(fbmm.ParameterError) as info:
        build()
    assert info.value.name == name
    assert repr(name) in str(info.value)


def test_trajectory_of_the_wrong_dimension_is_refused_at_reset() -> None:
    """A 3-D task on the planar robot (task rows x, z) names the trajectory when the run starts."""
    robot = fbmm.load_robot("planar")
    with pytest.raises(fbmm.ParameterError) as info:
        fbmm.simulate(robot, duration=0.01, controller=SMIC(Constant([0.0, 0.0, 0.5])))
    assert info.value.name == "trajectory"


def test_base_path_of_the_wrong_dimension_is_refused_at_reset() -> None:
    robot = fbmm.load_robot("planar")
    ctrl = Impedance(TRAJ, base_path=Constant([0.0, 0.0]))
    with pytest.raises(fbmm.ParameterError) as info:
        fbmm.simulate(robot, duration=0.01, controller=ctrl)
    assert info.value.name == "base_path"


@pytest.mark.parametrize("build", [lambda g: AVCB(g), lambda g: AVEE([0.0, 0.0, -1.0], TRAJ, g)],
                         ids=["AVCB", "AVEE"])
def test_vibration_gains_must_be_vibration_gains(build: Callable[[Any], Any]) -> None:
    """A plain tuple is refused at construction (it used to fail at the first command with AttributeError)."""
    with pytest.raises(fbmm.ParameterError) as info:
        build((8.0, 80.0, 8.0))
    assert info.value.name == "gains"


def test_unknown_scenario_parameter_lists_the_valid_names() -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        load_scenario("planar", durration=1.0)
    err = info.value
    assert err.name == "durration"
    msg = str(err)
    assert "unknown parameter 'durration'" in msg
    for valid in PLANAR_PARAMS:
        assert valid in msg


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"name": "lunar"}, "scenario"),
    ({"name": "planar", "vibration": "avxx"}, "vibration"),
    ({"name": "planar", "vibration": "AVEE"}, "vibration"),
    ({"name": "spatial", "controller": "pid"}, "controller"),
])
def test_bad_scenario_vibration_or_controller(kwargs: dict[str, str], name: str) -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        load_scenario(**kwargs)
    assert info.value.name == name
    assert repr(kwargs.get(name, kwargs["name"])) in str(info.value)


@pytest.mark.parametrize(("scenario", "key", "value"), [
    ("planar", "duration", "long"),  # not a number
    ("planar", "duration", -1.0),  # positive
    ("planar", "duration", True),  # a bool is not a number
    ("planar", "wall_damping", -0.1),  # nonnegative
    ("planar", "theta1_0", float("nan")),  # finite
    ("planar", "speed", float("inf")),
    ("planar", "seed", 1.5),  # int
    ("planar", "seed", True),
    ("planar", "dynamics_model", "soft"),  # choice
    ("spatial", "task_feedback", "fast"),
    ("spatial", "robot_m_b", 0.0),  # robot parameters follow the same rules
    ("spatial", "robot_unilateral", 1),  # bool
    ("planar", "control_period", 1e-4),  # shorter than dt
    ("planar", "approach_end", 0.1),  # before approach_start
])
def test_bad_scenario_values(scenario: str, key: str, value: Any) -> None:
    with pytest.raises(fbmm.ParameterError) as info:
        load_scenario(scenario, **{key: value})
    assert info.value.name == key
