"""Verdicts that do not hang on a margin (issue 27, item 8): the settling hold covers the signal's slowest mode,
orderings have a tolerance, and the spatial study's verdicts are the same for 10, 11, 12 and 14 s runs."""

from __future__ import annotations

import copy
from typing import Any, cast

import numpy as np
import pytest

from fbmm import metrics as m
from sims import reproduce as rp

DURATIONS = (10.0, 11.0, 12.0, 14.0)
#: The spatial base's roll in contact: 0.94 Hz (docs/STUDIES.md §1), a period of 1.06 s.
ROLL_PERIOD_S = 1.0 / 0.94


@pytest.fixture(scope="module")
def spatial() -> dict[float, dict]:
    return {d: cast("dict", rp.compare("spatial", duration=d)) for d in DURATIONS}


def test_spatial_verdicts_do_not_depend_on_the_run_length(spatial: dict[float, dict]) -> None:
    verdicts = {d: [(c["claim"], c["verdict"]) for c in rp.claims(cmp_)] for d, cmp_ in spatial.items()}
    first = verdicts[DURATIONS[0]]
    for d, got in verdicts.items():
        assert got == first, d
    # the base vibration with AVEE and without: the same (within 20 %, or neither settled), at every length
    by_claim = dict(first)
    assert by_claim["AVEE damps the base vibration sooner (settling of the base vibration)"] == "the same"
    assert by_claim["AVEE damps the contact force sooner (contact-force settling time)"] == "the same"


def test_spatial_base_vibration_hold_covers_the_roll_period(spatial: dict[float, dict]) -> None:
    for d, cmp_ in spatial.items():
        cases = cmp_["cases"]
        for case, entry in cases.items():
            hold = entry["base_vibration_settling_hold_s"]
            assert hold >= ROLL_PERIOD_S, (d, case, hold)  # 0.1 used 0.78 s at 10 s
            assert hold >= 0.1 * (d - entry["contact_onset_s"]) - 1e-9
        # SMIC alone and with AVEE are settled, or not, together
        assert cases["none"]["base_vibration_settled"] is cases["avee"]["base_vibration_settled"], d
    # at 10 s the last band exit (9.195 s) is less than a roll period before the end: not settled
    ten = spatial[10.0]["cases"]
    assert ten["none"]["base_vibration_settled"] is False and ten["avee"]["base_vibration_settled"] is False


def test_dominant_period_of_a_decaying_sine_and_its_limits() -> None:
    t = np.arange(0.0, 12.0, 1e-3)
    y = 0.3 + np.exp(-0.05 * t) * np.sin(2 * np.pi * 0.9 * t) + 0.2 * np.sin(2 * np.pi * 4.0 * t)
    assert m.dominant_period(t, y, 1.0) == pytest.approx(1 / 0.9, rel=2e-3)
    assert m.dominant_period(t, np.full_like(t, 2.0), 0.0) is None
    assert m.dominant_period(t[:3], y[:3]) is None
    # an interval that holds fewer than two periods of the 0.9 Hz mode cannot report it
    short = t < 2.0
    period = m.dominant_period(t[short], y[short])
    assert period is not None and period < 1.0


def test_hold_is_one_period_of_the_slowest_mode() -> None:
    t = np.arange(0.0, 10.001, 1e-3)
    # a step at 1 s, then one swing out of its 5 % band at 8.6 s: inside the band over the last 0.95 s (10 % of the
    # interval), not over one period (2 s) of a slow mode
    y = np.where(t < 1.0, 1.0, 0.0) + 0.08 * np.exp(-(((t - 8.6) / 0.1) ** 2))
    fixed = m.settling(t, y, 0.5, period=0.0)
    assert fixed.hold == pytest.approx(0.95) and fixed.settled is True and fixed.time == pytest.approx(8.67, abs=0.01)
    slow = m.settling(t, y, 0.5, period=2.0)
    assert slow.hold == 2.0 and slow.settled is False and slow.time is None
    assert slow.residual is not None and slow.residual > 0.05
    # by default the period is the signal's own: a 0.4 Hz oscillation gets a 2.5 s hold
    ring = np.where(t < 1.0, 1.0, 0.0) + 0.01 * np.sin(2 * np.pi * 0.4 * t) * (t > 1.0)
    got = m.settling(t, ring, 1.0)
    assert got.hold == pytest.approx(m.dominant_period(t, ring, 1.0)) == pytest.approx(2.5, rel=0.01)
    assert m.settling(t, y, None) == (None, None, None, None)


def test_orderings_within_the_tolerance_are_the_same() -> None:
    entry: dict[str, Any] = {k: None for k in rp.METRIC_KEYS}
    cmp_: dict[str, Any] = {"scenario": "planar", "F_d_N": 2.25, "cases": {
        "avcb": {**entry, "status": "ok", "contact_onset_s": 1.6, "peak_active_force_contact_N": 1.0,
                 "active_window_contact_s": [1.6, 2.0], "base_settling_time_s": 2.0,
                 "contact_force_settling_time_s": 2.0},
        "avee": {**entry, "status": "ok", "contact_onset_s": 1.6, "peak_active_force_contact_N": 0.97,
                 "active_window_contact_s": [1.6, 1.95], "base_settling_time_s": 1.93,
                 "contact_force_settling_time_s": 2.0 + 0.4 * 0.15}}}
    got = rp.claims(cmp_)[:4]
    # 3 % lower force (tolerance 5 %), windows 12.5 % apart, settling 0.33 vs 0.4 s after contact (17.5 %), and
    # 0.46 vs 0.4 s (13 %): all within their tolerance
    assert [c["verdict"] for c in got] == ["the same"] * 4
    assert not any(c["holds"] for c in got)
    assert "17.5% apart, tolerance 20%" in got[2]["ours"]
    tight = rp.claims(cmp_, time_tolerance=0.1, amount_tolerance=0.01)[:4]
    assert [c["verdict"] for c in tight] == ["holds", "holds", "holds", "does not hold"]
    late = copy.deepcopy(cmp_)
    for case in ("avcb", "avee"):
        late["cases"][case].update(base_settling_time_s=None, base_settled=False, base_settling_residual=0.1)
    assert rp.claims(late)[2]["verdict"] == "the same" and "neither has settled" in rp.claims(late)[2]["ours"]
