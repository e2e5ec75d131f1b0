"""The State is declared once: fbmm.core.state.STATE_FIELDS, which the C++ FBMM_STATE_FIELDS must equal."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import fbmm
from fbmm.core.extension import engine
from fbmm.core.state import RENAMED, STATE_FIELDS
from sims.scenario import load_scenario, simulator


def test_the_cpp_state_declares_the_same_fields_in_the_same_order() -> None:
    cpp = [(name, kind.lower()) for name, kind in engine().state_fields()]
    assert cpp == [(f.name, f.kind) for f in STATE_FIELDS]


@pytest.mark.parametrize("engine_name", ["native", "reference"])
def test_every_core_and_to_dict_follow_the_schema(engine_name: str) -> None:
    sc = load_scenario("spatial", vibration="avee")
    sim = simulator(sc, engine=engine_name)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 50)
    d = state.to_dict()
    assert list(d) == [f.name for f in STATE_FIELDS]
    for f in STATE_FIELDS:
        if f.shape is not None:
            assert np.shape(d[f.name]) == f.shape(state.layout), f.name
        if f.public:
            np.testing.assert_array_equal(getattr(state, f.name), d[f.name])


def test_a_state_pickled_before_the_rename_continues_bit_for_bit() -> None:
    """0.2 pickled the AVEE's latency force as avee_prev: it is read as actuator_force_prev."""
    sc = load_scenario("planar", vibration="avee")
    sim = simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    while not np.any(state.actuator_force_prev != 0.0):  # until the strike: then the AVEE acts
        sim.step(state, 100)
        assert state.t < sc.duration
    blob = state.__getstate__()
    blob["core"] = {next((old for old, new in RENAMED.items() if new == k), k): v for k, v in blob["core"].items()}
    assert "avee_prev" in blob["core"]
    old = fbmm.State.__new__(fbmm.State)
    old.__setstate__(pickle.loads(pickle.dumps(blob)))
    sim.step(state, 100)
    sim.step(old, 100)
    np.testing.assert_array_equal(old.q, state.q)
    np.testing.assert_array_equal(old.actuator_force_prev, state.actuator_force_prev)


def test_a_public_field_is_assigned_by_copy_with_its_shape_checked() -> None:
    sc = load_scenario("planar")
    sim = simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    state.friction_prev = np.ones((state.layout.n_surfaces, 3))
    np.testing.assert_array_equal(state.to_dict()["friction_prev"], 1.0)
    with pytest.raises(fbmm.ParameterError, match="state.actuator_force_prev"):
        state.actuator_force_prev = np.zeros(2)


def test_the_annotations_for_type_checkers_name_the_schema() -> None:
    from fbmm.core.state import ReferenceCore

    assert list(ReferenceCore.__annotations__) == [f.name for f in STATE_FIELDS]
    public = {name for name, value in vars(fbmm.State).items() if isinstance(value, property)} - {"q", "v"}
    assert {f.name for f in STATE_FIELDS if f.public} <= public


def test_a_state_pickled_under_the_module_name_of_0_2_loads(monkeypatch: pytest.MonkeyPatch) -> None:
    """0.2 kept State in fbmm.state (now fbmm.core.state): its pickles name that module, and still load."""
    sc = load_scenario("planar", vibration="avee", duration=0.05)
    sim = simulator(sc)
    state = sim.reset(sc.q0, sc.v0)
    sim.step(state, 10)
    with monkeypatch.context() as m:
        m.setattr(fbmm.State, "__module__", "fbmm.state")
        blob = pickle.dumps(state)
    assert b"fbmm.state\x94\x8c\x05State" in blob  # the class, by its old module
    old = pickle.loads(blob)
    assert type(old) is fbmm.State
    sim.step(state, 10)
    sim.step(old, 10)
    np.testing.assert_array_equal(old.q, state.q)
