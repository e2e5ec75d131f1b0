"""Fuzzing: odd scenario overrides, robot parameters, gains and URDF text either work or raise fbmm's own error.

"Work" is checked, not assumed: an accepted input must round-trip (the value the library stores, and the model
it builds, are the value given) and a run of an accepted scenario must end with status ok and a finite state.
"""

import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis_profiles import examples

import fbmm
import sims
from controllers import SMICGains
from fbmm.description import builtin_xacro, process_xacro
from fbmm.robot import BUILTIN_PARAMS
from sims.scenario import SCENARIO_PARAMS

ODD_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-10**6, max_value=10**6),
    st.sampled_from([0, -1, 1e-12, 1e12, "abc", None, True, [1, 2]]),
)
PLANAR_KEYS = sorted(SCENARIO_PARAMS["planar"])
FUZZ = settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def accepted(value, kind):
    """What a parameter table stores for an accepted ``value`` of ``kind`` (its documented coercion)."""
    if kind in ("bool", "choice"):
        return value
    return int(value) if kind == "int" else float(value)


@FUZZ
@given(st.dictionaries(st.sampled_from(PLANAR_KEYS + ["bogus"]), ODD_NUMBERS, max_size=3))
def test_scenario_overrides_run_or_raise_fbmm_error(overrides):
    try:
        scenario = sims.load_scenario("planar", "avee", **overrides)
    except fbmm.FbmmError:
        return
    table = SCENARIO_PARAMS["planar"]
    for key, value in overrides.items():  # accepted: the scenario uses exactly the value given
        expected = accepted(value, table[key].kind)
        assert scenario.params[key] == expected and type(scenario.params[key]) is type(expected), key
    scenario.params["duration"] = 0.05  # a short run of whatever was accepted
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fbmm.StabilityWarning)  # a warning is an allowed outcome
            result = sims.run(scenario)
    except fbmm.FbmmError:
        return
    assert result.meta["status"] == "ok"
    assert result.t[0] == 0.0 and result.t[-1] == pytest.approx(0.05, abs=1e-12)
    for name in ("q", "v", "tau", "ee_position", "contact_normal_force"):
        assert np.all(np.isfinite(result.arrays[name])), name


def _model_masses(name: str, params: dict) -> float:
    """Total mass [kg] the parameters describe (every body of the built-in robot is one mass parameter)."""
    keys = ("m_v", "m_b", "m1", "m2") if name == "planar" else ("m_b", "m1", "m2", "m3", "m4")
    return sum(params[k] for k in keys)


ROBOT_PARAMETERS = st.sampled_from(["planar", "spatial"]).flatmap(lambda name: st.tuples(
    st.just(name), st.dictionaries(st.sampled_from(sorted(BUILTIN_PARAMS[name])), ODD_NUMBERS, max_size=3)))


@FUZZ
@given(ROBOT_PARAMETERS)
# Drawn on a fresh clone (issue #28): a subnormal base inertia loaded, and M(q0) had a smallest eigenvalue of -8.6e-15.
@example(("spatial", {"Ib_z": 2.2250738585072014e-308}))
def test_robot_parameters_load_or_raise_fbmm_error(case):
    name, params = case
    specs = BUILTIN_PARAMS[name]
    try:
        robot = fbmm.load_robot(name, **params)
    except fbmm.FbmmError:
        return
    for key, value in params.items():  # accepted: stored as given ...
        expected = accepted(value, specs[key].kind)
        assert robot.params[key] == expected and type(robot.params[key]) is type(expected), key
    # ... and what Pinocchio built from the xacro output carries it
    assert robot.total_mass == pytest.approx(_model_masses(name, robot.params), rel=1e-12)
    M = pin.crba(robot.model, robot.data, robot.q0)
    np.linalg.cholesky(np.triu(M) + np.triu(M, 1).T)  # a usable model: M(q0) positive definite


def _as_gain(name: str, value, dim: int = 2) -> np.ndarray:
    """The matrix or vector a scalar or a diagonal means for gain ``name`` (SMICGains' documented coercion)."""
    arr = np.asarray(value, dtype=float)
    if name in ("k", "alpha", "beta", "phi"):
        return np.full(dim, float(arr)) if arr.ndim == 0 else arr
    return float(arr) * np.eye(dim) if arr.ndim == 0 else np.diag(arr)


@FUZZ
@given(st.dictionaries(st.sampled_from(["M_m", "B_m", "K_m", "K_f", "F1", "F2", "A", "k", "alpha", "beta", "phi"]),
                       st.one_of(ODD_NUMBERS, st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=3)), max_size=3))
def test_gains_construct_or_raise_fbmm_error(changes):
    try:
        gains = SMICGains.default(2).replace(**changes)
    except fbmm.FbmmError:
        return
    default = SMICGains.default(2)
    for name, value in changes.items():  # accepted: the gain set holds the value given (None keeps the old one)
        expected = getattr(default, name) if value is None else _as_gain(name, value)
        np.testing.assert_array_equal(getattr(gains, name), expected, err_msg=name)
    assert np.all(np.isfinite(gains.K1)) and np.all(np.isfinite(gains.K2)) and np.all(np.isfinite(gains.K3))


URDF = process_xacro(builtin_xacro("planar"))
REFERENCE = fbmm.Robot("reference", URDF)


def _link_masses(text: str) -> dict[str, float]:
    """``<mass value>`` of every link that has an ``<inertial>`` (it must give one, or fbmm must reject it)."""
    out = {}
    for link in ET.fromstring(text).findall("link"):
        inertial = link.find("inertial")
        if inertial is not None:
            mass = inertial.find("mass")
            assert mass is not None and inertial.find("inertia") is not None, \
                f"link {link.get('name')!r}: an incomplete <inertial> was accepted"
            out[link.get("name")] = float(mass.get("value"))
    return out


def _check_model_is_the_text(text: str, robot: fbmm.Robot) -> None:
    """The model carries every mass the text gives, on the joint that moves its link, and is usable."""
    model = robot.model
    masses = _link_masses(text)
    assert robot.total_mass == pytest.approx(sum(masses.values()), rel=1e-12)
    per_joint = np.zeros(model.njoints)
    for link, mass in masses.items():
        per_joint[model.frames[model.getFrameId(link, pin.FrameType.BODY)].parentJoint] += mass
    for jid in range(1, model.njoints):
        assert model.inertias[jid].mass == pytest.approx(per_joint[jid], rel=1e-12), model.names[jid]
    M = pin.crba(model, robot.data, pin.neutral(model))
    np.linalg.cholesky(np.triu(M) + np.triu(M, 1).T)


@FUZZ
@given(st.integers(min_value=0, max_value=len(URDF) - 1), st.sampled_from(["truncate", "delete", "negate"]))
# Deleting the vehicle's <mass> or <inertia> line: urdfdom only logs an error and Pinocchio builds the link without
# mass, so fbmm must reject these itself.
@example(URDF.index("<mass"), "delete")
@example(URDF.index("<inertia"), "delete")
def test_malformed_urdf_text_raises_model_error(pos, how):
    if how == "truncate":
        text = URDF[:pos]
    elif how == "delete":
        text = URDF[:pos] + URDF[pos + 40:]
    else:
        text = URDF.replace('ixx="', 'ixx="-', 1) if pos % 2 else URDF.replace('value="5.0"', 'value="-5.0"', 1)
    try:
        robot = fbmm.Robot("fuzz", text)
    except fbmm.FbmmError:
        return
    # Accepted: the edit must have left a complete, valid description.
    assert how != "negate", "a negative inertia or mass was accepted"
    if how == "truncate":
        assert URDF[pos:].strip() == "", "a truncated description was accepted"
    _check_model_is_the_text(text, robot)
    if ET.tostring(ET.fromstring(text)) == ET.tostring(ET.fromstring(URDF)):  # only a comment was cut
        model, ref = robot.model, REFERENCE.model
        assert list(model.names) == list(ref.names)
        for a, b in zip(model.inertias, ref.inertias, strict=True):
            np.testing.assert_array_equal(a.toDynamicParameters(), b.toDynamicParameters())
        for a, b in zip(model.jointPlacements, ref.jointPlacements, strict=True):
            np.testing.assert_array_equal(a.homogeneous, b.homogeneous)
        assert [el.describe() for el in robot.force_elements] == [el.describe() for el in REFERENCE.force_elements]
