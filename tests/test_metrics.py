"""docs/design.md §7 metrics against synthetic signals with known (closed-form or independently searched) answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fbmm.errors import ParameterError
from fbmm.metrics import (
    active_window,
    contact_onset,
    dominant_period,
    final_value,
    peak_abs,
    rms,
    settling,
    settling_time,
    steady_mean,
)

DT = 1e-3  # [s] sample spacing of the synthetic records


def _grid(t_end: float, dt: float = DT) -> np.ndarray:
    return np.arange(round(t_end / dt) + 1) * dt


# --------------------------------------------------------------------------------------------------------------
# settling time of a decaying sine


def _decaying_sine_reference(A: float, sigma: float, omega: float, t_from: float, band: float) -> float:
    """Exact last time |A e^{−στ} sin ωτ| exceeds band × its maximum (τ = t − t_from), from the peak sequence.

    |y| has its local maxima at τ_k = τ_p + kπ/ω with τ_p = atan(ω/σ)/ω, of height A e^{−στ_k} sin(ωτ_p) —
    a geometric sequence. The last peak above the threshold is followed by a downward crossing before the
    next zero (k+1)π/ω, found with brentq.
    """
    tau_p = math.atan(omega / sigma) / omega
    peak = A * math.exp(-sigma * tau_p) * math.sin(omega * tau_p)
    thr = band * peak
    # peak_k = peak · e^{−σkπ/ω} > thr  ⇔  k < ln(1/band)·ω/(σπ)
    k = math.ceil(math.log(1.0 / band) * omega / (sigma * math.pi)) - 1
    tau_k = tau_p + k * math.pi / omega

    def f(tau: float) -> float:
        return abs(A * math.exp(-sigma * tau) * math.sin(omega * tau)) - thr

    assert f(tau_k) > 0.0 and f(tau_k + math.pi / omega) < 0.0  # the next peak is below the band
    tau_star = brentq(f, tau_k, (k + 1) * math.pi / omega, xtol=1e-14)
    return t_from + tau_star


@pytest.mark.parametrize(
    ("A", "sigma", "omega", "t_from", "offset"),
    [(1.0, 2.0, 20.0, 1.6, 0.0), (0.3, 1.0, 12.0, 0.5, 2.25), (5.0, 4.0, 31.0, 2.0, -1.0), (1.0, 3.0, 9.0, 0.0, 0.0)],
)
def test_settling_time_of_decaying_sine(A: float, sigma: float, omega: float, t_from: float, offset: float) -> None:
    t = _grid(t_from + 12.0)
    tau = np.clip(t - t_from, 0.0, None)
    y = offset + A * np.exp(-sigma * tau) * np.sin(omega * tau)  # rests at `offset` until t_from
    want = _decaying_sine_reference(A, sigma, omega, t_from, 0.05)
    got = settling_time(t, y, t_from)
    assert got is not None
    # The metric returns the last *sample* above the band: at most one sample spacing before the crossing.
    assert want - DT - 1e-12 <= got <= want + 1e-12


def test_settling_time_matches_dense_independent_search() -> None:
    # A sum of two modes has no closed form: compare with a brute-force search on a 100x denser grid.
    def signal(t: np.ndarray) -> np.ndarray:
        tau = np.clip(t - 1.0, 0.0, None)
        return 2.5 + np.exp(-1.5 * tau) * np.sin(11.0 * tau) + 0.4 * np.exp(-0.8 * tau) * np.sin(3.0 * tau)

    t_end = 15.0
    t_dense = np.linspace(0.0, t_end, 1_500_001)
    y_dense = signal(t_dense)
    tail = t_dense >= t_end - 0.25
    final = float(np.mean(y_dense[tail]))  # ≈ 2.5: both modes have died out by then
    dev = np.abs(y_dense - final)[t_dense >= 1.0]
    last = t_dense[t_dense >= 1.0][np.flatnonzero(dev > 0.05 * dev.max())[-1]]
    t = _grid(t_end)
    got = settling_time(t, signal(t), 1.0)
    assert got is not None
    assert abs(got - last) <= DT + 1e-9


def test_settling_time_band_and_window_and_none() -> None:
    t = _grid(10.0)
    y = np.exp(-t)  # decays monotonically from its largest deviation at t = 0
    final = (math.exp(-9.75) - math.exp(-10.0)) / 0.25  # mean over the last 0.25 s (continuous average)
    # last time e^{−t} − final > band·(1 − final)
    for band in (0.05, 0.1, 0.5):
        want = -math.log(final + band * (1.0 - final))
        got = settling_time(t, y, 0.0, band=band)
        assert got is not None
        assert want - DT - 1e-9 <= got <= want + 1e-9
    # a longer final-value window moves the final value and hence the answer, as defined
    final_2s = (math.exp(-8.0) - math.exp(-10.0)) / 2.0
    got = settling_time(t, y, 0.0, window=2.0)
    assert got is not None
    assert got == pytest.approx(-math.log(final_2s + 0.05 * (1.0 - final_2s)), abs=DT + 1e-9)
    assert settling_time(t, y, None) is None


def test_settling_time_of_constant_and_of_settled_signal() -> None:
    t = _grid(3.0)
    assert settling_time(t, np.full_like(t, 2.25), 1.0) == 1.0
    # a step before t_from: after t_from the signal is constant, so it is settled from t_from on
    y = np.where(t < 0.5, 0.0, 1.0)
    assert settling_time(t, y, 1.0) == 1.0


def test_settling_time_measured_from_zero_not_from_t_from() -> None:
    t = _grid(6.0)
    y_early = np.where((t > 0.2) & (t < 0.3), 1.0, 0.0)
    y_late = np.where((t > 2.2) & (t < 2.3), 1.0, 0.0)
    early = settling_time(t, y_early, 0.0)
    late = settling_time(t, y_late, 2.0)
    assert early is not None and late is not None
    assert early == pytest.approx(0.3 - DT, abs=1e-9)
    assert late == pytest.approx(2.3 - DT, abs=1e-9)


# --------------------------------------------------------------------------------------------------------------
# settled or not: the flag and the residual


def test_decaying_sine_settles_with_its_residual() -> None:
    A, sigma, omega, t_from = 1.0, 2.0, 20.0, 1.6
    t = _grid(t_from + 6.0)
    tau = np.clip(t - t_from, 0.0, None)
    y = A * np.exp(-sigma * tau) * np.sin(omega * tau)
    got = settling(t, y, t_from)
    want = _decaying_sine_reference(A, sigma, omega, t_from, 0.05)
    assert got.settled is True and got.time is not None
    assert want - DT - 1e-12 <= got.time <= want + 1e-12
    # residual: largest |y − final| over the hold (10 % of the 6 s after t_from = 0.6 s) over the largest one
    final = np.mean(y[t >= t[-1] - 0.25 - 1e-9])
    dev = np.abs(y - final)
    assert got.residual == pytest.approx(np.max(dev[t >= t[-1] - 0.6 - 1e-9]) / np.max(dev[t >= t_from]), rel=1e-12)
    assert got.residual < 1e-3


@pytest.mark.parametrize("length", [1.0, 2.0, 10.0, 30.0])
def test_ramp_never_settles(length: float) -> None:
    # y = t − t_from on [t_from, t_from + L]: final = L − w/2, largest deviation L − w/2 (at t_from), and over the
    # hold h = max(0.5, 0.1·L, P) the largest deviation is h − w/2, so the residual is (h − w/2)/(L − w/2) > 5 %.
    # A ramp has no mode: its spectrum is largest at the slowest frequency the interval holds twice, P = L/2.
    t_from, w = 0.5, 0.25
    t = _grid(t_from + length)
    y = np.clip(t - t_from, 0.0, None)
    got = settling(t, y, t_from)
    period = dominant_period(t, y, t_from)
    assert period == pytest.approx(length / 2, rel=0.02)  # to the FFT's frequency bin
    assert got.hold == max(0.5, 0.1 * length, period)
    hold = got.hold
    assert got.settled is False and got.time is None
    assert got.residual == pytest.approx((hold - w / 2) / (length - w / 2), abs=2 * DT / length)
    assert got.residual > 0.05
    assert settling_time(t, y, t_from) is None
    # the old definition (last time outside the band) would have called it settled near the end
    dev = np.abs(y - np.mean(y[t >= t[-1] - w - 1e-9]))
    assert t[t >= t_from][np.flatnonzero(dev[t >= t_from] > 0.05 * dev.max())[-1]] > t[-1] - 0.1 * length - 0.5


def test_settling_inside_the_hold_is_not_settled_until_the_record_is_longer() -> None:
    A, sigma, omega, t_from = 1.0, 2.0, 20.0, 0.0
    want = _decaying_sine_reference(A, sigma, omega, t_from, 0.05)  # ≈ 1.43 s
    for t_end, settled in ((want + 0.3, False), (want + 0.6, True)):
        t = _grid(t_end)
        y = A * np.exp(-sigma * t) * np.sin(omega * t)
        got = settling(t, y, t_from)
        assert got.settled is settled, t_end
        assert (got.time is not None) == settled
    assert settling(t, y, None) == (None, None, None, None)
    const = settling(t, np.full_like(t, 2.0), 0.3)  # no mode: the hold is the shortest one
    assert const == (0.3, True, 0.0, 0.5)


# --------------------------------------------------------------------------------------------------------------
# onset, window, final values, peak, rms


def test_contact_onset_of_step() -> None:
    t = _grid(3.0)
    f = np.where(t >= 1.6, 2.25, 0.0)
    assert contact_onset(t, f) == pytest.approx(1.6, abs=1e-12)
    assert contact_onset(t, np.zeros_like(t)) is None
    assert contact_onset(t, -np.ones_like(t)) is None  # negative (pulling) never counts as contact
    f[100] = 1e-9  # the very first positive sample counts
    assert contact_onset(t, f) == pytest.approx(0.1, abs=1e-12)


def test_active_window_of_rectangular_pulse() -> None:
    t = _grid(4.0)
    f = np.where((t >= 1.6) & (t <= 1.75), -1.52, 0.0)  # sign does not matter: |f|
    window = active_window(t, f)
    assert window is not None
    assert window[0] == pytest.approx(1.6, abs=1e-12)
    assert window[1] == pytest.approx(1.75, abs=1e-12)
    assert active_window(t, np.zeros_like(t)) is None


def test_active_window_of_triangle_uses_fraction_of_peak() -> None:
    # |f| = 1 − |t − 2|/0.5 on [1.5, 2.5]: exceeds 5 % of the peak for |t − 2| < 0.475 (strictly: at the
    # exact threshold the sample does not count, so the answer is within one sample spacing).
    t = _grid(4.0)
    f = np.clip(1.0 - np.abs(t - 2.0) / 0.5, 0.0, None)
    window = active_window(t, f)
    assert window is not None
    assert window[0] == pytest.approx(2.0 - 0.475, abs=DT + 1e-9)
    assert window[1] == pytest.approx(2.0 + 0.475, abs=DT + 1e-9)
    window = active_window(t, f, fraction=0.5)
    assert window is not None
    assert window[0] == pytest.approx(1.75, abs=DT + 1e-9)
    assert window[1] == pytest.approx(2.25, abs=DT + 1e-9)


def test_final_value_and_steady_mean_windows() -> None:
    t = _grid(10.0)
    y = t.copy()  # ramp: mean over the last w seconds is 10 − w/2
    assert final_value(t, y) == pytest.approx(10.0 - 0.125, abs=1e-9)
    assert steady_mean(t, y) == pytest.approx(10.0 - 0.25, abs=1e-9)
    assert final_value(t, y, window=2.0) == pytest.approx(9.0, abs=1e-9)
    assert final_value(t, y, window=100.0) == pytest.approx(5.0, abs=1e-9)  # longer than the record
    assert final_value(t, np.full_like(t, -3.5)) == -3.5
    assert steady_mean([0.0], [4.0]) == 4.0  # a single sample


def test_peak_abs_and_rms() -> None:
    assert peak_abs([0.5, -1.71, 1.0]) == 1.71
    t = _grid(2.0)[:-1]  # whole periods of a sine sampled uniformly: rms = amplitude/√2
    y = 3.0 * np.sin(2 * math.pi * t)
    assert rms(y) == pytest.approx(3.0 / math.sqrt(2.0), rel=1e-12)
    mask = t >= 1.0
    y2 = np.where(mask, 2.0, 100.0)
    assert rms(y2, mask) == pytest.approx(2.0)
    assert rms(np.zeros(4)) == 0.0


# --------------------------------------------------------------------------------------------------------------
# errors


def test_mismatched_lengths_raise() -> None:
    t = _grid(1.0)
    with pytest.raises(ParameterError, match="'f_normal'"):
        contact_onset(t, np.zeros(t.size - 1))
    with pytest.raises(ParameterError, match="'y'"):
        settling_time(t, np.zeros(t.size + 1), 0.0)
    with pytest.raises(ParameterError, match="'f_active'"):
        active_window(t, np.zeros((t.size, 2)))
    with pytest.raises(ParameterError, match="'y'"):
        final_value(t, np.zeros(3))
    with pytest.raises(ParameterError, match="'mask'"):
        rms(np.zeros(3), np.array([True, False]))
    with pytest.raises(ParameterError, match="'mask'"):
        rms(np.zeros(3), np.array([1, 0, 1]))
    with pytest.raises(ParameterError, match="'mask'"):
        rms(np.zeros(3), np.zeros(3, dtype=bool))


@pytest.mark.parametrize("t", [[0.0, 0.2, 0.1], [0.0, 0.1, 0.1], [0.0, np.nan, 0.2], [[0.0, 0.1, 0.2]], []])
def test_bad_time_arrays_raise(t: list[float]) -> None:
    y = np.zeros(3)
    for call in (
        lambda: contact_onset(t, y),
        lambda: final_value(t, y),
        lambda: steady_mean(t, y),
        lambda: settling_time(t, y, 0.0),
        lambda: active_window(t, y),
    ):
        with pytest.raises(ParameterError, match="'t'"):
            call()


def test_bad_parameters_raise() -> None:
    t = _grid(1.0)
    y = np.sin(t)
    for window in (0.0, -1.0, np.nan, "x"):
        with pytest.raises(ParameterError, match="window"):
            final_value(t, y, window=window)  # type: ignore[arg-type]
        with pytest.raises(ParameterError, match="window"):
            settling_time(t, y, 0.0, window=window)  # type: ignore[arg-type]
    for band in (0.0, 1.0, -0.1, np.nan):
        with pytest.raises(ParameterError, match="band"):
            settling_time(t, y, 0.0, band=band)
    with pytest.raises(ParameterError, match="'hold'"):
        settling(t, y, 0.0, hold=0.0)
    with pytest.raises(ParameterError, match="'hold_fraction'"):
        settling(t, y, 0.0, hold_fraction=1.0)
    for fraction in (0.0, 1.5):
        with pytest.raises(ParameterError, match="fraction"):
            active_window(t, y, fraction=fraction)
    for t_from in (2.0, np.nan, "later"):
        with pytest.raises(ParameterError, match="t_from"):
            settling_time(t, y, t_from)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="'y'"):
        peak_abs([])
    with pytest.raises(ParameterError, match="'y'"):
        rms([1.0, np.inf])
    with pytest.raises(ParameterError, match="'y'"):
        final_value(t, np.where(t > 0.5, np.nan, 0.0))
