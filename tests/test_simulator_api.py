"""The stepping API: explicit states that copy, pickle and continue bit-identically; named controller errors.

The reference for every continuation test is one uninterrupted run of the same simulator: a state copied or
pickled mid-run (in contact, with friction, noisy sensors and a controller period of two steps) must give
the same samples bit for bit.
"""

from __future__ import annotations

import pickle
import threading
from typing import Any

import numpy as np
import pytest

import fbmm
import sims
from controllers.avee import avee_actuator
from fbmm.controller import Command, Measurement

ENGINES = fbmm.simulator.ENGINES
KEYS = ("q", "v", "a", "tau", "ee_force_sensor", "contact_friction", "active.avee", "info.s",
        "force.suspension_y.force")


def noisy_contact_scenario(**kw: Any) -> sims.Scenario:
    return sims.load_scenario("planar", "avee", duration=1.5, mu=0.3, noise_q=1e-5, noise_v=1e-4, noise_force=0.02,
                              noise_accel=0.05, control_period=2e-3, approach_start=0.1, approach_end=1.0, **kw)


def simulator(sc: sims.Scenario, engine: str) -> fbmm.Simulator:
    return fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt, sc.params["control_period"],
                          engine=engine)


@pytest.fixture(scope="module")
def planar() -> sims.Scenario:
    return noisy_contact_scenario()


@pytest.mark.parametrize("engine", ENGINES)
def test_simulate_is_reset_plus_run(planar: sims.Scenario, engine: str) -> None:
    a = sims.run(planar, engine=engine)
    sim = simulator(planar, engine)
    b = sim.run(sim.reset(planar.q0, planar.v0), planar.duration)
    assert a.contact_normal_force.max() > 0 and np.abs(a.contact_friction).max() > 0
    for key in KEYS:
        np.testing.assert_array_equal(a.arrays[key], b.arrays[key], err_msg=key)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("how", ["copy", "pickle"])
def test_snapshot_continues_bit_identically(planar: sims.Scenario, engine: str, how: str) -> None:
    sim = simulator(planar, engine)
    whole = sim.run(sim.reset(planar.q0, planar.v0), planar.duration)
    state = sim.reset(planar.q0, planar.v0)
    k_snap = 1201  # in contact, friction sliding, and not on a controller tick (k odd, period 2)
    sim.step(state, k_snap)
    assert state.k == k_snap and state.t == pytest.approx(k_snap * sim.dt)
    snap = state.copy() if how == "copy" else pickle.loads(pickle.dumps(state))
    rest = planar.duration - k_snap * sim.dt
    tail_original = sim.run(state, rest)
    tail_snapshot = sim.run(snap, rest)
    for key in KEYS:
        np.testing.assert_array_equal(tail_snapshot.arrays[key], whole.arrays[key][k_snap:], err_msg=key)
        np.testing.assert_array_equal(tail_original.arrays[key], whole.arrays[key][k_snap:], err_msg=key)
    np.testing.assert_array_equal(tail_snapshot.t, whole.t[k_snap:])


@pytest.mark.parametrize("engine", ENGINES)
def test_runs_chain_through_their_end_state(planar: sims.Scenario, engine: str) -> None:
    """A run leaves the state at its last sample (sensed); the next run continues without repeating a step."""
    sim = simulator(planar, engine)
    whole = sim.run(sim.reset(planar.q0, planar.v0), planar.duration)
    state = sim.reset(planar.q0, planar.v0)
    parts = [sim.run(state, d) for d in (0.6, 0.4, 0.5)]
    assert state.sensed and state.k == 1500
    for key in KEYS:
        chained = np.concatenate([parts[0].arrays[key]] + [p.arrays[key][1:] for p in parts[1:]])
        np.testing.assert_array_equal(chained, whole.arrays[key], err_msg=key)


@pytest.mark.parametrize("engine", ENGINES)
def test_two_states_step_alternately_through_one_simulator(engine: str) -> None:
    sc = noisy_contact_scenario(seed=5)
    sim = simulator(sc, engine)
    q_b = sc.q0.copy()
    q_b[2] += 0.05
    ref_a = sim.run(sim.reset(sc.q0), 1.2)
    ref_b = sim.run(sim.reset(q_b), 1.2)
    a, b = sim.reset(sc.q0), sim.reset(q_b)
    for _ in range(12):
        sim.step(a, 100)
        sim.step(b, 100)
    np.testing.assert_array_equal(a.q, ref_a.q[-1])
    np.testing.assert_array_equal(b.q, ref_b.q[-1])
    np.testing.assert_array_equal(a.v, ref_a.v[-1])


def test_state_fields_and_guards(planar: sims.Scenario) -> None:
    sim = simulator(planar, "reference")
    s = sim.reset(planar.q0, planar.v0)
    assert s.k == 0 and s.t == 0.0 and not s.controller_ready and s.controller is not planar.controller
    with pytest.raises(ValueError):
        s.q[0] = 1.0  # read-only view
    with pytest.raises(fbmm.ParameterError) as info:
        s.q = np.zeros(3)
    assert info.value.name == "state.q"
    sim.step(s, 3)
    assert s.controller_ready and set(s.active_command()) == {"avcb", "avee"}  # the robot's and the surface's
    other = fbmm.Simulator(fbmm.load_robot("spatial"))
    with pytest.raises(fbmm.SimulationError, match="does not fit"):
        other.step(s)
    with pytest.raises(fbmm.ParameterError) as info:
        sim.step(s, -1)
    assert info.value.name == "n"


class Returns:
    """A controller returning a fixed object."""

    def __init__(self, value: Any) -> None:
        self.value = value

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        pass

    def __call__(self, t: float, measurement: Measurement) -> Any:
        return self.value


@pytest.mark.parametrize(("value", "match"), [
    ([0.0, 0.0, 0.0, 0.0], r"Returns\(value=\[0\.0.*returned list.*expected a fbmm\.Command"),
    (Command(tau=np.zeros(3)), r"Command\.tau of shape \(3,\); expected \(4,\)"),
    (Command(tau="abc"), r"Command\.tau = str 'abc'; expected 4 numbers"),  # type: ignore[arg-type]
    (Command(tau=np.zeros(4), active={"jet": np.ones(1)}), r"commands actuator 'jet'.*expected actuators among"),
    (Command(tau=np.zeros(4), active={"avee": [1.0, 2.0]}), r"Command\.active\['avee'\].*expected 1 finite force"),
    (Command(tau=np.zeros(4), info=[1.0]), r"Command\.info"),  # type: ignore[arg-type]
])
@pytest.mark.parametrize("engine", ENGINES)
def test_bad_commands_name_the_controller(value: Any, match: str, engine: str) -> None:
    """At the first call (t = 0), on both engines: a ControllerError (also a SimulationError and a ParameterError)."""
    robot = fbmm.load_robot("planar")
    roof = fbmm.PlaneContact([0.0, 0.0, 2.0], [0.0, 0.0, -1.0], 1000.0)
    with pytest.raises(fbmm.ControllerError, match=match) as info:
        fbmm.simulate(robot, duration=0.01, controller=Returns(value), surface=roof, engine=engine,
                      actuators=avee_actuator(robot, [roof]))
    err = info.value
    assert isinstance(err, fbmm.SimulationError) and isinstance(err, fbmm.ParameterError)
    assert err.name == "controller" and err.controller.startswith("Returns(") and err.expected in str(err)


class NoRepr:
    """A controller with fields and no ``__repr__`` of its own."""

    def __init__(self) -> None:
        self.gain = 2.5
        self.rows = [0, 2]
        self.big = np.zeros(100)
        self._hidden = "x"

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.nv = robot.nv

    def __call__(self, t: float, measurement: Measurement) -> Command:
        return Command(tau=np.zeros(self.nv))


def test_a_controller_without_repr_is_recorded_by_class_and_fields(tmp_path: Any) -> None:
    robot = fbmm.load_robot("planar")
    res = fbmm.simulate(robot, duration=0.01, controller=NoRepr())
    assert res.meta["controller"] == "NoRepr(gain=2.5, rows=[0, 2], big=array(100,))"
    res.save(tmp_path / "r.npz")
    assert fbmm.load_result(tmp_path / "r.npz").meta["controller"] == res.meta["controller"]
    assert "0x" not in repr(fbmm.Simulator(robot, controller=NoRepr()))


@pytest.mark.parametrize(("controller", "missing"), [
    (lambda t, m: Command(tau=np.zeros(4)), "function <lambda> lacks reset(robot, measurement) (a plain function"),
    (type("OnlyReset", (), {"reset": lambda self, robot, m: None})(), "OnlyReset() lacks __call__(t, measurement)"),
    (object(), "object() lacks reset(robot, measurement) and __call__(t, measurement)"),
])
def test_controllers_lacking_the_protocol(controller: Any, missing: str) -> None:
    """Refused when the run is set up (simulate, Simulator), naming what is missing and what is expected."""
    robot = fbmm.load_robot("planar")
    for start in (lambda: fbmm.simulate(robot, duration=0.01, controller=controller),
                  lambda: fbmm.Simulator(robot, controller=controller)):
        with pytest.raises(fbmm.ControllerError) as info:
            start()
        msg = str(info.value)
        assert msg.startswith(f"controller {missing}"), msg
        assert "expected an object with reset(robot, measurement) and __call__(t, measurement)" in msg
        assert "0x" not in msg


def test_a_controller_passed_as_q0_is_named() -> None:
    """``simulate(robot, controller)`` (positional: that is ``q0``) names q0 and says where a controller goes."""
    robot = fbmm.load_robot("planar")
    with pytest.raises(fbmm.ParameterError) as info:
        fbmm.simulate(robot, NoRepr(), duration=0.01)  # type: ignore[arg-type]
    assert info.value.name == "q0"
    assert "a vector of 4 numbers (a controller goes in controller=" in str(info.value)
    with pytest.raises(fbmm.ParameterError, match="'v0' = str 'x'"):
        fbmm.simulate(robot, None, "x", duration=0.01)  # type: ignore[arg-type]


@pytest.mark.parametrize(("surface", "shown"), [({"z": 0.8}, "dict {'z': 0.8}"), ("roof", "str 'roof'"),
                                               ([1.0], "list [1.0]")])
def test_a_surface_of_the_wrong_type_is_quoted_whole(surface: Any, shown: str) -> None:
    robot = fbmm.load_robot("planar")
    with pytest.raises(fbmm.ParameterError) as info:
        fbmm.simulate(robot, duration=0.01, surface=surface)
    assert info.value.name == "surface" and f"'surface' = {shown} is invalid" in str(info.value)


def test_not_a_controller_is_refused_at_construction() -> None:
    robot = fbmm.load_robot("planar")

    def law(t: float, m: Measurement) -> Command:
        return Command(tau=np.zeros(4))

    with pytest.raises(fbmm.ParameterError, match="lacks reset") as info:
        fbmm.Simulator(robot, controller=law)  # type: ignore[arg-type]
    assert info.value.name == "controller"


@pytest.mark.parametrize("engine", ENGINES)
def test_runs_without_final_sample_tile_time(planar: sims.Scenario, engine: str) -> None:
    """final_sample=False records only the steps taken: consecutive runs concatenate with no repeated row."""
    sim = simulator(planar, engine)
    whole = sim.run(sim.reset(planar.q0, planar.v0), planar.duration)
    state = sim.reset(planar.q0, planar.v0)
    parts = [sim.run(state, d, final_sample=False) for d in (0.6, 0.4, 0.5)]
    assert not state.sensed and state.k == 1500
    for key in KEYS:
        np.testing.assert_array_equal(np.concatenate([p.arrays[key] for p in parts]), whole.arrays[key][:-1],
                                      err_msg=key)


def test_separate_native_simulators_run_in_parallel_threads() -> None:
    """The native loop releases the GIL; two simulators of the spatial scenario (native SMIC + AVEE kernels,
    friction) stepped in two threads at once give the samples each gives alone: they share no native scratch."""
    sc = sims.load_scenario("spatial", "avee", duration=10.0)  # ~0.1 s of native stepping each: the threads overlap
    sims_ = [simulator(sc, "native") for _ in range(2)]
    alone = [s.run(s.reset(sc.q0, sc.v0), sc.duration) for s in sims_]
    together: list[Any] = [None, None]

    def go(i: int) -> None:
        s = sims_[i]
        together[i] = s.run(s.reset(sc.q0, sc.v0), sc.duration)

    threads = [threading.Thread(target=go, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert alone[0].contact_normal_force.max() > 0
    for a, b in zip(alone, together, strict=True):
        for key in ("q", "v", "tau", "info.s", "contact_friction"):
            np.testing.assert_array_equal(a.arrays[key], b.arrays[key], err_msg=key)


# -- the run's actuators: the robot's, the caller's, the controller's (docs/design.md §4, "Sensors") -------------
def test_the_avee_controller_declares_its_actuator_and_the_sensor_reads_it():
    sc = sims.load_scenario("planar", "avee", duration=0.3)
    declared = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt)
    given = fbmm.Simulator(sc.robot, sc.surface, sc.controller, sc.sensors, sc.dt,
                           actuators=avee_actuator(sc.robot, [sc.surface]))
    for sim in (declared, given):
        act = sim.setup.actuators["avee"]
        assert sim.setup.sensed == [act] and act.gate is sim.setup.surfaces[0]  # the simulator's own surface
    a, b = (sim.run(sim.reset(sc.q0, sc.v0), 0.3) for sim in (declared, given))
    for key in ("q", "active.avee", "ee_force_sensor"):
        np.testing.assert_array_equal(a.arrays[key], b.arrays[key])
    smic_only = fbmm.Simulator(sc.robot, sc.surface, None, sc.sensors, sc.dt)
    assert "avee" not in smic_only.setup.actuators and smic_only.setup.sensed == []


def test_an_actuator_elsewhere_is_not_sensed_and_acts_on_the_simulators_surface():
    robot = fbmm.load_robot("planar")
    roof = fbmm.PlaneContact([0.0, 0.0, 2.0], [0.0, 0.0, -1.0], 1000.0, name="roof")
    push = fbmm.PointActuator(["base"], direction=[0.0, 0.0, 1.0], name="jet")
    gated = fbmm.PointActuator([robot.ee_frame], gate=roof, name="tool")
    sim = fbmm.Simulator(robot, roof, None, actuators=[push, gated])
    assert list(sim.setup.actuators)[-2:] == ["jet", "tool"]
    assert sim.setup.sensed == [sim.setup.actuators["tool"]]
    assert sim.setup.actuators["tool"].gate is sim.setup.surfaces[0] and gated.gate is roof  # the caller's untouched


@pytest.mark.parametrize(("actuators", "match"), [
    ("avee", r"parameter 'actuators'.*a sequence of fbmm\.Actuator"),
    ([fbmm.PointActuator(["base"], direction=[0, 0, 1], name="avcb")], r"names other than the robot's"),
    ([fbmm.PointActuator(["base"], gate=fbmm.PlaneContact([0, 0, 9], [0, 0, -1], 1.0, name="sky"), name="x")],
     r"gated on one of this run's surfaces \['roof'\] \(it is gated on 'sky'\)"),
])
def test_bad_actuators_are_named(actuators, match):
    robot = fbmm.load_robot("planar")
    roof = fbmm.PlaneContact([0.0, 0.0, 2.0], [0.0, 0.0, -1.0], 1000.0, name="roof")
    with pytest.raises(fbmm.ParameterError, match=match):
        fbmm.Simulator(robot, roof, None, actuators=actuators)


def test_a_result_records_the_actuators_its_robot_does_not_carry():
    sc = sims.load_scenario("planar", "avee", duration=0.05)
    res = sims.run(sc)
    (added,) = res.added_actuators()
    normal = sc.surface.normal.tolist()
    assert added == {"name": "avee", "frames": [sc.robot.ee_frame], "direction": normal, "gate": sc.surface.name}
    old = fbmm.Result(res.arrays, {k: v for k, v in res.meta.items() if k != "added_actuators"})
    assert old.added_actuators() == [added]  # a result of 0.2 ran with the AVEE actuator on its first surface
    bad = fbmm.Result(res.arrays, {**res.meta, "added_actuators": "avee"})
    with pytest.raises(fbmm.ResultFileError, match=r"meta\['added_actuators'\] is not a list of actuators"):
        bad.added_actuators()
