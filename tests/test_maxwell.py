"""A force element with memory, and its worked example Maxwell (docs/design.md §4, "Force elements"; §8).

References: the exact stress relaxation of a Maxwell element at a held extension (f(t) = f(0) e^{−t k/c}), the exact
discrete recurrence of the step written out for a slider, the closed-form solution of the continuous slider
(m ÿ = −k (y − x), c ẋ = k (y − x)) at a small step, the Python class against its native twin, and the State's
contract: copies and pickles continue bit for bit, an exception mid-step leaves the memory at the last completed
step, a restored memory of the wrong size is a named StateError.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from test_spring_damper import slider  # the slider: a cart of mass m on a prismatic joint x

import fbmm
from fbmm.errors import SimulationError, StateError
from fbmm.step_jacobian import StepLinearisation
from sims.scenario import load_scenario

ENGINES = ["native", "reference"]


class PythonMaxwell(fbmm.Maxwell):
    """The same law run through Python only: redefining compute_with_memory drops the native twin."""

    def compute_with_memory(self, model, data, q, v, t, dt, tau, memory, memory_next):  # type: ignore[no-untyped-def]
        super().compute_with_memory(model, data, q, v, t, dt, tau, memory, memory_next)


CLASSES = [fbmm.Maxwell, PythonMaxwell]


def strut(cls: type = fbmm.Maxwell, **kw: float) -> fbmm.Maxwell:
    """A Maxwell strut between the spatial robot's base and its third link."""
    args = {"k": 900.0, "c": 60.0, "rest": 0.4, "x0": 0.01} | kw
    return cls("base", [0.2, 0.1, 0.3], "link3", [0.0, 0.05, 0.1], name="strut", **args)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("cls", CLASSES)
def test_force_relaxes_exponentially_at_a_held_extension(engine: str, cls: type) -> None:
    """Both points fixed in the world: the spring's force relaxes as f(0) e^{−t k/c}, to 1e-12 of f(0)."""
    k, c, rest, dt = 500.0, 10.0, 0.25, 1e-3
    robot = slider()
    robot.add_force_element(cls("universe", [0.0, 0.0, 0.0], "world", [1.0, 0.0, 0.0], k, c, rest))
    sim = fbmm.Simulator(robot, dt=dt, engine=engine)
    result = sim.run(sim.reset(np.array([0.0]), np.array([0.0])), 0.2)
    exact = -k * (1.0 - rest) * np.exp(-result.t * k / c)
    # f = −k (e − x) with x → e: the difference of two numbers of size e, exact to ~1e-16 of f(0)
    np.testing.assert_allclose(result.arrays["force.maxwell.force"][:, 0], exact, rtol=1e-12,
                               atol=1e-12 * abs(exact[0]))
    np.testing.assert_array_equal(result.q, 0.0)  # no force reaches the robot


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("cls", CLASSES)
def test_slider_follows_the_exact_discrete_recurrence(engine: str, cls: type) -> None:
    """f = −k (q + 1 − L0 − x), semi-implicit Euler, x⁺ = e + (x − e) e^{−dt k/c}: the recurrence written out."""
    m, k, c, rest, dt, n = 2.0, 800.0, 20.0, 0.9, 1e-3, 400
    robot = slider(m)
    robot.add_force_element(cls("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], k, c, rest, x0=0.02))
    sim = fbmm.Simulator(robot, dt=dt, engine=engine)
    state = sim.reset(np.array([0.05]), np.array([0.0]))
    assert state.memory() == {"maxwell": {"damper_extension": 0.02}}
    q, v, x = 0.05, 0.0, 0.02
    for _ in range(n):
        sim.step(state, 1)
        e = q + 1.0 - rest
        v = v + dt * (-k * (e - x)) / m
        q = q + dt * v
        x = e + (x - e) * math.exp(-dt * k / c)
        assert state.q[0] == pytest.approx(q, rel=1e-12, abs=1e-14)
        assert state.v[0] == pytest.approx(v, rel=1e-12, abs=1e-12)
        assert state.element_memory[0] == pytest.approx(x, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("engine", ENGINES)
def test_slider_matches_the_closed_form_continuous_solution(engine: str) -> None:
    """At dt = 2e-5 the run is the solution of the linear system (e, ė, x) by its eigenvectors, to 1e-3 of e(0).

    The eigenvalues are 0 (the slider floats once the damper has relaxed) and −k/2c ± i·√(k/m − (k/2c)²).
    """
    m, k, c, rest, dt, duration = 2.0, 800.0, 50.0, 0.9, 2e-5, 0.25
    robot = slider(m)
    robot.add_force_element(fbmm.Maxwell("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], k, c, rest))
    result = fbmm.simulate(robot, np.array([0.05]), np.array([0.0]), duration=duration, dt=dt, record_every=250,
                           engine=engine)
    # z = (e, ė, x) with e = q + 1 − rest: ë = −(k/m)(e − x), ẋ = (k/c)(e − x)
    a = np.array([[0.0, 1.0, 0.0], [-k / m, 0.0, k / m], [k / c, 0.0, -k / c]])
    w, vecs = np.linalg.eig(a)
    z0 = np.array([0.05 + 1.0 - rest, 0.0, 0.0])
    coef = np.linalg.solve(vecs, z0)
    z = np.real((vecs[None, :, :] * (coef * np.exp(np.outer(result.t, w)))[:, None, :]).sum(axis=2))
    np.testing.assert_allclose(result.q[:, 0] + 1.0 - rest, z[:, 0], atol=1e-3 * z0[0])
    np.testing.assert_allclose(result.arrays["force.maxwell.damper_extension"][:, 0], z[:, 2], atol=1e-3 * z0[0])
    assert np.abs(z[:, 2]).max() > 0.1 * z0[0]  # the damper creeps: a plain spring would keep x = 0


def test_native_twin_equals_the_python_class_and_the_reference_engine() -> None:
    """The spatial robot with a Maxwell strut, passive, from a displaced state: native and reference to 1e-12."""
    runs = {}
    for engine, cls in (("native", fbmm.Maxwell), ("native", PythonMaxwell), ("reference", fbmm.Maxwell)):
        robot = fbmm.load_robot("spatial")
        robot.add_force_element(strut(cls))
        sim = fbmm.Simulator(robot, engine=engine)
        assert (getattr(sim._engine, "fast_step", None) is not None) == (engine == "native" and cls is fbmm.Maxwell)
        state = sim.reset(robot.q0, np.linspace(-0.2, 0.3, robot.nv))
        sim.step(state, 300)
        runs[engine, cls] = state.to_dict()
    ref = runs["reference", fbmm.Maxwell]
    for key, d in runs.items():
        for name in ("q", "v", "element_memory"):
            np.testing.assert_allclose(d[name], ref[name], rtol=1e-12, atol=1e-12, err_msg=f"{key} {name}")
    assert ref["element_memory"][0] != 0.01  # the damper moved


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("cls", CLASSES)
def test_a_snapshot_mid_run_continues_bit_for_bit(engine: str, cls: type) -> None:
    """SMIC + AVEE in contact with a Maxwell strut: a copy and a pickle taken mid-run continue as the run does."""
    sc = load_scenario("spatial", vibration="avee")
    sc.robot.add_force_element(strut(cls))
    sim = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                         engine=engine)
    state = sim.reset(sc.robot.static_equilibrium(sc.q0), sc.v0)
    sim.step(state, 150 if engine == "native" else 40)
    copied = state.copy()
    pickled = pickle.loads(pickle.dumps(state))
    other = sim.reset(sc.robot.static_equilibrium(sc.q0), sc.v0)  # a second state of the same simulator
    sim.step(other, 7)
    n = 200 if engine == "native" else 30
    for s in (state, copied, pickled):
        sim.step(s, n)
    for s in (copied, pickled):
        for name, value in state.to_dict().items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(s.to_dict()[name], value, err_msg=name)
    assert state.element_memory[0] != 0.01 and other.k == 7


@pytest.mark.parametrize("engine", ENGINES)
def test_python_maxwell_runs_the_native_kernels_as_the_twin(engine: str) -> None:
    """A Python-only Maxwell leaves the native controller kernels on and follows its twin's run to 1e-10."""
    def run(cls: type) -> np.ndarray:
        sc = load_scenario("spatial", vibration="avee")
        sc.robot.add_force_element(strut(cls))
        sim = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                             engine=engine)
        assert (getattr(sim._engine, "controller_kernel", None) is not None) == (engine == "native")
        state = sim.reset(sc.robot.static_equilibrium(sc.q0), sc.v0)
        sim.step(state, 300 if engine == "native" else 40)
        return np.r_[state.q, state.element_memory]

    np.testing.assert_allclose(run(PythonMaxwell), run(fbmm.Maxwell), rtol=0, atol=1e-10)


class FailingMaxwell(fbmm.Maxwell):
    """Raises at its ``fail_at``-th step call, after writing the next memory (a callback that fails half-way)."""

    calls = 0
    fail_at = -1

    def compute_with_memory(self, model, data, q, v, t, dt, tau, memory, memory_next):  # type: ignore[no-untyped-def]
        super().compute_with_memory(model, data, q, v, t, dt, tau, memory, memory_next)
        FailingMaxwell.calls += 1
        if FailingMaxwell.calls == FailingMaxwell.fail_at:
            raise RuntimeError("element failed")


@pytest.mark.parametrize("engine", ENGINES)
def test_an_exception_mid_step_leaves_the_memory_at_the_last_completed_step(engine: str) -> None:
    robot = slider()
    robot.add_force_element(FailingMaxwell("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], 800.0, 20.0, 0.9))
    sim = fbmm.Simulator(robot, engine=engine)
    clean = sim.reset(np.array([0.05]), np.array([0.0]))
    FailingMaxwell.calls, FailingMaxwell.fail_at = 0, -1
    sim.step(clean, 10)
    before = clean.to_dict()
    sim.step(clean, 20)
    state = sim.reset(np.array([0.05]), np.array([0.0]))
    FailingMaxwell.calls, FailingMaxwell.fail_at = 0, 11
    with pytest.raises(RuntimeError, match="element failed"):
        sim.step(state, 30)
    assert state.k == 10
    np.testing.assert_array_equal(state.element_memory, before["element_memory"])
    np.testing.assert_array_equal(state.q, before["q"])
    sim.step(state, 20)
    np.testing.assert_array_equal(state.element_memory, clean.element_memory)
    np.testing.assert_array_equal(state.v, clean.v)


class NaNMemory(fbmm.Maxwell):
    def compute_with_memory(self, model, data, q, v, t, dt, tau, memory, memory_next):  # type: ignore[no-untyped-def]
        super().compute_with_memory(model, data, q, v, t, dt, tau, memory, memory_next)
        if t >= 0.005:
            memory_next[0] = float("nan")


@pytest.mark.parametrize("engine", ENGINES)
def test_a_non_finite_memory_is_a_divergence_naming_it(engine: str) -> None:
    robot = slider()
    robot.add_force_element(NaNMemory("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], 800.0, 20.0, 0.9))
    sim = fbmm.Simulator(robot, engine=engine)
    with pytest.raises(fbmm.SimulationDiverged, match="in the memory 'maxwell.damper_extension'") as info:
        sim.run(sim.reset(np.array([0.05]), np.array([0.0])), 0.1)
    assert info.value.step == 6


@pytest.mark.parametrize("engine", ENGINES)
def test_a_restored_memory_of_another_size_is_a_state_error(engine: str) -> None:
    robot = slider()
    robot.add_force_element(fbmm.Maxwell("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], 800.0, 20.0, 0.9))
    sim = fbmm.Simulator(robot, engine=engine)
    state = sim.reset(np.array([0.05]), np.array([0.0]))
    d = state.__getstate__()
    d["core"]["element_memory"] = np.zeros(3)
    restored = fbmm.State.__new__(fbmm.State)
    restored.__setstate__(d)
    with pytest.raises(StateError, match=r"state.element_memory has shape \(3,\); this simulator's states have "
                                         r"shape \(1,\)"):
        sim.step(restored, 1)
    del d["core"]["element_memory"]  # a state pickled before elements had memory
    restored.__setstate__(d)
    with pytest.raises(StateError, match="state.element_memory"):
        sim.step(restored, 1)
    with pytest.raises((StateError, fbmm.ParameterError), match="element_memory"):
        state.element_memory = np.zeros(2)
    if engine == "native":
        with pytest.raises(StateError, match="state.element_memory = an array of 2 values; this state's has 1"):
            state.core.element_memory = np.zeros(2)


def test_the_state_holds_the_memory_not_the_element() -> None:
    """Two states of one simulator relax on their own; the element object keeps nothing between steps."""
    robot = slider()
    robot.add_force_element(fbmm.Maxwell("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], 800.0, 20.0, 0.9))
    sim = fbmm.Simulator(robot, engine="reference")
    a, b = sim.reset(np.array([0.05]), np.array([0.0])), sim.reset(np.array([-0.2]), np.array([0.0]))
    sim.step(a, 50)
    sim.step(b, 50)
    alone = sim.reset(np.array([0.05]), np.array([0.0]))
    sim.step(alone, 50)
    np.testing.assert_array_equal(a.element_memory, alone.element_memory)
    assert a.element_memory[0] > 0 > b.element_memory[0]
    assert a.layout.memory == (("maxwell", ("damper_extension",)),)


def test_the_element_declares_what_the_engine_needs() -> None:
    robot = slider(tag='<fbmm_maxwell name="m" link_a="world" xa="-1" ya="0" za="0" link_b="cart" xb="0" yb="0" '
                       'zb="0" k="800" c="20" rest="0.9" x0="0.01"/>')
    (el,) = robot.force_elements
    assert isinstance(el, fbmm.Maxwell) and (el.k, el.c, el.rest, el.x0) == (800.0, 20.0, 0.9, 0.01)
    assert el.memory_names() == ("damper_extension",) and el.memory_size == 1
    twin = el.to_native(robot.nv)
    assert type(twin).__name__ == "Maxwell" and twin.memory_size == 1 and list(twin.initial_memory) == [0.01]
    assert PythonMaxwell("universe", [0, 0, 0], "cart", [0, 0, 0], 1.0, 1.0).to_native(1) is None
    limits = fbmm.stability_estimate(robot, np.array([0.0]))
    assert limits["m"] == pytest.approx(2.0 / math.sqrt(800.0 / 2.0))  # 2/ω of the spring, m = 2 kg
    # outside a step (a controller's model, the equilibria) the element acts with its initial memory
    assert robot.passive_force(np.array([0.0]), np.array([0.0]))[0] == pytest.approx(-800.0 * (0.1 - 0.01))
    with pytest.raises(fbmm.ParameterError, match="'c'"):
        fbmm.Maxwell("universe", [0, 0, 0], "cart", [0, 0, 0], 1.0, 0.0)


def test_the_linearisation_refuses_an_element_with_memory() -> None:
    robot = slider()
    robot.add_force_element(fbmm.Maxwell("universe", [-1.0, 0.0, 0.0], "cart", [0.0, 0.0, 0.0], 800.0, 20.0, 0.9))
    with pytest.raises(SimulationError, match="does not support force elements with memory yet .'maxwell'"):
        StepLinearisation(fbmm.Simulator(robot).setup)


def test_a_batch_on_threads_steps_each_memory_as_alone() -> None:
    """fbmm.rollout gives each thread its own engine; every member's memory is its State's, as stepped alone."""
    robot = fbmm.load_robot("spatial")
    robot.add_force_element(strut())
    sim = fbmm.Simulator(robot)
    starts = [np.linspace(-0.2, 0.3, robot.nv) * s for s in (0.5, 1.0, -0.7)]
    batch = [sim.reset(robot.q0, v0) for v0 in starts]
    fbmm.rollout(sim, batch, 200, threads=2)
    for state, v0 in zip(batch, starts, strict=True):
        alone = sim.reset(robot.q0, v0)
        sim.step(alone, 200)
        np.testing.assert_array_equal(state.element_memory, alone.element_memory)
        np.testing.assert_array_equal(state.q, alone.q)
