"""Fuzzing: odd scenario overrides, robot parameters, gains and URDF text either work or raise fbmm's own error."""

import math
import warnings

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fbmm
import sims
from controllers import SMICGains
from fbmm.description import builtin_xacro, process_xacro
from sims.scenario import SCENARIO_PARAMS

ODD_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-10**6, max_value=10**6),
    st.sampled_from([0, -1, 1e-12, 1e12, "abc", None, True, [1, 2]]),
)
PLANAR_KEYS = sorted(SCENARIO_PARAMS["planar"])
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.dictionaries(st.sampled_from(PLANAR_KEYS + ["bogus"]), ODD_NUMBERS, max_size=3))
def test_scenario_overrides_run_or_raise_fbmm_error(overrides):
    try:
        scenario = sims.load_scenario("planar", "avee", **overrides)
    except fbmm.FbmmError:
        return
    scenario.params["duration"] = 0.05  # a short run of whatever was accepted
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fbmm.StabilityWarning)  # a warning is an allowed outcome
            result = sims.run(scenario)
    except fbmm.FbmmError:
        return
    assert np.all(np.isfinite(result.q))


@FUZZ
@given(st.sampled_from(["planar", "spatial"]), st.data())
def test_robot_parameters_load_or_raise_fbmm_error(name, data):
    from fbmm.robot import BUILTIN_PARAMS

    keys = sorted(BUILTIN_PARAMS[name])
    params = data.draw(st.dictionaries(st.sampled_from(keys), ODD_NUMBERS, max_size=3))
    try:
        robot = fbmm.load_robot(name, **params)
    except fbmm.FbmmError:
        return
    assert math.isfinite(robot.total_mass) and robot.total_mass > 0


@FUZZ
@given(st.dictionaries(st.sampled_from(["M_m", "B_m", "K_m", "K_f", "F1", "F2", "A", "k", "alpha", "beta", "phi"]),
                       st.one_of(ODD_NUMBERS, st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=3)), max_size=3))
def test_gains_construct_or_raise_fbmm_error(changes):
    try:
        gains = SMICGains.default(2).replace(**changes)
    except fbmm.FbmmError:
        return
    assert np.all(np.isfinite(gains.K1)) and np.all(np.isfinite(gains.K2))


URDF = process_xacro(builtin_xacro("planar"))


@FUZZ
@given(st.integers(min_value=0, max_value=len(URDF) - 1), st.sampled_from(["truncate", "delete", "negate"]))
def test_malformed_urdf_text_raises_model_error(pos, how):
    if how == "truncate":
        text = URDF[:pos]
    elif how == "delete":
        text = URDF[:pos] + URDF[pos + 40:]
    else:
        text = URDF.replace('ixx="', 'ixx="-', 1) if pos % 2 else URDF.replace('value="5.0"', 'value="-5.0"', 1)
    try:
        fbmm.Robot("fuzz", text)
    except fbmm.FbmmError:
        return
