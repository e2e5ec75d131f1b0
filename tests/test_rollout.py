"""fbmm.rollout: a batch on native threads equals stepping each member alone, bit for bit, at every thread count.

The reference is the member stepped alone by its own simulator (``sim.step`` / ``sim.run``); the physics of a
member is tested elsewhere against closed forms and the reference engine.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

import fbmm
import sims
from fbmm.errors import ParameterError, RolloutError, StateError


@pytest.fixture(scope="module")
def planar() -> sims.Scenario:
    return sims.load_scenario("planar", "avee")


def _members(sc: sims.Scenario, count: int) -> tuple[list[fbmm.Simulator], list[fbmm.State]]:
    """Members that differ: AVEE gains and seeds of sensor noise vary with the index (one simulator each)."""
    out_sims, out_states = [], []
    for i in range(count):
        case = sims.load_scenario(sc.name, "avee", K_eD=5.0 + i, noise_force=0.01, seed=i)
        sim = sims.simulator(case)
        out_sims.append(sim)
        out_states.append(sim.reset(case.q0, case.v0))
    return out_sims, out_states


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_a_batch_of_different_members_equals_each_member_alone(planar: sims.Scenario, threads: int) -> None:
    batch_sims, batch = _members(planar, 5)
    alone_sims, alone = _members(planar, 5)
    for sim, state in zip(alone_sims, alone, strict=True):
        sim.step(state, 1800)
    assert fbmm.rollout(batch_sims, batch, 1800, threads=threads) is None
    for a, b in zip(alone, batch, strict=True):
        assert b.k == 1800
        assert np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v)
        assert a.to_dict()["rng"] == b.to_dict()["rng"]


@pytest.mark.parametrize("threads", [1, 2])
def test_one_simulator_for_many_states_records_what_run_records(planar: sims.Scenario, threads: int) -> None:
    sim = sims.simulator(planar)
    starts = [sim.reset(planar.q0, planar.v0 + 0.01 * i) for i in range(4)]
    alone = [s.copy() for s in starts]
    results = fbmm.rollout(sim, starts, 600, threads=threads, record_every=10)
    assert results is not None and len(results) == 4
    for state, result in zip(alone, results, strict=True):
        expected = sim.run(state, 600 * sim.dt, record_every=10)
        assert result.meta["status"] == "ok"
        for name in ("t", "q", "v", "tau", "ee_force_sensor", "active.avee"):
            assert np.array_equal(getattr(result, name), getattr(expected, name)), name


def test_a_member_that_diverges_is_reported_and_the_others_finish(planar: sims.Scenario) -> None:
    good = sims.simulator(planar)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fbmm.StabilityWarning)
        stiff_case = sims.load_scenario("planar", "avee", wall_stiffness=1e9)
        stiff = sims.simulator(stiff_case)
        states = [good.reset(planar.q0, planar.v0), stiff.reset(stiff_case.q0, stiff_case.v0),
                  good.reset(planar.q0, planar.v0)]
    with pytest.raises(RolloutError, match=r"members \[1\]") as info:
        fbmm.rollout([good, stiff, good], states, 2500, threads=2, record_every=50)
    err = info.value
    assert set(err.errors) == {1} and isinstance(err.errors[1], fbmm.SimulationDiverged)
    assert err.results is not None and err.results[1].meta["status"] == "diverged"
    assert err.results[0].meta["status"] == "ok" and states[0].k == 2500 and states[2].k == 2500
    assert 0 < states[1].k < 2500


class _Raises(fbmm.Controller):
    def reset(self, robot: fbmm.Robot, measurement: Any) -> None:
        pass

    def __call__(self, t: float, measurement: Any) -> fbmm.Command:
        if t >= 0.05:
            raise RuntimeError("boom")
        return fbmm.Command(tau=np.zeros(len(measurement.v)))


def test_a_python_member_runs_and_its_exception_is_reported(planar: sims.Scenario) -> None:
    robot = fbmm.load_robot("planar")
    python = fbmm.Simulator(robot, controller=_Raises())
    native = sims.simulator(planar)
    states = [python.reset(), native.reset(planar.q0, planar.v0)]
    with pytest.raises(RolloutError) as info:
        fbmm.rollout([python, native], states, 200, threads=2)
    assert isinstance(info.value.errors[0], RuntimeError) and states[0].k == 50
    assert states[1].k == 200


def test_bad_batches_are_named_errors(planar: sims.Scenario) -> None:
    sim = sims.simulator(planar)
    state = sim.reset(planar.q0, planar.v0)
    with pytest.raises(ParameterError, match="'states'"):
        fbmm.rollout(sim, [], 10)
    with pytest.raises(ParameterError, match="'states'"):
        fbmm.rollout(sim, [state, state], 10)
    with pytest.raises(ParameterError, match="'threads'"):
        fbmm.rollout(sim, [state], 10, threads=0)
    with pytest.raises(ParameterError, match="'threads'"):
        fbmm.rollout(sim, [state], 10, threads=1.5)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="'sims'"):
        fbmm.rollout([sim, sim], [state], 10)
    with pytest.raises(ParameterError, match="'sims'"):
        fbmm.rollout(sims.simulator(planar, engine="reference"), [state], 10)
    other = fbmm.Simulator(fbmm.load_robot("spatial")).reset()
    with pytest.raises(fbmm.SimulationError, match="does not fit"):
        fbmm.rollout(sim, [other], 10)
    state.core.q  # noqa: B018
    d = state.__getstate__()
    d["core"]["k"] = -1
    bad = fbmm.State.__new__(fbmm.State)
    bad.__setstate__(d)
    with pytest.raises(StateError):
        fbmm.rollout(sim, [bad], 10)
