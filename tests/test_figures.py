"""Figures read through matplotlib's objects (labels, legend entries, aspect, limits, extents), not pixels.

References: the contact onset the metrics compute from the recorded normal force (``contact_onset_s``), the
geometry of the axes (a metre as long along every 3-D axis), and the display coordinates matplotlib itself gives
each point and each legend.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

import sims
from fbmm import plots
from fbmm.analysis import Mode
from sims.modal import LocusPoint
from sims.modal.plot import root_locus_figure


@pytest.fixture(scope="module")
def planar_run() -> object:
    return sims.run(sims.load_scenario("planar", "avee", duration=2.0))


@pytest.fixture(scope="module")
def spatial_run() -> object:
    return sims.run(sims.load_scenario("spatial", "avee", duration=5.0))


@pytest.mark.parametrize("plot", [plots.plot_ee_position, plots.plot_contact_force, plots.plot_base_vibration,
                                  plots.plot_active_force, plots.plot_joint_torques])
def test_the_contact_onset_line_is_labelled(planar_run: object, plot: object) -> None:
    onset = planar_run.metrics()["contact_onset_s"]  # type: ignore[attr-defined]
    fig = plot(planar_run)  # type: ignore[operator]
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_label().startswith("contact onset")]
    assert len(lines) == 1
    assert lines[0].get_label() == f"contact onset ({onset:g} s)"
    assert list(lines[0].get_xdata()) == [onset, onset]
    assert lines[0].get_label() in [t.get_text() for t in ax.get_legend().get_texts()]


def test_every_spatial_panel_labels_its_onset(spatial_run: object) -> None:
    fig = plots.plot_base_vibration(spatial_run)
    for ax in fig.axes:
        assert any(t.get_text().startswith("contact onset (") for t in ax.get_legend().get_texts())


def test_the_3d_path_has_equal_axes(spatial_run: object) -> None:
    """One metre is as long along x, y and z: box aspect proportional to the data spans (the circle is round)."""
    fig = plots.plot_ee_path_3d(spatial_run)
    ax = fig.axes[0]
    fig.canvas.draw()
    assert ax.get_aspect() == "equal"
    spans = np.array([np.ptp(ax.get_xlim3d()), np.ptp(ax.get_ylim3d()), np.ptp(ax.get_zlim3d())])
    box = np.asarray(ax.get_box_aspect(), dtype=float)
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-6)


@pytest.mark.parametrize("rows", [None, [{"component": c} for c in ("heave", "roll", "pitch")]])
def test_a_comparison_grid_keeps_every_label_inside_and_apart(planar_run: object, spatial_run: object,
                                                               rows: list[dict[str, str]] | None) -> None:
    """The measured grid layout: every panel's ticks, labels and title lie inside the figure, no two panels'
    extents overlap, and the suptitle is above them all; extents as matplotlib draws them (``get_tightbbox``)."""
    run = planar_run if rows is None else spatial_run
    plot = plots.plot_contact_force if rows is None else plots.plot_base_vibration
    fig = plots.comparison_figure(plot, [("left", run), ("right", run)], reference=run, rows=rows,  # type: ignore[arg-type]
                                  suptitle="a long enough suptitle [N]")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    page = fig.bbox
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]
    for b in boxes:
        assert page.x0 - 0.5 <= b.x0 and b.x1 <= page.x1 + 0.5 and page.y0 - 0.5 <= b.y0 and b.y1 <= page.y1 + 0.5
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            overlap_w = min(a.x1, b.x1) - max(a.x0, b.x0)
            overlap_h = min(a.y1, b.y1) - max(a.y0, b.y0)
            assert overlap_w <= 0.5 or overlap_h <= 0.5
    sup = fig._suptitle.get_window_extent(renderer)  # type: ignore[union-attr]
    assert sup.y1 <= page.y1 + 0.5 and sup.y0 >= max(b.y1 for b in boxes) - 0.5
    assert fig.get_layout_engine() is None  # drawn once, no layout pass


def _point(scale: float, lam: complex, stable: bool = True) -> LocusPoint:
    mu = cmath.exp(lam * 1e-3)
    mode = Mode(multiplier=mu, eigenvalue=lam, frequency_hz=abs(lam) / (2 * math.pi),
                damped_frequency_hz=abs(lam.imag) / (2 * math.pi), damping_ratio=-lam.real / abs(lam),
                label="base heave", participation={"base heave": 1.0}, components={}, vector=np.zeros(1),
                oscillatory=True)
    return LocusPoint(scale, mode, settled=stable, stable=stable)


@pytest.mark.parametrize("unstable", [False, True])
def test_root_locus_every_curve_has_an_entry_and_no_point_is_hidden(unstable: bool) -> None:
    pts = [_point(s, complex(-11.5 - 0.3 * s, 18.0 + 0.2 * s), stable=not (unstable and s >= 8)) for s in range(11)]
    fig = root_locus_figure(pts, title="test")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax, ax2 = (next(a for a in fig.axes if a.get_title() == t) for t in ("test", "base mode vs gain scale"))
    ax3 = next(a for a in fig.axes if a is not ax2 and a.get_shared_x_axes().joined(a, ax2))
    legend = ax.get_legend()
    entries = [t.get_text() for t in legend.get_texts()]
    assert {"base mode λ", "conjugate λ̄", "path (increasing scale)", "first point (scale 0)"} <= set(entries)
    assert ("closed loop unstable (another mode)" in entries) == unstable
    artists = [*ax.get_lines(), *ax.collections]
    drawn = [a for a in artists if not a.get_label().startswith("_")]
    assert len(drawn) == len(entries)  # every curve and marker set has its entry, and nothing else
    box = legend.get_window_extent(renderer)
    for lam in (p.mode.eigenvalue for p in pts):
        for y in (lam.imag, -lam.imag):
            x_px, y_px = ax.transData.transform((lam.real, y))
            assert not box.contains(x_px, y_px), (lam, box)
    assert ax.get_window_extent(renderer).y0 > box.y1  # the legend is below the plot, outside it
    right = [t.get_text() for t in ax2.get_legend().get_texts()]
    assert "damping ratio ζ" in right and "natural frequency f_n [Hz]" in right  # both axes' curves
    assert ("closed loop unstable" in right) == unstable
    assert ax3.get_legend() is None
    box2 = ax2.get_legend().get_window_extent(renderer)
    for p in pts:
        for axis, value in ((ax2, p.mode.damping_ratio), (ax3, p.mode.frequency_hz)):
            x_px, y_px = axis.transData.transform((p.scale, value))
            assert not box2.contains(x_px, y_px)


def test_the_readme_documents_every_plot_function_and_what_a_trajectory_returns() -> None:
    """The README's list is the module's public functions, and a trajectory call is ``(p, v, a)`` as it says."""
    from pathlib import Path

    from fbmm.trajectory import MinimumJerk

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    for name in plots.__all__:
        if name != "CASE_LABELS":
            assert f"`{name}" in readme, name
    traj = MinimumJerk([0.0, 0.0], [1.0, 2.0], 0.0, 1.0)
    p, v, a = traj(0.5)
    assert p.shape == v.shape == a.shape == (2,)
    np.testing.assert_allclose(p, [0.5, 1.0])  # minimum jerk: half way at mid-time, at rest at both ends
    np.testing.assert_allclose(traj(1.0)[1], [0.0, 0.0], atol=1e-12)
    assert "returns the tuple `(p, v, a)`" in readme
