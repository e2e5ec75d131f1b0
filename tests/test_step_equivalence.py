"""The optimised simulator step equals a plain, unoptimised reference loop written here, to 1e-12.

The reference does every step the straightforward way (two kinematic passes, fresh arrays, no masks
reused), in the order docs/design.md §4 gives; the controller objects are the same, so any difference comes from the
simulator's bookkeeping.
"""

import numpy as np
import pinocchio as pin

import fbmm
import sims
from controllers.avee import avee_actuator

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def reference_run(scenario, n_steps):
    robot, surface = scenario.robot, scenario.surface
    model = robot.model
    data = model.createData()
    surface.bind(robot)
    (avee,) = avee_actuator(robot, [surface])
    avee.bind(robot)
    actuators = {**robot.actuators, "avee": avee}
    sensors = scenario.sensors
    frames = [robot.ee_frame_id] + [robot.frame_id(f) for f in robot.suspension_frames]
    sensor_state = sensors.initial_state(len(frames))
    alpha = sensors.filter_gain(scenario.dt)
    controller = scenario.controller
    q, v = scenario.q0.copy(), scenario.v0.copy()
    last_friction = np.zeros(3)
    qs = []
    for k in range(n_steps + 1):
        t = k * scenario.dt
        pin.forwardKinematics(model, data, q, v)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        tau = np.zeros(model.nv)
        for el in [*robot.force_elements, surface]:
            el.compute(model, data, q, v, t, tau)
        sensors.update(sensor_state, np.array([pin.getFrameVelocity(model, data, f, RF).linear for f in frames]),
                       scenario.dt, alpha)
        sensor_force = surface.values["force"] + last_friction + avee.values["force"][0] * avee.direction
        meas = sensors.measure(sensor_state, t, q, v, sensor_force, surface.in_contact, model,
                               (surface.values["force"] + last_friction)[None, :], [surface.in_contact])
        if k == 0:
            controller.reset(robot, meas)
        cmd = controller(t, meas)
        act = np.zeros(model.nv)
        act[robot.actuated] = cmd.tau[robot.actuated]
        tau = tau + act
        for name, a in actuators.items():
            a.set_command(cmd.active.get(name))
            a.compute(model, data, q, v, t, tau)
        acc = pin.aba(model, data, q, v, tau)
        last_friction = np.zeros(3)
        if surface.in_contact and surface.mu > 0:
            minv = pin.computeMinverse(model, data, q)
            minv = np.triu(minv) + np.triu(minv, 1).T
            f = surface.friction(v, acc, minv, scenario.dt)
            acc = acc + minv @ (surface.jacobian.T @ f)
            last_friction = f
        qs.append(q.copy())
        if k == n_steps:
            break
        v = v + scenario.dt * acc
        q = pin.integrate(model, q, v * scenario.dt)
    return np.array(qs)


def test_planar_with_friction_matches_reference():
    kw = {"duration": 1.9, "mu": 0.4, "noise_force": 0.02, "seed": 3}
    fast = sims.run(sims.load_scenario("planar", "avee", **kw))
    ref = reference_run(sims.load_scenario("planar", "avee", **kw), len(fast.t) - 1)
    assert fast.contact_normal_force.max() > 0
    assert np.max(np.abs(fast.q - ref)) < 1e-12


def test_spatial_matches_reference():
    kw = {"duration": 2.4}
    fast = sims.run(sims.load_scenario("spatial", "avee", **kw))
    ref = reference_run(sims.load_scenario("spatial", "avee", **kw), len(fast.t) - 1)
    assert fast.contact_normal_force.max() > 0
    assert np.max(np.abs(fast.q - ref)) < 1e-12


def test_record_every_keeps_the_same_samples():
    sc = sims.load_scenario("planar", "none", duration=0.5)
    full = sims.run(sc)
    sparse = fbmm.simulate(sc.robot, sc.q0, sc.v0, 0.5, sc.dt, sims.load_scenario("planar", "none").controller,
                           sc.surface, record_every=10)
    assert np.array_equal(sparse.t, full.t[::10])
    assert np.max(np.abs(sparse.q - full.q[::10])) < 1e-12
