"""Base vibration about the quasi-static equilibrium, and deviation from the final pose, against references.

References: the planar suspension's equilibrium in closed form, ``y_eq = (f_z − m g)/k`` (the masses above the
spring, the roof's force on the EE); the spatial base's equilibrium from a force balance written in the test
(the tyre law by hand at the corners, gravity from Pinocchio, the surface's force as a constant load) solved with
``scipy.optimize.least_squares`` at every recorded sample — independent of ``Robot.static_equilibrium``, of the
library's tyre elements and of the metric's interpolation between its solves. (The minimum of the potential
energy over heave/roll/pitch is *not* the same configuration: holding the exponential coordinates of the drive
is another constraint than balancing the unactuated rows, ~1 µm apart here.)
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy import optimize

from fbmm.forces import Tyre
from sims.scenario import load_scenario


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.slow
def test_planar_vibration_about_the_closed_form_equilibrium() -> None:
    sc = load_scenario("planar", "avcb", duration=2.5)
    res = sc.run()
    p, g = sc.robot.params, 9.81
    t, y = res.t, res.q[:, 1]
    f_z = res.contact_force[:, 2]  # the roof's force on the EE (negative: it pushes down)
    y_eq = (f_z - (p["m_b"] + p["m1"] + p["m2"]) * g) / p["k"]
    after = t >= t[np.flatnonzero(res.contact_normal_force > 0)[0]]
    m = res.metrics()
    assert m["base_vibration_rms_after_contact_m"] == pytest.approx(_rms((y - y_eq)[after]), rel=1e-4)
    assert m["base_vibration_max_after_contact_m"] == pytest.approx(np.max(np.abs(y - y_eq)[after]), rel=1e-3)
    final = np.mean(y[t >= t[-1] - 0.25 - 1e-9])
    assert m["base_deviation_from_final_rms_after_contact_m"] == pytest.approx(_rms((y - final)[after]), rel=1e-12)
    # The contact load moves the equilibrium by f_z/k ≈ 1.1 mm: about the load-free equilibrium the "vibration"
    # would be mostly that offset.
    offset = np.mean(f_z[after]) / p["k"]
    assert abs(offset) > 2 * m["base_vibration_rms_after_contact_m"]


def _balance_equilibrium(robot, q: np.ndarray, f_ee: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, q_eq): heave/roll/pitch increments at which the unactuated rows of the static forces vanish.

    Written here from the physics, not from the library's elements: the tyre law K1·δ² + K2·δ at each corner
    (forward kinematics) through the corner's world-z Jacobian row, gravity from Pinocchio, the surface's force
    through the EE's translational Jacobian; solved with ``scipy.optimize.least_squares``.
    """
    model, data = robot.model, robot.model.createData()
    tyres = [el for el in robot.force_elements if isinstance(el, Tyre)]
    ee = robot.ee_frame_id
    rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def configuration(x: np.ndarray) -> np.ndarray:
        dv = np.zeros(model.nv)
        dv[2:5] = x
        return pin.integrate(model, q, dv)

    def residual(x: np.ndarray) -> np.ndarray:
        qq = configuration(x)
        pin.computeJointJacobians(model, data, qq)
        pin.updateFramePlacements(model, data)
        force = pin.computeGeneralizedGravity(model, data, qq).copy()
        for el in tyres:
            d = el.z0 - data.oMf[el.frame_id].translation[2]
            force -= pin.getFrameJacobian(model, data, el.frame_id, rf)[2] * (el.K1 * d * d + el.K2 * d)
        force -= pin.getFrameJacobian(model, data, ee, rf)[:3].T @ f_ee
        return force[2:5]  # heave, roll, pitch: the rows no actuator holds

    sol = optimize.least_squares(residual, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return sol.x, configuration(sol.x)


@pytest.mark.slow
def test_spatial_vibration_about_the_energy_minimum() -> None:
    sc = load_scenario("spatial", "none", duration=2.6)
    res = sc.run()
    robot = sc.robot
    model, data = robot.model, robot.model.createData()
    frames = [robot.frame_id(f) for f in robot.suspension_frames]
    t, q = res.t, res.q
    start = int(np.flatnonzero(res.contact_normal_force > 0)[0])

    def heights(qq: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, qq)
        return np.array([data.oMf[f].translation[2] for f in frames])

    actual = np.array([heights(qk) for qk in q[start:]])
    x = np.zeros(3)
    eq, heave_eq = [], []
    for k in range(start, len(t)):  # every sample, warm-started from the previous minimum
        x, q_eq = _balance_equilibrium(robot, q[k], res.contact_force[k], x)
        eq.append(heights(q_eq))
        heave_eq.append(q_eq[2])
    vib = actual - np.array(eq)
    m = res.metrics()
    want = _rms(np.sqrt(np.mean(vib**2, axis=1)))
    assert m["base_vibration_rms_after_contact_m"] == pytest.approx(want, rel=1e-4)
    assert m["base_heave_vibration_rms_after_contact_m"] == pytest.approx(_rms(q[start:, 2] - heave_eq), rel=1e-3)
    final = actual[t[start:] >= t[-1] - 0.25 - 1e-9].mean(axis=0)
    drift = _rms(np.sqrt(np.mean((actual - final) ** 2, axis=1)))
    assert m["base_deviation_from_final_rms_after_contact_m"] == pytest.approx(drift, rel=1e-12)


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_native_equilibria_of_a_run_agree_with_the_python_solver(name: str) -> None:
    # Robot.static_equilibria solves many nearby rows in C++, handing the Newton Jacobian from row to row; each row
    # must still be the root Robot.static_equilibrium (scipy.optimize.root, polished) finds for it alone, to rounding,
    # under the recorded surface force and without a load.
    sc = load_scenario(name, "avee", duration=2.4)
    res = sc.run()
    robot = sc.robot
    rows = np.unique(np.r_[np.arange(0, len(res.t), 40), len(res.t) - 1])
    for forces in (res.contact_force[rows], None):
        native = robot.static_equilibria(res.q[rows], forces)
        for k, i in enumerate(rows):
            load = None if forces is None else forces[k]
            ref = robot.static_equilibrium(res.q[i], ee_force=load)
            assert np.allclose(native[k], ref, rtol=0, atol=1e-10), (i, native[k] - ref)
    # the rows are the run's (arm moving, contact on and off): a rotated order gives the same roots
    perm = np.roll(rows, len(rows) // 2)
    again = robot.static_equilibria(res.q[perm], res.contact_force[perm])
    first = robot.static_equilibria(res.q[rows], res.contact_force[rows])
    assert np.allclose(np.roll(first, len(rows) // 2, axis=0), again, rtol=0, atol=1e-12)
    # far-apart rows (random arm poses and loads), where the hints of one row mislead the next
    rng = np.random.default_rng(7)
    arm = [i for i in range(robot.nv) if i not in set(robot.flexible) and i not in set(robot.base)]
    qs = np.repeat(res.q[-1:], 12, axis=0)
    qs[:, [robot.nq - robot.nv + i for i in arm]] += rng.uniform(-1.0, 1.0, (12, len(arm)))
    loads = rng.normal(0.0, 20.0, (12, 3))
    native = robot.static_equilibria(qs, loads)
    for k in range(len(qs)):
        assert np.allclose(native[k], robot.static_equilibrium(qs[k], ee_force=loads[k]), rtol=0, atol=1e-10)
