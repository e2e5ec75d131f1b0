"""SMIC gain algebra: the corrected eq. (8) reproduces the target impedance; the printed one does not."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from hypothesis_profiles import examples
from scipy.integrate import solve_ivp

from controllers.gains import (
    MAX_CONDITION,
    SMICGains,
    as_matrix,
    as_vector,
    closed_loop_coefficients,
    derive_compensator_gains,
    paper_printed_K2,
    sat,
    target_coefficients,
)
from fbmm.errors import ParameterError

# --------------------------------------------------------------------------------------------------------------
# strategies


def _orthogonal(x: np.ndarray) -> np.ndarray:
    # Householder QR returns an orthogonal Q for any square input, even a singular one.
    q, _ = np.linalg.qr(x)
    return q


@st.composite
def well_conditioned(draw: st.DrawFn, dim: int) -> np.ndarray:
    """U·diag(σ)·Vᵀ with random orthogonal U, V, random signs and σ in [0.3, 3] (cond <= 10)."""
    elems = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
    u = _orthogonal(draw(hnp.arrays(float, (dim, dim), elements=elems)))
    v = _orthogonal(draw(hnp.arrays(float, (dim, dim), elements=elems)))
    sigma = np.array(draw(st.lists(st.floats(0.3, 3.0), min_size=dim, max_size=dim)))
    signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=dim, max_size=dim)))
    return u @ np.diag(signs * sigma) @ v.T


def positive_diagonal(dim: int, lo: float, hi: float) -> st.SearchStrategy[np.ndarray]:
    return st.lists(st.floats(lo, hi), min_size=dim, max_size=dim).map(lambda d: np.diag(np.array(d)))


@st.composite
def gain_set(draw: st.DrawFn) -> dict[str, np.ndarray]:
    dim = draw(st.sampled_from([2, 3]))
    return {
        "M_m": draw(positive_diagonal(dim, 0.1, 10.0)),
        "B_m": draw(positive_diagonal(dim, 0.1, 100.0)),
        "K_m": draw(positive_diagonal(dim, 1.0, 1000.0)),
        "K_f": draw(positive_diagonal(dim, 0.01, 10.0)),
        "F1": draw(well_conditioned(dim)),
        "F2": draw(well_conditioned(dim)),
        "A": draw(well_conditioned(dim)),
    }


def _assert_coefficients_match(got: tuple[np.ndarray, ...], want: tuple[np.ndarray, ...]) -> None:
    """Equal to 1e-9 relative to the largest entry of each target coefficient (off-diagonals are 0 there)."""
    for name, g, w in zip("DPQ", got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0.0, atol=1e-9 * float(np.max(np.abs(w))),
                                   err_msg=f"coefficient {name}")


# --------------------------------------------------------------------------------------------------------------
# algebra


@settings(max_examples=examples(100), deadline=None)
@given(gain_set())
def test_corrected_gains_reproduce_target_impedance(g: dict[str, np.ndarray]) -> None:
    K1, K2, K3 = derive_compensator_gains(g["M_m"], g["B_m"], g["K_m"], g["K_f"], g["F1"], g["F2"], g["A"])
    got = closed_loop_coefficients(g["F1"], g["F2"], g["A"], K1, K2, K3)
    want = target_coefficients(g["M_m"], g["B_m"], g["K_m"], g["K_f"])
    _assert_coefficients_match(got, want)


def test_target_coefficients_are_Mm_inverse_times_gains() -> None:
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    B = np.array([[3.0, 0.0], [0.0, 4.0]])
    K = np.array([[50.0, 1.0], [1.0, 60.0]])
    Kf = np.array([[1.0, 0.0], [0.0, 0.0]])
    D, P, Q = target_coefficients(M, B, K, Kf)
    Minv = np.linalg.inv(M)
    np.testing.assert_allclose(D, Minv @ B, rtol=1e-12)
    np.testing.assert_allclose(P, Minv @ K, rtol=1e-12)
    np.testing.assert_allclose(Q, Minv @ Kf, rtol=1e-12, atol=1e-15)


def _non_commuting_example() -> dict[str, np.ndarray]:
    return {
        "M_m": np.diag([1.0, 2.0]),
        "B_m": np.diag([20.0, 30.0]),
        "K_m": np.diag([100.0, 200.0]),
        "K_f": np.diag([1.0, 0.5]),
        "F1": np.array([[5.0, 1.0], [0.0, 3.0]]),
        "F2": np.array([[2.0, 0.0], [1.0, 1.0]]),
        "A": np.array([[-10.0, 2.0], [0.0, -5.0]]),
    }


def test_paper_printed_K2_does_not_reproduce_the_target() -> None:
    g = _non_commuting_example()
    assert not np.allclose(g["F1"] @ g["F2"], g["F2"] @ g["F1"])  # the example is non-commuting
    K1, K2, K3 = derive_compensator_gains(g["M_m"], g["B_m"], g["K_m"], g["K_f"], g["F1"], g["F2"], g["A"])
    K2_printed = paper_printed_K2(g["M_m"], g["B_m"], g["F1"], g["F2"], g["A"])
    D_target, P_target, Q_target = target_coefficients(g["M_m"], g["B_m"], g["K_m"], g["K_f"])

    D_ok, P_ok, Q_ok = closed_loop_coefficients(g["F1"], g["F2"], g["A"], K1, K2, K3)
    np.testing.assert_allclose(D_ok, D_target, rtol=1e-12, atol=1e-12)

    D_bad, P_bad, Q_bad = closed_loop_coefficients(g["F1"], g["F2"], g["A"], K1, K2_printed, K3)
    mismatch = float(np.max(np.abs(D_bad - D_target)))
    assert mismatch > 1.0  # the damping is wrong by whole units of 1/s
    # The misprint only touches K2: stiffness and force coefficients are still right.
    np.testing.assert_allclose(P_bad, P_target, rtol=1e-12)
    np.testing.assert_allclose(Q_bad, Q_target, rtol=1e-12)


def test_paper_printed_K2_agrees_only_when_F2_is_identity() -> None:
    # Why the misprint is easy to miss: with F2 = I both K2 coincide.
    g = _non_commuting_example()
    g["F2"] = np.eye(2)
    _, K2, _ = derive_compensator_gains(g["M_m"], g["B_m"], g["K_m"], g["K_f"], g["F1"], g["F2"], g["A"])
    np.testing.assert_allclose(paper_printed_K2(g["M_m"], g["B_m"], g["F1"], g["F2"], g["A"]), K2, rtol=1e-12)


def test_scalar_inputs_give_paper_formulas() -> None:
    # 1-D check by hand: K1 = K/(M F2) + A F1/F2, K2 = B/(M F2) - F1/F2 + A/F2, K3 = Kf/(M F2).
    M, B, K, Kf, F1, F2, A = 2.0, 8.0, 100.0, 0.5, 4.0, 2.0, -3.0
    K1, K2, K3 = derive_compensator_gains(M, B, K, Kf, F1, F2, A)
    assert K1.shape == (1, 1)
    assert K1[0, 0] == pytest.approx(K / (M * F2) + A * F1 / F2)
    assert K2[0, 0] == pytest.approx(B / (M * F2) - F1 / F2 + A / F2)
    assert K3[0, 0] == pytest.approx(Kf / (M * F2))


# --------------------------------------------------------------------------------------------------------------
# time-domain check, independent of closed_loop_coefficients


@pytest.mark.parametrize("dim", [2, 3])
def test_on_surface_dynamics_follow_target_impedance_in_time(dim: int) -> None:
    rng = np.random.default_rng(20240611 + dim)

    def rand_wc() -> np.ndarray:
        u = _orthogonal(rng.normal(size=(dim, dim)))
        v = _orthogonal(rng.normal(size=(dim, dim)))
        return u @ np.diag(rng.uniform(0.5, 2.0, dim)) @ v.T

    M = np.diag(rng.uniform(0.5, 2.0, dim))
    B = np.diag(rng.uniform(5.0, 20.0, dim))
    K = np.diag(rng.uniform(50.0, 200.0, dim))
    Kf = np.diag(rng.uniform(0.5, 2.0, dim))
    F1, F2 = rand_wc(), rand_wc()
    A = rand_wc() - 3.0 * np.eye(dim)
    K1, K2, K3 = derive_compensator_gains(M, B, K, Kf, F1, F2, A)

    freq = rng.uniform(1.0, 5.0, dim)
    amp = rng.uniform(0.5, 2.0, dim)

    def e_f(t: float) -> np.ndarray:
        return amp * np.sin(freq * t)

    e0 = rng.uniform(-0.1, 0.1, dim)
    de0 = rng.uniform(-0.5, 0.5, dim)
    z0 = -np.linalg.solve(F2, de0 + F1 @ e0)  # start on the surface s = 0

    def compensator(t: float, x: np.ndarray) -> np.ndarray:
        # s ≡ 0 ⇒ ė = −F1 e − F2 Z; compensator eq. (5): Ż = A Z + K1 e + K2 ė + K3 e_f.
        e, z = x[:dim], x[dim:]
        de = -F1 @ e - F2 @ z
        dz = A @ z + K1 @ e + K2 @ de + K3 @ e_f(t)
        return np.concatenate([de, dz])

    def target(t: float, x: np.ndarray) -> np.ndarray:
        # eq. (3): M ë + B ė + K e = −Kf e_f.
        e, de = x[:dim], x[dim:]
        dde = np.linalg.solve(M, -B @ de - K @ e - Kf @ e_f(t))
        return np.concatenate([de, dde])

    t_eval = np.linspace(0.0, 3.0, 301)
    opts = {"method": "DOP853", "rtol": 1e-10, "atol": 1e-12, "t_eval": t_eval}
    comp = solve_ivp(compensator, (0.0, 3.0), np.concatenate([e0, z0]), **opts)
    targ = solve_ivp(target, (0.0, 3.0), np.concatenate([e0, de0]), **opts)
    assert comp.success and targ.success
    e_comp = comp.y[:dim]
    de_comp = -F1 @ e_comp - F2 @ comp.y[dim:]
    scale_e = float(np.max(np.abs(targ.y[:dim])))
    scale_de = float(np.max(np.abs(targ.y[dim:])))
    np.testing.assert_allclose(e_comp, targ.y[:dim], rtol=0, atol=1e-7 * scale_e)
    np.testing.assert_allclose(de_comp, targ.y[dim:], rtol=0, atol=1e-7 * scale_de)


def test_time_domain_check_detects_the_printed_K2() -> None:
    # The same simulation with the printed K2 leaves the target: the check above has teeth.
    g = _non_commuting_example()
    K1, _, K3 = derive_compensator_gains(g["M_m"], g["B_m"], g["K_m"], g["K_f"], g["F1"], g["F2"], g["A"])
    K2 = paper_printed_K2(g["M_m"], g["B_m"], g["F1"], g["F2"], g["A"])
    F1, F2, A, M, B, K = g["F1"], g["F2"], g["A"], g["M_m"], g["B_m"], g["K_m"]
    e0, de0 = np.array([0.05, -0.02]), np.array([0.0, 0.1])

    def compensator(t: float, x: np.ndarray) -> np.ndarray:
        e, z = x[:2], x[2:]
        de = -F1 @ e - F2 @ z
        return np.concatenate([de, A @ z + K1 @ e + K2 @ de])

    def target(t: float, x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[2:], np.linalg.solve(M, -B @ x[2:] - K @ x[:2])])

    t_eval = np.linspace(0.0, 1.0, 101)
    z0 = -np.linalg.solve(F2, de0 + F1 @ e0)
    comp = solve_ivp(compensator, (0.0, 1.0), np.concatenate([e0, z0]), rtol=1e-10, atol=1e-12, t_eval=t_eval)
    targ = solve_ivp(target, (0.0, 1.0), np.concatenate([e0, de0]), rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert float(np.max(np.abs(comp.y[:2] - targ.y[:2]))) > 1e-3


# --------------------------------------------------------------------------------------------------------------
# sat


def test_sat_is_linear_inside_and_sign_outside() -> None:
    s = np.array([-1.0, -0.05, -0.01, 0.0, 0.02, 0.05, 3.0])
    np.testing.assert_allclose(sat(s, 0.05), [-1.0, -1.0, -0.2, 0.0, 0.4, 1.0, 1.0])
    np.testing.assert_allclose(sat([0.1, 0.1], [0.2, 0.05]), [0.5, 1.0])


@pytest.mark.parametrize("phi", [0.0, -0.1, np.nan, np.inf, [0.1, 0.0]])
def test_sat_rejects_bad_phi(phi: object) -> None:
    with pytest.raises(ParameterError, match="phi"):
        sat(np.zeros(2), phi)


def test_sat_rejects_bad_s_and_shapes() -> None:
    with pytest.raises(ParameterError, match="'s'"):
        sat([np.nan, 0.0], 0.1)
    with pytest.raises(ParameterError, match="phi"):
        sat(np.zeros(3), [0.1, 0.1])


# --------------------------------------------------------------------------------------------------------------
# as_matrix / as_vector


def test_as_matrix_accepts_scalar_vector_matrix() -> None:
    np.testing.assert_array_equal(as_matrix("K_m", 3.0, 2, kind="pd"), 3.0 * np.eye(2))
    np.testing.assert_array_equal(as_matrix("K_m", [1.0, 2.0, 3.0], 3, kind="pd"), np.diag([1.0, 2.0, 3.0]))
    m = np.array([[2.0, 1.0], [1.0, 2.0]])
    out = as_matrix("K_m", m, 2, kind="pd")
    np.testing.assert_array_equal(out, m)
    out[0, 0] = 9.0  # a copy, not a view
    assert m[0, 0] == 2.0
    assert as_matrix("K_f", [1.0, 0.0], 2, kind="psd")[1, 1] == 0.0
    assert as_matrix("A", [[0.0, 1.0], [-1.0, 0.0]], 2, kind="any")[0, 1] == 1.0
    assert as_matrix("F1", [[1.0, 5.0], [0.0, 1.0]], 2, kind="invertible").dtype == np.float64


@pytest.mark.parametrize(
    ("value", "kind", "why"),
    [
        ([[1.0, 0.5], [0.0, 1.0]], "pd", "not symmetric"),
        ([1.0, 0.0], "pd", "not positive definite"),
        ([[1.0, 2.0], [2.0, 1.0]], "pd", "not positive definite"),
        ([[1.0, 2.0], [2.0, 1.0]], "psd", "smallest eigenvalue"),
        ([[1.0, 0.5], [0.0, 1.0]], "psd", "not symmetric"),
        ([1.0, 0.0], "invertible", "condition number"),
        ([[1.0, 1.0], [1.0, 1.0 + 1e-14]], "invertible", "condition number"),
        ([1.0, np.nan], "any", "finite"),
        ([np.inf, 1.0], "any", "finite"),
        ([1.0, 2.0, 3.0], "any", "shape"),
        (np.ones((2, 3)), "any", "shape"),
        ("abc", "any", "2x2"),
    ],
)
def test_as_matrix_error_paths(value: object, kind: str, why: str) -> None:
    with pytest.raises(ParameterError, match="F2") as info:
        as_matrix("F2", value, 2, kind=kind)  # type: ignore[arg-type]
    assert why in str(info.value)
    assert info.value.name == "F2"


def test_as_matrix_rejects_bad_dim_and_kind() -> None:
    with pytest.raises(ParameterError, match="dim"):
        as_matrix("K_m", 1.0, 0, kind="pd")
    with pytest.raises(ParameterError, match="dim"):
        as_matrix("K_m", 1.0, 2.0, kind="pd")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="kind"):
        as_matrix("K_m", 1.0, 2, kind="spd")  # type: ignore[arg-type]


def test_max_condition_boundary() -> None:
    assert as_matrix("F1", [1.0, 1.0 / (0.5 * MAX_CONDITION)], 2, kind="invertible").shape == (2, 2)
    with pytest.raises(ParameterError, match="F1"):
        as_matrix("F1", [1.0, 1.0 / (2.0 * MAX_CONDITION)], 2, kind="invertible")


def test_as_vector() -> None:
    np.testing.assert_array_equal(as_vector("alpha", 2.0, 3, kind="nonnegative"), [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(as_vector("alpha", np.diag([1.0, 2.0]), 2, kind="nonnegative"), [1.0, 2.0])
    with pytest.raises(ParameterError, match="alpha"):
        as_vector("alpha", [[1.0, 0.1], [0.0, 1.0]], 2, kind="nonnegative")
    with pytest.raises(ParameterError, match="alpha"):
        as_vector("alpha", [1.0, -1.0], 2, kind="nonnegative")
    with pytest.raises(ParameterError, match="phi"):
        as_vector("phi", [1.0, 0.0], 2, kind="positive")
    with pytest.raises(ParameterError, match="phi"):
        as_vector("phi", [1.0, 1.0, 1.0], 2, kind="positive")
    with pytest.raises(ParameterError, match="kind"):
        as_vector("phi", 1.0, 2, kind="big")  # type: ignore[arg-type]


def test_derive_rejects_singular_and_mismatched_inputs() -> None:
    with pytest.raises(ParameterError, match="F2"):
        derive_compensator_gains(1.0, 1.0, 1.0, 1.0, 1.0, [1.0, 0.0], 1.0)
    with pytest.raises(ParameterError, match="M_m"):
        derive_compensator_gains([1.0, 0.0], 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    with pytest.raises(ParameterError, match="K_m"):
        derive_compensator_gains(np.eye(2), np.eye(2), np.eye(3), np.eye(2), np.eye(2), np.eye(2), np.eye(2))
    with pytest.raises(ParameterError, match="A"):
        derive_compensator_gains(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, np.nan)


# --------------------------------------------------------------------------------------------------------------
# SMICGains


@pytest.mark.parametrize("dim", [2, 3])
def test_default_gains_are_valid_and_consistent(dim: int) -> None:
    g = SMICGains.default(dim)
    assert g.dim == dim
    for arr in (g.M_m, g.B_m, g.K_m, g.K_f, g.F1, g.F2, g.A, g.K1, g.K2, g.K3):
        assert arr.shape == (dim, dim)
        assert not arr.flags.writeable
    for arr in (g.k, g.alpha, g.beta, g.phi):
        assert arr.shape == (dim,)
        assert not arr.flags.writeable
    # critically damped target in free space
    zeta = g.B_m[0, 0] / (2.0 * np.sqrt(g.K_m[0, 0] * g.M_m[0, 0]))
    assert zeta == pytest.approx(1.0)
    assert np.all(np.linalg.eigvals(g.A).real < 0.0)  # stable compensator
    got = closed_loop_coefficients(g.F1, g.F2, g.A, g.K1, g.K2, g.K3)
    want = target_coefficients(g.M_m, g.B_m, g.K_m, g.K_f)
    _assert_coefficients_match(got, want)
    np.testing.assert_allclose(np.diag(g.K1), 350.0)
    np.testing.assert_allclose(np.diag(g.K2), 25.0)
    np.testing.assert_allclose(np.diag(g.K3), 1.0)


def test_gains_are_immutable_and_inputs_copied() -> None:
    km = np.diag([100.0, 200.0])
    g = SMICGains.default(2).replace(K_m=km)
    km[0, 0] = -1.0
    assert g.K_m[0, 0] == 100.0
    with pytest.raises(ValueError, match="read-only"):
        g.K_m[0, 0] = 5.0
    with pytest.raises(AttributeError):
        g.K_m = np.eye(2)  # type: ignore[misc]
    with pytest.raises(AttributeError):
        g._K_m = np.eye(2)


def test_replace_and_roundtrip() -> None:
    g = SMICGains.default(3)
    h = g.replace(K_f=[1.0, 0.0, 0.0], alpha=[10.0, 20.0, 30.0])
    assert h != g
    np.testing.assert_array_equal(h.K_f, np.diag([1.0, 0.0, 0.0]))  # psd allowed
    np.testing.assert_array_equal(h.alpha, [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(h.K_m, g.K_m)
    assert SMICGains.from_dict(h.to_dict()) == h
    assert "K_f=" in repr(h)


_BAD_GAINS = [
    ("M_m", [1.0, 0.0]),
    ("M_m", [[1.0, 0.2], [0.0, 1.0]]),
    ("B_m", -1.0),
    ("K_m", 0.0),
    ("K_m", np.nan),
    ("K_f", [1.0, -0.1]),
    ("K_f", [[0.0, 1.0], [1.0, 0.0]]),
    ("F1", [1.0, 0.0]),
    ("F2", [[1.0, 1.0], [1.0, 1.0]]),
    ("F2", np.eye(3)),
    ("A", [np.inf, 0.0]),
    ("k", -0.1),
    ("alpha", [1.0, -1.0]),
    ("beta", [[1.0, 1.0], [0.0, 1.0]]),
    ("phi", 0.0),
    ("phi", [0.05, -0.05]),
]


@pytest.mark.parametrize(("name", "value"), _BAD_GAINS)
def test_smic_gains_error_paths(name: str, value: object) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        SMICGains.default(2).replace(**{name: value})  # type: ignore[arg-type]
    assert info.value.name == name


def test_smic_gains_bad_dim_and_dict() -> None:
    for bad in (0, -1, 2.5, True, "2"):
        with pytest.raises(ParameterError, match="dim"):
            SMICGains.default(bad)  # type: ignore[arg-type]
    d = SMICGains.default(2).to_dict()
    del d["phi"]
    with pytest.raises(ParameterError, match="phi"):
        SMICGains.from_dict(d)
    d = SMICGains.default(2).to_dict()
    d["gamma"] = 1.0
    with pytest.raises(ParameterError, match="gamma"):
        SMICGains.from_dict(d)
    with pytest.raises(ParameterError, match="data"):
        SMICGains.from_dict([1, 2])  # type: ignore[arg-type]
