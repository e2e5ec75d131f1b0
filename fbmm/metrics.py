"""The metric definitions of docs/design.md §7, implemented once, on plain sampled signals.

Every report (the paper's study, sweeps, Monte-Carlo tables) computes its numbers with these functions, so the
definitions below are *the* definitions:

- **contact onset** ``t_c``: the first sample time at which the normal contact force is > 0
  (:func:`contact_onset`);
- **final value**: the mean over the last 0.25 s (:func:`final_value`);
- **settling time** after ``t_c``: the last sample time at which ``|y − final|`` exceeds 5 % of the largest
  deviation of ``y`` from the final value at or after ``t_c``; an absolute time, measured from ``t = 0``
  (:func:`settling`, :func:`settling_time`). A signal **has settled** only if it then stays inside the band
  over the **hold** at the end of the record: the longest of 0.5 s (twice the final-value window, so that
  "final" is not just the mean of wherever the signal is at the end), the last 10 % of the evaluated interval,
  and one period of the signal's slowest mode (so that a slow oscillation cannot sit between two of its peaks
  through the whole hold), estimated from the signal by :func:`dominant_period` unless the caller gives it.
  Otherwise the settling time is ``None``, the flag ``settled`` is false and the **residual** (the largest
  ``|y − final|`` over the hold, as a fraction of the largest deviation; settled ⇔ residual ≤ band) says how
  far from settled it is. With the hold at least twice the band (10 % against 5 %) a steady ramp never counts
  as settled, however long: its residual is about the hold fraction;
- **period of the slowest mode** (:func:`dominant_period`): the period of the largest peak of the amplitude
  spectrum (Hann window) of the signal after ``t_c``, among the frequencies of which the interval holds at
  least two periods;
- **active-control window**: the first and last sample times at which ``|f| > 5 %`` of its peak
  (:func:`active_window`);
- **peak** of ``|y|`` (:func:`peak_abs`), **RMS** (optionally over a mask such as the contact phase,
  :func:`rms`) and the **steady-state mean** over the last 0.5 s (:func:`steady_mean`);
- **distance from a path**: the Euclidean distance of each point from the polyline through the path's
  vertices (:func:`path_distance`; the path error of the tracking metrics).

Times are sample times: the resolution of every time metric is the sample spacing (no interpolation).
All functions take 1-D signals; multi-column signals are handled per column by the caller.
Inputs are checked: ``t`` must be 1-D, finite and strictly increasing, and every signal finite and of the
same length as ``t``; otherwise :class:`fbmm.errors.ParameterError` is raised.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from fbmm.errors import ParameterError
from fbmm.validation import check_array, check_positive, check_range

__all__ = [
    "contact_onset",
    "final_value",
    "settling",
    "settling_time",
    "Settling",
    "dominant_period",
    "active_window",
    "peak_abs",
    "rms",
    "steady_mean",
    "path_distance",
]

FloatArray = npt.NDArray[np.float64]


def _signal(name: str, y: Any, n: int | None = None) -> FloatArray:
    size = f"of length {n} (the length of t)" if n is not None else "of length >= 1"
    return check_array(name, y, f"a finite 1-D array {size}", shape=(n,), nonempty=True)


def _time_and_signal(t: Any, y: Any, y_name: str = "y") -> tuple[FloatArray, FloatArray]:
    times = _signal("t", t)
    if times.size > 1 and not np.all(np.diff(times) > 0.0):
        raise ParameterError("t", "non-monotonic time array", "strictly increasing sample times [s]")
    return times, _signal(y_name, y, times.size)


def _tail_mean(t: FloatArray, y: FloatArray, window: float) -> float:
    # Samples with t >= t_end - window; a relative slack keeps samples that sit on the boundary in exact
    # arithmetic (t = k·dt) from dropping out through rounding.
    cut = t[-1] - window - 1e-9 * max(window, abs(float(t[-1])), 1.0)
    return float(np.mean(y[t >= cut]))


def contact_onset(t: npt.ArrayLike, f_normal: npt.ArrayLike) -> float | None:
    """First sample time at which the normal contact force is positive.

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        f_normal: Normal contact force [N] (>= 0 when the contact pushes), same length as ``t``.

    Returns:
        float or None: The onset time [s], or ``None`` if the force is never > 0.
    """
    times, f = _time_and_signal(t, f_normal, "f_normal")
    idx = np.flatnonzero(f > 0.0)
    return float(times[idx[0]]) if idx.size else None


def final_value(t: npt.ArrayLike, y: npt.ArrayLike, window: float = 0.25) -> float:
    """Mean of ``y`` over the last ``window`` seconds (all samples with ``t >= t_end − window``).

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        y: Signal (any unit), same length as ``t``.
        window: Averaging window [s], > 0 (default 0.25 s, docs/design.md §7). A window longer than the record uses all
            of it.

    Returns:
        float: The final value, in the unit of ``y``.
    """
    times, sig = _time_and_signal(t, y)
    return _tail_mean(times, sig, check_positive("window", window, "s"))


def steady_mean(t: npt.ArrayLike, y: npt.ArrayLike, window: float = 0.5) -> float:
    """Steady-state mean of ``y``: its mean over the last ``window`` seconds (default 0.5 s, docs/design.md §7).

    Used for the steady-state contact-force error (pass ``f − f_d``).

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        y: Signal (any unit), same length as ``t``.
        window: Averaging window [s], > 0.

    Returns:
        float: The mean, in the unit of ``y``.
    """
    times, sig = _time_and_signal(t, y)
    return _tail_mean(times, sig, check_positive("window", window, "s"))


class Settling(NamedTuple):
    """How a signal settled (:func:`settling`).

    Attributes:
        time: the settling time [s] (absolute, from t = 0), or None when the signal has not settled or there
            is no start time.
        settled: whether it settled (None when there is no start time).
        residual: the largest ``|y − final|`` over the hold at the end of the record as a fraction of the
            largest deviation after the start (settled ⇔ residual ≤ band; None when there is no start time).
        hold: the hold [s] the verdict was measured over: the longest of the shortest hold, the hold fraction of
            the evaluated interval and one period of the signal's slowest mode (None when there is no start time).
    """

    time: float | None
    settled: bool | None
    residual: float | None
    hold: float | None = None


#: Fewest periods of a mode the evaluated interval must hold for :func:`dominant_period` to report it.
MIN_CYCLES = 2.0
#: Zero padding of :func:`dominant_period`'s FFT: 32 times the samples (a frequency bin of 1/32 of the interval's
#: own, 1.6 % of the slowest frequency it reports), at most this many points.
_FFT_PAD, _FFT_MAX = 32, 1 << 22


def dominant_period(t: npt.ArrayLike, y: npt.ArrayLike, t_from: float | None = None,
                    min_cycles: float = MIN_CYCLES) -> float | None:
    """Period [s] of the largest peak of the amplitude spectrum of ``y`` after ``t_from`` (docs/design.md §7).

    The samples with ``t >= t_from`` (all of them for None), resampled on a uniform grid of their median spacing,
    minus their mean, through a Hann window and a zero-padded FFT; the peak is sought among the frequencies of
    which the interval holds at least ``min_cycles`` periods, up to the Nyquist frequency. The settling hold of
    :func:`settling` is at least this period: the hold of a signal whose slowest oscillation is longer than the
    hold could fall between two of its peaks.

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        y: Signal (any unit), same length as ``t``.
        t_from: Start of the interval [s], or None for the whole record.
        min_cycles: Fewest periods the interval must hold, > 0 (default 2).

    Returns:
        float or None: The period [s]; None when the interval has fewer than 4 samples or the signal is constant
            over it.
    """
    times, sig = _time_and_signal(t, y)
    min_cycles = check_positive("min_cycles", min_cycles)
    if t_from is not None:
        keep = times >= float(t_from)
        times, sig = times[keep], sig[keep]
    if times.size < 4:
        return None
    spacing = float(np.median(np.diff(times)))
    length = float(times[-1] - times[0])
    grid = times[0] + spacing * np.arange(int(length / spacing + 1e-9) + 1)
    s = np.interp(grid, times, sig)
    s = s - np.mean(s)
    n_fft = int(2 ** math.ceil(math.log2(max(min(_FFT_PAD * s.size, _FFT_MAX), s.size))))
    amp = np.abs(np.fft.rfft(s * np.hanning(s.size), n_fft))
    freq = np.fft.rfftfreq(n_fft, spacing)
    usable = freq >= min_cycles / length if length > 0 else np.zeros(freq.shape, dtype=bool)
    if not usable.any() or float(np.max(amp[usable])) == 0.0:
        return None
    return float(1.0 / freq[usable][np.argmax(amp[usable])])


def settling(t: npt.ArrayLike, y: npt.ArrayLike, t_from: float | None, band: float = 0.05,
             window: float = 0.25, hold: float = 0.5, hold_fraction: float = 0.1,
             period: float | None = None) -> Settling:
    """Settling of ``y`` after ``t_from`` (docs/design.md §7): time, whether it settled, the residual, the hold.

    With ``final`` the mean of ``y`` over the last ``window`` s and ``D`` the largest ``|y − final|`` over
    the samples with ``t >= t_from``, the settling time is the last sample time ``>= t_from`` at which
    ``|y − final| > band·D`` (``t_from`` itself if ``D = 0``). The signal has settled if it stays within
    ``band·D`` over the hold, the last ``max(hold, hold_fraction·(t_end − t_from), period)`` seconds of the
    record (a record that ends less than that after ``t_from`` has not settled unless ``D = 0``).

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        y: Signal (any unit), same length as ``t``.
        t_from: Start of the evaluated interval [s], typically the contact onset; ``None`` (e.g. no contact)
            gives ``Settling(None, None, None)``. Must not lie after the last sample.
        band: Relative band, in (0, 1) (default 0.05, i.e. 5 %).
        window: Window of the final value [s], > 0 (default 0.25 s).
        hold: Shortest hold [s], > 0 (default 0.5 s).
        hold_fraction: Hold as a fraction of the evaluated interval ``t_end − t_from``, in (0, 1) (default 0.1).
        period: Period [s] of the signal's slowest mode, >= 0: the hold is at least that long; None (default)
            estimates it from ``y`` after ``t_from`` (:func:`dominant_period`; no period when that gives None).

    Returns:
        Settling: ``(time, settled, residual, hold)``.
    """
    times, sig = _time_and_signal(t, y)
    band = check_range("band", band, 0.0, 1.0, lo_open=True, hi_open=True)
    window = check_positive("window", window, "s")
    hold = check_positive("hold", hold, "s")
    hold_fraction = check_range("hold_fraction", hold_fraction, 0.0, 1.0, lo_open=True, hi_open=True)
    if period is not None:
        period = check_range("period", period, 0.0, math.inf, "s", hi_open=True)
    if t_from is None:
        return Settling(None, None, None)
    try:
        start = float(t_from)
    except (TypeError, ValueError) as exc:
        raise ParameterError("t_from", t_from, "a finite time [s] or None") from exc
    if not math.isfinite(start) or start > times[-1]:
        raise ParameterError("t_from", t_from,
                             f"a finite time [s] <= the last sample time {times[-1]:g}, or None")
    final = _tail_mean(times, sig, window)
    after = times >= start
    dev = np.abs(sig[after] - final)
    largest = float(np.max(dev))
    if period is None:
        period = dominant_period(times, sig, start) or 0.0
    hold = max(hold, hold_fraction * (float(times[-1]) - start), period)
    if largest == 0.0:
        return Settling(start, True, 0.0, hold)
    idx = np.flatnonzero(dev > band * largest)
    slack = 1e-9 * max(hold, abs(float(times[-1])), 1.0)
    tail = times[after] >= times[-1] - hold - slack
    residual = float(np.max(dev[tail])) / largest
    long_enough = times[-1] - start >= hold - slack
    if residual > band or not long_enough:
        return Settling(None, False, residual, hold)
    return Settling(float(times[after][idx[-1]]), True, residual, hold)


def settling_time(t: npt.ArrayLike, y: npt.ArrayLike, t_from: float | None, band: float = 0.05,
                  window: float = 0.25, hold: float = 0.5, hold_fraction: float = 0.1,
                  period: float | None = None) -> float | None:
    """Settling time [s] of ``y`` after ``t_from``: :func:`settling`'s ``time``.

    None when ``t_from`` is None or the signal has not settled within the record (then lengthen the run, or
    read :func:`settling`'s residual).
    """
    return settling(t, y, t_from, band, window, hold, hold_fraction, period).time


def active_window(t: npt.ArrayLike, f_active: npt.ArrayLike,
                  fraction: float = 0.05) -> tuple[float, float] | None:
    """First and last sample times at which ``|f_active|`` exceeds ``fraction`` of its peak (docs/design.md §7).

    Args:
        t: Sample times [s], 1-D, strictly increasing.
        f_active: Active vibration-control force [N], same length as ``t``.
        fraction: Threshold relative to ``max |f_active|``, in (0, 1) (default 0.05).

    Returns:
        tuple of float or None: ``(t_first, t_last)`` [s], or ``None`` if the force is identically zero.
    """
    times, f = _time_and_signal(t, f_active, "f_active")
    fraction = check_range("fraction", fraction, 0.0, 1.0, lo_open=True, hi_open=True)
    mag = np.abs(f)
    peak = float(np.max(mag))
    if peak == 0.0:
        return None
    idx = np.flatnonzero(mag > fraction * peak)
    return float(times[idx[0]]), float(times[idx[-1]])


def peak_abs(y: npt.ArrayLike) -> float:
    """Largest absolute value of a 1-D signal (e.g. peak active force [N], peak joint torque [N·m]).

    Args:
        y: Signal, 1-D, finite, non-empty.

    Returns:
        float: ``max |y|`` in the unit of ``y``.
    """
    return float(np.max(np.abs(_signal("y", y))))


def rms(y: npt.ArrayLike, mask: npt.ArrayLike | None = None) -> float:
    """Root mean square of a 1-D signal, optionally over the samples selected by ``mask``.

    Used for the RMS tangential / normal tracking error over the contact phase (``mask = f_normal > 0``).
    The mean is over samples, so it is a time average only for uniformly sampled signals.

    Args:
        y: Signal, 1-D, finite, non-empty.
        mask: Boolean array of the same length, selecting at least one sample; ``None`` (default) uses all.

    Returns:
        float: ``sqrt(mean(y[mask]²))`` in the unit of ``y``.
    """
    sig = _signal("y", y)
    if mask is not None:
        sel = np.asarray(mask)
        if sel.dtype != bool or sel.shape != sig.shape:
            raise ParameterError("mask", f"array of dtype {sel.dtype} and shape {sel.shape}",
                                 f"a boolean array of shape {sig.shape} (the shape of y)")
        if not np.any(sel):
            raise ParameterError("mask", "all False", "a boolean array selecting at least one sample")
        sig = sig[sel]
    return float(np.sqrt(np.mean(sig * sig)))


def _points(name: str, value: Any, dim: int | None = None) -> FloatArray:
    valid = "a finite 2-D array of points (rows) with at least one row" + (f" and {dim} columns" if dim else "")
    arr = check_array(name, value, valid)
    if arr.ndim == 1 and dim == 1:
        arr = arr.reshape(-1, 1)
    return check_array(name, arr, valid, shape=(None, dim), nonempty=True)


#: Number of nearest vertices first examined per point by :func:`path_distance` (doubled where not enough).
_FIRST_NEIGHBOURS = 4


def path_distance(points: npt.ArrayLike, path: npt.ArrayLike) -> FloatArray:
    """Distance of each point from the polyline through the vertices of ``path``, in order.

    Exact for the polyline (no sampling of the segments): the nearest vertex of each point, at distance ``r``,
    bounds its distance from above, and a segment of length ``l`` nearer than ``r`` has an end point within
    ``sqrt(r² + l²/4)`` (the foot of the perpendicular is at most ``l/2`` from one end), so only the segments
    touching the vertices within ``sqrt(r² + L²/4)`` (``L`` the longest segment) are evaluated. They are found with
    ``scipy.spatial.cKDTree`` nearest-neighbour queries, ``k`` at a time, ``k`` doubled for the points whose
    ``k``-th neighbour is still inside their bound. A path sampled in time (e.g. the desired EE positions of a
    run) is its polyline; repeated vertices (the desired position at rest) are dropped first.

    Args:
        points: Points, shape (m, d) (or (m,) for d = 1), finite.
        path: Vertices of the path in order, shape (n, d), n >= 1, finite.

    Returns:
        numpy.ndarray: Shape (m,): the distance of each point from the path, in the unit of the coordinates.
    """
    vertices = _points("path", path)
    pts = _points("points", points, vertices.shape[1])
    step = np.diff(vertices, axis=0)
    vertices = vertices[np.r_[True, np.any(step != 0.0, axis=1)]]
    if len(vertices) == 1:
        return np.asarray(np.linalg.norm(pts - vertices[0], axis=1), dtype=float)
    seg_a = vertices[:-1]
    seg = vertices[1:] - seg_a
    seg_len2 = np.einsum("ij,ij->i", seg, seg)
    n_seg = len(seg)
    tree = cKDTree(vertices)
    half_max2 = 0.25 * float(np.max(seg_len2))
    out = np.empty(len(pts))
    radius = np.empty(len(pts))
    todo = np.arange(len(pts))
    k = _FIRST_NEIGHBOURS
    while todo.size:
        k_now = min(k, len(vertices))
        dist_v, idx_v = tree.query(pts[todo], k=k_now)
        dist_v, idx_v = dist_v.reshape(len(todo), k_now), idx_v.reshape(len(todo), k_now)
        if k == _FIRST_NEIGHBOURS:  # the nearest vertex: the first bound, and the bound's radius
            out[:] = dist_v[:, 0]
            radius[:] = np.sqrt(dist_v[:, 0] ** 2 + half_max2) * (1.0 + 1e-9) + 1e-300
        inside = dist_v <= radius[todo, None]
        rows = np.repeat(todo, 2 * k_now).reshape(len(todo), 2 * k_now)
        idx_s = np.concatenate([idx_v - 1, idx_v], axis=1)  # each vertex j touches segments j - 1 and j
        ok = np.concatenate([inside, inside], axis=1) & (idx_s >= 0) & (idx_s < n_seg)
        p_idx, s_idx = rows[ok], idx_s[ok]
        rel = pts[p_idx] - seg_a[s_idx]
        frac = np.clip(np.einsum("ij,ij->i", rel, seg[s_idx]) / seg_len2[s_idx], 0.0, 1.0)
        np.minimum.at(out, p_idx, np.linalg.norm(rel - frac[:, None] * seg[s_idx], axis=1))
        if k_now == len(vertices):
            break
        todo = todo[inside[:, -1]]  # the k-th neighbour inside the bound: there may be more
        k *= 2
    return out
