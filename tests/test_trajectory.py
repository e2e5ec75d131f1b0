"""Desired trajectories and force profiles: derivatives vs finite differences, endpoints, continuity, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbmm.errors import ParameterError
from fbmm.trajectory import (
    Circle,
    Constant,
    ConstantForce,
    ForceRamp,
    Jumps,
    Line,
    MinimumJerk,
    Piecewise,
    Trajectory,
)

# Finite-difference steps and tolerances. Central first difference: truncation h²·|p'''|/6 ≈ 1e-10·|p'''|,
# round-off eps·|p|/h ≈ 1e-11·|p|. Second difference with h2 = 1e-4: truncation h2²·|p''''|/12 ≈ 1e-9·|p''''|,
# round-off 4·eps·|p|/h2² ≈ 1e-8·|p|. The tolerances below leave a margin of ~10-100 over these.
H1 = 1e-5
H2 = 1e-4
TOL_V = 1e-6  # [m/s]
TOL_A = 5e-5  # [m/s²]


def _fd_check(traj: Trajectory, times: np.ndarray) -> None:
    for t in times:
        p, v, a = traj(float(t))
        p_plus, _, _ = traj(float(t) + H1)
        p_minus, _, _ = traj(float(t) - H1)
        np.testing.assert_allclose(v, (p_plus - p_minus) / (2 * H1), rtol=0, atol=TOL_V, err_msg=f"v at t={t}")
        p_plus, _, _ = traj(float(t) + H2)
        p_minus, _, _ = traj(float(t) - H2)
        np.testing.assert_allclose(a, (p_plus - 2 * p + p_minus) / H2**2, rtol=0, atol=TOL_A,
                                   err_msg=f"a at t={t}")


def _random_times(rng: np.random.Generator, lo: float, hi: float, breaks: list[float], n: int = 60) -> np.ndarray:
    """Random times in [lo, hi] at least 1e-3 s away from the breakpoints (where higher derivatives jump)."""
    t = rng.uniform(lo, hi, 4 * n)
    keep = np.all(np.abs(t[:, None] - np.array(breaks)[None, :]) > 1e-3, axis=1)
    return t[keep][:n]


def _all_trajectories() -> dict[str, Trajectory]:
    return {
        "constant": Constant([0.1, 0.8]),
        "minjerk2": MinimumJerk([0.0, 0.5], [0.4, 0.8], 0.5, 1.7),
        "minjerk3": MinimumJerk([0.0, 0.5, 1.0], [0.4, -0.8, 2.0], 0.0, 2.0),
        "line": Line([0.2, 0.8], [0.3, 0.0], 1.0, 3.0),
        "line_ramp": Line([0.2, 0.0, 0.8], [0.3, -0.1, 0.0], 1.0, 3.0, ramp=0.4),
        "line_open": Line([0.2, 0.8], [0.3, 0.0], 1.0, ramp=0.3),
        "circle": Circle([1.0, 0.0, 2.0], 0.5, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 2.0, 1.0, phase=0.3),
        "circle_ramp": Circle([1.0, 0.0, 2.0], 0.5, [1.0, 1.0, 0.0], [0.0, 1.0, 1.0], 2.0, 1.0, ramp=0.5),
        "circle2d": Circle([0.5, 0.8], 0.2, [1.0, 0.0], [0.0, 1.0], 1.5, 0.0, ramp=0.3),
        "piecewise": Piecewise([(0.0, MinimumJerk([0.0, 0.5], [0.3, 0.8], 0.0, 1.0)),
                                (1.5, Line([0.3, 0.8], [0.2, 0.0], 1.5, ramp=0.2))]),
    }


_BREAKS = {
    "constant": [],
    "minjerk2": [0.5, 1.7],
    "minjerk3": [0.0, 2.0],
    "line": [1.0, 3.0],
    "line_ramp": [1.0, 1.4, 2.6, 3.0],
    "line_open": [1.0, 1.3],
    "circle": [1.0],
    "circle_ramp": [1.0, 1.5],
    "circle2d": [0.0, 0.3],
    "piecewise": [0.0, 1.0, 1.5, 1.7],
}


@pytest.mark.parametrize("name", sorted(_BREAKS))
def test_derivatives_match_finite_differences(name: str) -> None:
    rng = np.random.default_rng(sum(map(ord, name)))  # seeded per case, independent of PYTHONHASHSEED
    traj = _all_trajectories()[name]
    _fd_check(traj, _random_times(rng, -0.5, 4.0, _BREAKS[name]))


@pytest.mark.parametrize("name", sorted(_BREAKS))
def test_shapes_fresh_arrays_and_sample(name: str) -> None:
    traj = _all_trajectories()[name]
    p, v, a = traj.evaluate(1.234)
    for x in (p, v, a):
        assert x.shape == (traj.dim,)
        assert x.dtype == np.float64
        assert x.flags.writeable
    p[:] = 1e9  # mutating a result must not change the trajectory
    assert not np.allclose(traj(1.234)[0], 1e9)
    times = np.linspace(0.0, 3.0, 7)
    P, V, A = traj.sample(times)
    assert P.shape == V.shape == A.shape == (7, traj.dim)
    np.testing.assert_array_equal(P[3], traj(float(times[3]))[0])


# --------------------------------------------------------------------------------------------------------------
# MinimumJerk


def test_minimum_jerk_endpoints_and_midpoint() -> None:
    p0, p1 = np.array([0.0, 0.5, 1.0]), np.array([0.4, -0.8, 2.0])
    mj = MinimumJerk(p0, p1, 1.0, 3.0)
    for t, want in ((0.0, p0), (1.0, p0), (3.0, p1), (10.0, p1)):
        p, v, a = mj(t)
        np.testing.assert_allclose(p, want, atol=1e-15)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-15)
    p, v, a = mj(2.0)
    np.testing.assert_allclose(p, 0.5 * (p0 + p1), atol=1e-15)
    np.testing.assert_allclose(v, 1.875 * (p1 - p0) / 2.0, rtol=1e-14)  # peak speed of the quintic
    np.testing.assert_allclose(a, 0.0, atol=1e-13)


@pytest.mark.parametrize("t_switch", [1.0, 3.0])
def test_minimum_jerk_continuity_at_ends(t_switch: float) -> None:
    mj = MinimumJerk([0.0, 0.5], [0.4, 0.8], 1.0, 3.0)
    eps = 1e-7
    before, after = mj(t_switch - eps), mj(t_switch + eps)
    # p, v, a continuous: jumps vanish with eps (p ~ eps³, v ~ eps², a ~ eps for a quintic with zero v, a at ends)
    np.testing.assert_allclose(before[0], after[0], atol=1e-15)
    np.testing.assert_allclose(before[1], after[1], atol=1e-12)
    np.testing.assert_allclose(before[2], after[2], atol=1e-5)


# --------------------------------------------------------------------------------------------------------------
# Line


def test_line_holds_before_and_after() -> None:
    line = Line([0.2, 0.8], [0.3, 0.0], 1.0, 3.0)
    p, v, a = line(0.5)
    np.testing.assert_array_equal(p, [0.2, 0.8])
    np.testing.assert_array_equal(v, [0.0, 0.0])
    p, v, a = line(2.0)
    np.testing.assert_allclose(p, [0.5, 0.8], atol=1e-15)
    np.testing.assert_array_equal(v, [0.3, 0.0])
    np.testing.assert_array_equal(a, [0.0, 0.0])
    p, v, _ = line(5.0)
    np.testing.assert_allclose(p, [0.8, 0.8], atol=1e-15)
    np.testing.assert_array_equal(v, [0.0, 0.0])
    # open-ended: keeps going
    np.testing.assert_allclose(Line([0.0], [2.0], 0.0)(10.0)[0], [20.0])


def test_line_ramp_is_continuous_and_lags_by_half_the_ramp() -> None:
    line = Line([0.0, 0.0], [1.0, 0.5], 1.0, 4.0, ramp=0.5)
    for tb in (1.0, 1.5, 3.5, 4.0):
        lo, hi = line(tb - 1e-9), line(tb + 1e-9)
        for i in range(3):
            np.testing.assert_allclose(lo[i], hi[i], atol=1e-6)
    p, v, a = line(2.5)  # cruising
    np.testing.assert_allclose(p, np.array([1.0, 0.5]) * (2.5 - 1.0 - 0.25), rtol=1e-14)
    np.testing.assert_allclose(v, [1.0, 0.5], rtol=1e-14)
    np.testing.assert_allclose(a, [0.0, 0.0], atol=1e-15)
    p, v, _ = line(9.0)
    np.testing.assert_allclose(p, np.array([1.0, 0.5]) * (3.0 - 0.5), rtol=1e-14)
    np.testing.assert_array_equal(v, [0.0, 0.0])


# --------------------------------------------------------------------------------------------------------------
# Circle


def test_circle_radius_invariant_and_speed_after_ramp() -> None:
    R, period = 0.5, 2.0
    c = Circle([1.0, 0.0, 2.0], R, [1.0, 1.0, 0.0], [0.0, 1.0, 1.0], period, 1.0, phase=0.7, ramp=0.6)
    u, v = c.axis_u, c.axis_v
    assert float(u @ v) == pytest.approx(0.0, abs=1e-15)
    assert np.linalg.norm(u) == pytest.approx(1.0) and np.linalg.norm(v) == pytest.approx(1.0)
    normal = np.cross(u, v)
    for t in np.linspace(-1.0, 6.0, 141):
        p, vel, acc = c(float(t))
        r = p - c.centre
        assert np.linalg.norm(r) == pytest.approx(R, rel=1e-13)
        assert float(r @ normal) == pytest.approx(0.0, abs=1e-14)  # stays in the plane
        assert float(r @ vel) == pytest.approx(0.0, abs=1e-13)  # tangent
        if t >= 1.6:
            assert np.linalg.norm(vel) == pytest.approx(2 * math.pi * R / period, rel=1e-13)
            # uniform circular motion: centripetal acceleration v²/R towards the centre
            np.testing.assert_allclose(acc, -(2 * math.pi / period) ** 2 * r, atol=1e-12)
    assert c.speed == pytest.approx(2 * math.pi * R / period)


def test_circle_start_phase_and_ramp_lag() -> None:
    c = Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], 4.0, 2.0, phase=0.5)
    p, v, _ = c(0.0)
    np.testing.assert_allclose(p, [math.cos(0.5), math.sin(0.5)], atol=1e-15)
    np.testing.assert_array_equal(v, [0.0, 0.0])
    p, _, _ = c(3.0)  # a quarter period later
    np.testing.assert_allclose(p, [math.cos(0.5 + math.pi / 2), math.sin(0.5 + math.pi / 2)], atol=1e-14)
    cr = Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], 4.0, 2.0, phase=0.5, ramp=1.0)
    p, _, _ = cr(4.0)  # φ = phase + ω (t − t0 − ramp/2)
    phi = 0.5 + (2 * math.pi / 4.0) * (4.0 - 2.0 - 0.5)
    np.testing.assert_allclose(p, [math.cos(phi), math.sin(phi)], atol=1e-14)
    # with the ramp, velocity and acceleration are continuous at t0 and t0 + ramp
    for tb in (2.0, 3.0):
        lo, hi = cr(tb - 1e-9), cr(tb + 1e-9)
        np.testing.assert_allclose(lo[1], hi[1], atol=1e-7)
        np.testing.assert_allclose(lo[2], hi[2], atol=1e-6)


def test_circle_axes_are_orthonormalised() -> None:
    c = Circle([0.0, 0.0, 0.0], 1.0, [2.0, 0.0, 0.0], [1.0, 3.0, 0.0], 1.0, 0.0)
    np.testing.assert_allclose(c.axis_u, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(c.axis_v, [0.0, 1.0, 0.0])
    assert not c.axis_u.flags.writeable


# --------------------------------------------------------------------------------------------------------------
# Piecewise


def test_piecewise_switches_and_reports_jumps() -> None:
    a = MinimumJerk([0.0, 0.5], [0.3, 0.8], 0.0, 1.0)
    b = Line([0.3, 0.8], [0.2, 0.0], 1.5)
    pw = Piecewise([(0.0, a), (1.5, b)])
    np.testing.assert_array_equal(pw(-1.0)[0], a(-1.0)[0])  # the first segment is used before its start
    np.testing.assert_array_equal(pw(1.2)[0], a(1.2)[0])
    np.testing.assert_array_equal(pw(1.5)[1], b(1.5)[1])  # the new segment from its start time on
    np.testing.assert_array_equal(pw(2.0)[0], b(2.0)[0])
    jumps = pw.max_jump()
    assert isinstance(jumps, Jumps)
    assert jumps.position == pytest.approx(0.0, abs=1e-15)
    assert jumps.velocity == pytest.approx(0.0, abs=1e-15)  # Line without ramp starts with v = 0 at t0 ...
    c = Line([0.3, 0.9], [0.2, 0.0], 1.0)
    bad = Piecewise([(0.0, a), (1.5, c)])  # ... but this one is already moving and offset by 0.1 m
    jumps = bad.max_jump()
    assert jumps.position == pytest.approx(math.hypot(0.1, 0.1), rel=1e-12)
    assert jumps.velocity == pytest.approx(0.2, rel=1e-12)
    assert Piecewise([(0.0, a)]).max_jump() == Jumps(0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------------------------
# force profiles


def test_force_profiles() -> None:
    f = ConstantForce([0.0, 2.25])
    np.testing.assert_array_equal(f(3.0), [0.0, 2.25])
    assert f.dim == 2
    ramp = ForceRamp([0.0, 0.0, 0.0], [0.0, 0.0, 2.5], 1.0, 2.0)
    np.testing.assert_array_equal(ramp(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(ramp(1.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(ramp(1.5), [0.0, 0.0, 1.25], rtol=1e-14)
    np.testing.assert_array_equal(ramp(2.0), [0.0, 0.0, 2.5])
    np.testing.assert_array_equal(ramp(7.0), [0.0, 0.0, 2.5])
    # smooth: zero slope at both ends (minimum-jerk shape), monotone in between
    h = 1e-6
    assert abs(ramp(1.0 + h)[2] - ramp(1.0)[2]) < 1e-12
    assert abs(ramp(2.0)[2] - ramp(2.0 - h)[2]) < 1e-12
    samples = ramp.sample(np.linspace(1.0, 2.0, 101))[:, 2]
    assert samples.shape == (101,)
    assert np.all(np.diff(samples) >= 0.0)


# --------------------------------------------------------------------------------------------------------------
# error paths


@pytest.mark.parametrize(
    ("name", "make"),
    [
        ("p", lambda: Constant([0.0, np.nan])),
        ("p", lambda: Constant([])),
        ("p", lambda: Constant([[0.0, 1.0]])),
        ("p", lambda: Constant("xy")),
        ("p1", lambda: MinimumJerk([0.0, 0.0], [1.0, 1.0, 1.0], 0.0, 1.0)),
        ("t1", lambda: MinimumJerk([0.0, 0.0], [1.0, 1.0], 1.0, 1.0)),
        ("t1", lambda: MinimumJerk([0.0, 0.0], [1.0, 1.0], 1.0, 0.5)),
        ("t0", lambda: MinimumJerk([0.0, 0.0], [1.0, 1.0], np.inf, 1.0)),
        ("t0", lambda: MinimumJerk([0.0, 0.0], [1.0, 1.0], None, 1.0)),
        ("velocity", lambda: Line([0.0, 0.0], [1.0], 0.0)),
        ("t1", lambda: Line([0.0, 0.0], [1.0, 0.0], 1.0, 0.5)),
        ("t1", lambda: Line([0.0, 0.0], [1.0, 0.0], 1.0, 1.5, ramp=0.3)),
        ("ramp", lambda: Line([0.0, 0.0], [1.0, 0.0], 1.0, ramp=-0.1)),
        ("centre", lambda: Circle([0.0], 1.0, [1.0], [1.0], 1.0, 0.0)),
        ("radius", lambda: Circle([0.0, 0.0], 0.0, [1.0, 0.0], [0.0, 1.0], 1.0, 0.0)),
        ("radius", lambda: Circle([0.0, 0.0], -1.0, [1.0, 0.0], [0.0, 1.0], 1.0, 0.0)),
        ("axis_u", lambda: Circle([0.0, 0.0], 1.0, [0.0, 0.0], [0.0, 1.0], 1.0, 0.0)),
        ("axis_u", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0, 0.0], [0.0, 1.0], 1.0, 0.0)),
        ("axis_v", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [2.0, 0.0], 1.0, 0.0)),
        ("axis_v", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 0.0], 1.0, 0.0)),
        ("period", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], 0.0, 0.0)),
        ("period", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], np.nan, 0.0)),
        ("phase", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], 1.0, 0.0, phase=np.inf)),
        ("ramp", lambda: Circle([0.0, 0.0], 1.0, [1.0, 0.0], [0.0, 1.0], 1.0, 0.0, ramp=-1.0)),
        ("segments", lambda: Piecewise([])),
        ("segments", lambda: Piecewise(5)),
        ("segments", lambda: Piecewise([(0.0, "not a trajectory")])),
        ("segments", lambda: Piecewise([(0.0, Constant([0.0, 0.0])), (1.0, Constant([0.0, 0.0, 0.0]))])),
        ("start time", lambda: Piecewise([(1.0, Constant([0.0])), (1.0, Constant([1.0]))])),
        ("start time", lambda: Piecewise([(np.nan, Constant([0.0]))])),
        ("f", lambda: ConstantForce([np.nan])),
        ("f1", lambda: ForceRamp([0.0, 1.0], [1.0], 0.0, 1.0)),
        ("t1", lambda: ForceRamp([0.0], [1.0], 1.0, 0.0)),
    ],
)
def test_constructor_error_paths(name: str, make: object) -> None:
    with pytest.raises(ParameterError, match=name):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("bad_t", [np.nan, np.inf, "soon", None])
def test_evaluate_rejects_bad_time(bad_t: object) -> None:
    for obj in (*_all_trajectories().values(), ConstantForce([1.0]), ForceRamp([0.0], [1.0], 0.0, 1.0)):
        with pytest.raises(ParameterError, match="'t'"):
            obj(bad_t)  # type: ignore[operator]


def test_sample_rejects_bad_times() -> None:
    with pytest.raises(ParameterError, match="'t'"):
        Constant([0.0]).sample([[0.0, 1.0]])
    with pytest.raises(ParameterError, match="'t'"):
        ConstantForce([0.0]).sample([0.0, np.nan])
