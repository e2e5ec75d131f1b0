"""SMIC and the impedance baseline on a rigid-base planar arm, against independent references.

The planar robot's suspension joint ``y`` is made ``fixed`` (and its ``<fbmm_suspension>`` tag dropped), so
the controllers' rigid torque model *is* the plant and the only gap between the simulated error and the
target impedance ``M_m ë + B_m ė + K_m e = −K_f e_f`` is the time discretisation (semi-implicit Euler at
``dt``, the controller at every step). References:

* free space: the target ODE integrated with ``scipy.integrate.solve_ivp`` (rtol 1e-10);
* contact with a stiff roof: the closed-form steady state of the target plus the roof's spring law;
* reaching: the reaching law (eq. 9) ``ṡ = −k·sat(s/φ) − α s − β∫s`` integrated with ``solve_ivp``.

The robot has no flexible coordinate, so fbmm treats the vehicle's ``x`` as a third arm joint: the task is
then redundant (2-D task, 3 joints) and the null-space posture PD is exercised as well.
"""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fbmm
from controllers import SMIC, Impedance, SMICGains
from controllers.gains import paper_printed_K2
from fbmm.description import builtin_xacro, process_xacro
from fbmm.trajectory import Constant, ConstantForce

ROWS = [0, 2]  # the planar robot's task: world x and z
Q0 = np.array([0.0, 1.2, -1.6])  # vehicle x, theta1, theta2: elbow bent, away from singularities
STEP = np.array([0.03, 0.02])  # step of the desired EE position [m]
GAINS = SMICGains.default(2)  # M_m = 1, B_m = 40, K_m = 400, K_f = I, k = 0.5, alpha = 20, beta = 25, phi = 0.05
# Same target and reaching law, non-commuting F1, F2 and A: the printed and the corrected eq. (8) K2 differ.
COUPLED = dict(M_m=1.0, B_m=40.0, K_m=400.0, K_f=1.0, F1=[[5.0, 2.0], [0.0, 3.0]], F2=[[1.0, 0.5], [-0.3, 0.8]],
               A=[[-10.0, 3.0], [0.0, -6.0]], k=0.5, alpha=20.0, beta=25.0, phi=0.05)


@pytest.fixture(scope="module")
def rigid() -> fbmm.Robot:
    """The planar robot with the suspension joint ``y`` locked."""
    text = process_xacro(builtin_xacro("planar"))
    text, n_joint = re.subn(r'<joint name="y" type="prismatic">', '<joint name="y" type="fixed">', text)
    text, n_tag = re.subn(r"<fbmm_suspension[^>]*/>", "", text)
    assert (n_joint, n_tag) == (1, 1)
    robot = fbmm.Robot("planar_rigid", text)
    assert robot.q_names == ["x", "theta1", "theta2"]
    assert robot.flexible.size == 0 and not robot.actuators
    return robot


def target_solution(t: np.ndarray, e0: np.ndarray, forcing: np.ndarray) -> np.ndarray:
    """``e(t)`` of ``M_m ë + B_m ė + K_m e = forcing`` (constant), from rest at ``e0``, by solve_ivp."""
    m, b, k = GAINS.M_m, GAINS.B_m, GAINS.K_m

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        e, ed = y[:2], y[2:]
        return np.concatenate([ed, np.linalg.solve(m, forcing - b @ ed - k @ e)])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.concatenate([e0, np.zeros(2)]), t_eval=t, rtol=1e-10, atol=1e-13)
    assert sol.success
    return sol.y[:2].T


class PrintedK2Gains(SMICGains):
    """Negative control: the gain set with the paper's misprinted eq. (8) K2."""

    @functools.cached_property
    def K2(self) -> np.ndarray:  # type: ignore[override]  # noqa: N802 - the paper's name
        return paper_printed_K2(self.M_m, self.B_m, self.F1, self.F2, self.A)


def make(kind: str, trajectory: Constant, force: ConstantForce | None = None, **kwargs: object) -> SMIC | Impedance:
    if kind == "impedance":
        return Impedance.from_gains(trajectory, force, GAINS, task_rows=ROWS, **kwargs)  # type: ignore[arg-type]
    gains = {"smic": GAINS, "smic-coupled": SMICGains(2, **COUPLED),  # type: ignore[arg-type]
             "smic-printed-K2": PrintedK2Gains(2, **COUPLED)}[kind]  # type: ignore[arg-type]
    return SMIC(trajectory, force, gains, task_rows=ROWS, **kwargs)  # type: ignore[arg-type]


def step_error(robot: fbmm.Robot, kind: str, f_d: np.ndarray, dt: float) -> tuple[float, fbmm.Result]:
    """Largest deviation [m] of the logged EE error from the target ODE after a step, and the result."""
    p0 = robot.ee_position(Q0)[ROWS]
    ctrl = make(kind, Constant(p0 + STEP), ConstantForce(f_d))
    res = fbmm.simulate(robot, Q0, None, 1.0, dt, ctrl)
    e = res.arrays["info.e"]
    # The logged error is the true EE error (noise-free sensors, measured task feedback).
    np.testing.assert_allclose(e, res.ee_position[:, ROWS] - (p0 + STEP), rtol=0, atol=1e-12)
    # In free space the force error is e_f = 0 − F_d, so the target's right-hand side is +K_f F_d.
    np.testing.assert_array_equal(res.arrays["info.e_f"], np.broadcast_to(-f_d, e.shape))
    ref = target_solution(res.t, -STEP, GAINS.K_f @ f_d)
    return float(np.max(np.abs(e - ref))), res


@pytest.mark.parametrize("kind", ["smic", "smic-coupled", "impedance"])
@pytest.mark.parametrize("f_d", [np.zeros(2), np.array([0.0, 2.0])], ids=["F_d=0", "F_d=2N"])
def test_free_space_step_follows_target_impedance(rigid: fbmm.Robot, kind: str, f_d: np.ndarray) -> None:
    """The step response is the target's, to 1 % of the step; the residual is first order in dt.

    Measured (this machine): 1.80e-4 m (SMIC), 1.77e-4 m (SMIC with coupled F1, F2, A) and 1.87e-4 m
    (impedance) at dt = 1e-3, i.e. about 0.5 % of |step| = 36 mm, halving at dt = 5e-4. A first-order
    method's global error is about ``dt·max|ė|`` (≈ 2.6e-4 m here: max|ė| = |step|·ω_n/e ≈ 0.27 m/s),
    which the 1 % bound (3.6e-4 m) covers; the halving shows the residual is discretisation, not a
    modelling error.
    """
    tol = 0.01 * float(np.linalg.norm(STEP))
    err, res = step_error(rigid, kind, f_d, 1e-3)
    assert err < tol, f"{kind}: max |e − e_target| = {err:.3g} m > {tol:.3g} m"
    err_half, _ = step_error(rigid, kind, f_d, 5e-4)
    assert 0.4 < err_half / err < 0.6, f"not first order in dt: {err:.3g} m → {err_half:.3g} m"
    # Final value of the target: K_m e = K_f F_d.
    np.testing.assert_allclose(res.arrays["info.e"][-1], np.linalg.solve(GAINS.K_m, GAINS.K_f @ f_d), atol=1e-6)
    if kind != "impedance":
        s = res.arrays["info.s"]
        np.testing.assert_allclose(s[0], 0.0, atol=1e-12)  # Z starts on the sliding surface by default
        assert np.max(np.abs(s)) < 0.1 * GAINS.phi[0]  # and stays deep inside the boundary layer


def test_printed_K2_fails_the_same_check(rigid: fbmm.Robot) -> None:
    """Negative control: with the paper's printed K2 (and F2 ≠ I) the loop misses the target by > 2 %.

    Measured: 1.15e-3 m (3.2 % of the step) although s stays in the boundary layer — the check above
    would catch the erratum, not only gross failures.
    """
    err, res = step_error(rigid, "smic-printed-K2", np.zeros(2), 1e-3)
    assert np.max(np.abs(res.arrays["info.s"])) < GAINS.phi[0]
    assert err > 0.02 * float(np.linalg.norm(STEP)), err


@pytest.mark.parametrize("kind", ["smic", "smic-coupled", "impedance"])
def test_contact_steady_state(rigid: fbmm.Robot, kind: str) -> None:
    """Pressing on a roof (K_w = 1000 N/m, mu = 0): K_m e = −K_f e_f once settled, and the closed form.

    The roof is 1 cm above the start EE, the desired position 1 cm into it and F_d = 2 N along the
    pushing direction. With e = z − z_d and e_f = K_w (z − h) − F_d the target at rest gives
    z = (K_m z_d + K_w h + F_d) / (K_m + K_w): 4.29 mm into the roof, e_z = −5.71 mm, e_f = 2.29 N.
    Measured over t ≥ 1 s: |K_m e + K_f e_f| ≤ 7.7e-6 N (SMIC, its ∫s still converging; coupled gains
    similar), 2.2e-8 N (impedance); EE height within 4e-9 m of the closed form. Tolerances: 1e-4 N and 1e-6 m.
    """
    k_w, f_d = 1000.0, 2.0
    p0 = rigid.ee_position(Q0)
    h = p0[2] + 0.01
    z_d = h + 0.01
    roof = fbmm.PlaneContact([0.0, 0.0, h], [0.0, 0.0, -1.0], k_w, 0.0, 0.0, name="roof")
    ctrl = make(kind, Constant([p0[0], z_d]), ConstantForce([0.0, f_d]))
    res = fbmm.simulate(rigid, Q0, None, 1.5, 1e-3, ctrl, roof)
    settled = res.t >= 1.0
    assert np.all(res.contact_normal_force[settled] > 0.0)
    e, e_f = res.arrays["info.e"][settled], res.arrays["info.e_f"][settled]
    residual = e @ GAINS.K_m.T + e_f @ GAINS.K_f.T
    assert np.max(np.abs(residual)) < 1e-4, f"max |K_m e + K_f e_f| = {np.max(np.abs(residual)):.3g} N"
    k_m = GAINS.K_m[1, 1]
    z_ss = (k_m * z_d + k_w * h + f_d) / (k_m + k_w)
    np.testing.assert_allclose(res.ee_position[settled, 2], z_ss, rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.contact_normal_force[settled], k_w * (z_ss - h), rtol=0, atol=1e-3)
    np.testing.assert_allclose(e[:, 0], 0.0, atol=1e-6)  # no tangential force, no tangential error


def sat(x: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.clip(x / phi, -1.0, 1.0)


def test_sliding_variable_reaches_boundary_layer(rigid: fbmm.Robot) -> None:
    """From s(0) = ±0.3 m/s (z0 far off the surface), s follows the reaching law into |s| ≤ φ and stays.

    Reference: eq. (9) with its integral state, by solve_ivp (max_step 1 ms so the kink of sat is
    resolved). Measured: max |s − s_ref| = 1.3e-3 m/s (0.43 % of |s(0)|; tolerance 1 %), entry into the
    layer at 0.069 s in both (tolerance 5 ms), and |s| ≤ φ for the remaining 1.43 s.
    """
    g = GAINS
    s0 = np.array([0.3, -0.3])
    p0 = rigid.ee_position(Q0)[ROWS]
    # e = ė = 0 at the start, so s(0) = F2 z0 = z0.
    ctrl = make("smic", Constant(p0), z0=s0)
    res = fbmm.simulate(rigid, Q0, None, 1.5, 1e-3, ctrl)
    s = res.arrays["info.s"]

    def law(_t: float, y: np.ndarray) -> np.ndarray:
        sv, integral = y[:2], y[2:]
        return np.concatenate([-g.k * sat(sv, g.phi) - g.alpha * sv - g.beta * integral, sv])

    sol = solve_ivp(law, (0.0, res.t[-1]), np.concatenate([s0, np.zeros(2)]), t_eval=res.t, rtol=1e-10,
                    atol=1e-13, max_step=1e-3)
    assert sol.success
    s_ref = sol.y[:2].T
    assert np.max(np.abs(s - s_ref)) < 0.01 * 0.3
    inside = np.all(np.abs(s) <= g.phi, axis=1)
    inside_ref = np.all(np.abs(s_ref) <= g.phi, axis=1)
    k_in, k_in_ref = int(np.argmax(inside)), int(np.argmax(inside_ref))
    assert inside[k_in] and inside_ref[k_in_ref]
    # Without the integral term the entry time has a closed form, an upper bound here (β∫s helps):
    t_no_beta = np.log((0.3 + g.k[0] / g.alpha[0]) / (g.phi[0] + g.k[0] / g.alpha[0])) / g.alpha[0]
    assert res.t[k_in_ref] <= t_no_beta
    assert abs(res.t[k_in] - res.t[k_in_ref]) <= 5e-3, (res.t[k_in], res.t[k_in_ref])
    assert np.all(inside[k_in:]), "s left the boundary layer after reaching it"
