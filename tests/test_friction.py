"""Coulomb friction of PlaneContact (implicit, no regularisation) against Newton's law for a point mass.

The robot is a point mass m on prismatic joints (x, z) or (x, y, z) pressed on the floor z = 0 with a constant
downward push N, started at the static penetration δ0 = (N + m g)/K_w, so the normal force is f_n = N + m g
from the first step. Coulomb's law then says: a tangential push F with |F| > μ f_n slides with friction
exactly μ f_n against the slip and acceleration (|F| − μ f_n)/m; with |F| ≤ μ f_n the mass does not move.
"""

from __future__ import annotations

import numpy as np
import pytest

import fbmm
from fbmm.controller import Command, Measurement

pytestmark = pytest.mark.usefixtures("both_engines")  # every reference below holds for both engines

G = 9.81
M = 2.0
N = 30.0
K_W = 1e5
FN = N + M * G
MU = 0.5


def point_mass_urdf(axes: str) -> str:
    """A point mass of M kg on prismatic joints along the world axes ``axes`` (e.g. "xz"), EE frame at it."""
    vec = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}
    links = ['<link name="world"/>']
    joints = []
    parent = "world"
    for i, ax in enumerate(axes):
        child = "mass" if i == len(axes) - 1 else f"slider_{ax}"
        inertial = (f'<inertial><mass value="{M}"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/>'
                    '</inertial>') if child == "mass" else ""
        links.append(f'<link name="{child}">{inertial}</link>')
        joints.append(f'<joint name="{ax}" type="prismatic"><parent link="{parent}"/><child link="{child}"/>'
                      f'<axis xyz="{vec[ax]}"/><limit lower="-100" upper="100" effort="1e4" velocity="100"/>'
                      '</joint>')
        parent = child
    links.append('<link name="ee"/>')
    joints.append('<joint name="ee_joint" type="fixed"><parent link="mass"/><child link="ee"/></joint>')
    return f'<?xml version="1.0"?>\n<robot name="point_mass">{"".join(links + joints)}</robot>'


class Push:
    """Constant generalised force: tangential push ``f_t`` (world x[, y]) and N down."""

    def __init__(self, f_t: tuple[float, ...]) -> None:
        self.f_t = f_t

    def reset(self, robot: fbmm.Robot, measurement: Measurement) -> None:
        self.nv = robot.nv

    def __call__(self, t: float, measurement: Measurement) -> Command:
        tau = np.zeros(self.nv)
        tau[: len(self.f_t)] = self.f_t
        tau[-1] = -N
        return Command(tau=tau)


def run(axes: str, f_t: tuple[float, ...], mu: float = MU, v0: np.ndarray | None = None,
        duration: float = 1.0) -> tuple[fbmm.Robot, fbmm.Result]:
    robot = fbmm.Robot("point_mass", point_mass_urdf(axes))
    assert robot.q_names == list(axes)
    assert list(robot.actuated) == list(range(len(axes)))  # every joint is driven
    floor = fbmm.PlaneContact(point=[0, 0, 0], normal=[0, 0, 1], stiffness=K_W, damping=100.0, mu=mu)
    q0 = np.zeros(robot.nq)
    q0[-1] = -FN / K_W  # static penetration
    res = fbmm.simulate(robot, q0, v0, duration=duration, dt=1e-3, controller=Push(f_t), surface=floor)
    return robot, res


@pytest.mark.parametrize("push", [40.0, -40.0])
def test_sliding_friction_is_mu_fn_and_acceleration_is_newton(push: float) -> None:
    _, res = run("xz", (push,))
    np.testing.assert_allclose(res.contact_normal_force, FN, rtol=1e-12)
    fric = res.contact_friction
    np.testing.assert_allclose(fric[:, 0], -np.sign(push) * MU * FN, rtol=1e-12)
    np.testing.assert_allclose(fric[:, 1:], 0.0, atol=1e-12)
    a_ref = np.sign(push) * (abs(push) - MU * FN) / M
    np.testing.assert_allclose(res.a[:, 0], a_ref, rtol=1e-10)
    np.testing.assert_allclose(res.v[:, 0], a_ref * res.t, rtol=1e-9, atol=1e-12)  # Euler is exact here
    # x_k = a dt² k(k+1)/2 for semi-implicit Euler, i.e. ½ a t² + ½ a t dt
    np.testing.assert_allclose(res.q[:, 0], 0.5 * a_ref * res.t * (res.t + 1e-3), rtol=1e-9, atol=1e-12)
    assert np.all(res.arrays["force.contact.sticking"] == 0.0)


def test_sliding_in_the_plane_opposes_the_slip_direction() -> None:
    """x, y, z point mass: friction is anti-parallel to the (diagonal) slip, magnitude μ f_n."""
    push = np.array([24.0, 32.0])  # |F| = 40 N along (0.6, 0.8)
    _, res = run("xyz", tuple(push))
    fric = res.contact_friction
    np.testing.assert_allclose(np.linalg.norm(fric, axis=1), MU * FN, rtol=1e-12)
    np.testing.assert_allclose(fric[:, :2], -np.outer(np.ones(len(res)), push / 40.0) * MU * FN, rtol=1e-12)
    a_ref = (40.0 - MU * FN) / M * push / 40.0
    np.testing.assert_allclose(res.a[:, :2], np.outer(np.ones(len(res)), a_ref), rtol=1e-10)


@pytest.mark.parametrize(("axes", "push"), [("xz", (20.0,)), ("xz", (-24.8,)), ("xyz", (12.0, -16.0))])
def test_push_below_the_cone_does_not_slip(axes: str, push: tuple[float, ...]) -> None:
    assert np.linalg.norm(push) < MU * FN  # 24.81 N
    _, res = run(axes, push)
    tangential = len(push)
    assert np.max(np.abs(res.v[:, :tangential])) < 1e-14  # m/s: no creep (the rounding level of a = F/m − F/m)
    assert np.max(np.abs(res.q[:, :tangential])) < 1e-12  # m over 1 s
    # static friction balances the push exactly, inside the cone
    np.testing.assert_allclose(res.contact_friction[:, :tangential], -np.outer(np.ones(len(res)), push),
                               rtol=1e-12)
    assert np.all(res.arrays["force.contact.sticking"] == 1.0)


def test_sliding_mass_stops_and_then_sticks() -> None:
    """Initial slip 1 m/s, no push: decelerates at μ f_n / m, stops at t* = m v0 / (μ f_n), then stays put."""
    v0 = np.array([1.0, 0.0])
    _, res = run("xz", (0.0,), v0=v0)
    t_stop = M * 1.0 / (MU * FN)  # 0.0806 s
    decel = MU * FN / M
    sliding = res.t < t_stop - 2e-3
    np.testing.assert_allclose(res.contact_friction[sliding, 0], -MU * FN, rtol=1e-12)
    np.testing.assert_allclose(res.v[sliding, 0], 1.0 - decel * res.t[sliding], rtol=1e-9)
    stopped = res.t > t_stop + 2e-3
    assert np.max(np.abs(res.v[stopped, 0])) < 1e-14
    assert np.ptp(res.q[stopped, 0]) < 1e-14
    assert np.all(res.arrays["force.contact.sticking"][stopped] == 1.0)
    assert np.all(res.arrays["force.contact.sticking"][sliding] == 0.0)
    # stopping distance v0²/(2 decel) up to the O(dt) of the scheme
    assert res.q[-1, 0] == pytest.approx(1.0 / (2 * decel), abs=1.0 * 1e-3)


def test_frictionless_surface() -> None:
    _, res = run("xz", (10.0,), mu=0.0)
    assert np.all(res.contact_friction == 0.0)
    np.testing.assert_allclose(res.a[:, 0], 10.0 / M, rtol=1e-12)
    np.testing.assert_allclose(res.contact_normal_force, FN, rtol=1e-12)


# --- two simultaneous contacts, solved jointly -------------------------------------------------------------------
EPS = 1e-3  # penetration into each wall [m]
N_WALL = K_W * EPS  # normal force of each wall [N]


def between_walls(mu_left: float, mu_right: float, duration: float = 1.0) -> fbmm.Result:
    """The point mass (x, y, z) squeezed between two vertical walls, x = +EPS (normal +x) and x = −EPS (normal −x).

    At x = 0 each wall is penetrated by EPS, the two normal forces K_w·EPS cancel, and gravity (−z) is tangential
    to both: statics says the mass stays put iff m g ≤ (μ_l + μ_r)·K_w·EPS, and otherwise slides down with
    friction μ_l N + μ_r N and acceleration g − (μ_l + μ_r) N / m.
    """
    robot = fbmm.Robot("point_mass", point_mass_urdf("xyz"))
    left = fbmm.PlaneContact([EPS, 0, 0], [1, 0, 0], stiffness=K_W, mu=mu_left, name="left")
    right = fbmm.PlaneContact([-EPS, 0, 0], [-1, 0, 0], stiffness=K_W, mu=mu_right, name="right")
    return fbmm.simulate(robot, np.zeros(3), None, duration=duration, dt=1e-3, surface=[left, right])


@pytest.mark.parametrize(("mu_l", "mu_r"), [(0.15, 0.05), (0.25, 0.0), (0.1, 0.1)])
def test_two_walls_hold_the_mass_when_their_cones_together_can(mu_l: float, mu_r: float) -> None:
    assert M * G <= (mu_l + mu_r) * N_WALL  # 19.62 N against 20, 25, 20 N
    res = between_walls(mu_l, mu_r)
    assert np.max(np.abs(res.v)) < 1e-14
    assert np.max(np.abs(res.q)) < 1e-12
    fl, fr = res.arrays["contact.left.friction"], res.arrays["contact.right.friction"]
    np.testing.assert_allclose(fl[:, 2] + fr[:, 2], M * G, rtol=1e-12)  # static friction carries the weight
    assert np.all(np.linalg.norm(fl, axis=1) <= mu_l * N_WALL * (1 + 1e-12))
    assert np.all(np.linalg.norm(fr, axis=1) <= mu_r * N_WALL * (1 + 1e-12) + 1e-300)
    np.testing.assert_allclose(res.arrays["contact.left.normal_force"], N_WALL, rtol=1e-12)
    assert np.all(res.arrays["contact.left.sticking"] == 1.0)


@pytest.mark.parametrize(("mu_l", "mu_r"), [(0.12, 0.05), (0.15, 0.0), (0.0, 0.09)])
def test_two_walls_let_the_mass_slide_with_both_cones_saturated(mu_l: float, mu_r: float) -> None:
    holding = (mu_l + mu_r) * N_WALL
    assert holding < M * G  # 17, 15, 9 N against 19.62 N
    res = between_walls(mu_l, mu_r)
    fl, fr = res.arrays["contact.left.friction"], res.arrays["contact.right.friction"]
    np.testing.assert_allclose(fl[:, 2], mu_l * N_WALL, rtol=1e-12)
    np.testing.assert_allclose(fr[:, 2], mu_r * N_WALL, rtol=1e-12)
    a = G - holding / M
    np.testing.assert_allclose(res.a[:, 2], -a, rtol=1e-10)
    # z_k = −a dt² k(k+1)/2 for semi-implicit Euler under constant acceleration
    np.testing.assert_allclose(res.q[:, 2], -0.5 * a * res.t * (res.t + 1e-3), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(res.q[:, :2], 0.0, atol=1e-15)
