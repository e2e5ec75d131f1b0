"""A root locus drawn in the complex plane, beside the damping ratio and frequency against the gain scale."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fbmm.files import output_file
from sims.modal.locus import LocusPoint

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_root_locus", "root_locus_figure"]


def root_locus_figure(points: Sequence[LocusPoint], *, title: str = "") -> Figure:
    """The root-locus figure of :func:`plot_root_locus` (a :class:`matplotlib.figure.Figure`, Agg canvas).

    Left: the base-mode eigenvalue λ (dots) and its conjugate (crosses) in the complex plane, coloured by the gain
    scale, joined in the order of the scales, the first point (the smallest scale) ringed; points whose closed loop
    is unstable (another mode) are circled in red. Right: the damping ratio and the natural frequency against the
    scale. Every curve has a legend entry, and both legends sit below their axes, so that no point is hidden.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # extra "plot": imported only for a figure
    from matplotlib.figure import Figure

    lam = np.array([p.mode.eigenvalue for p in points])
    sc = np.array([p.scale for p in points])
    fig = Figure(figsize=(10, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    ax.plot(lam.real, lam.imag, "-", color="0.6", lw=1, label="path (increasing scale)")
    h = ax.scatter(lam.real, lam.imag, c=sc, cmap="viridis", zorder=3, label="base mode λ")
    ax.scatter(lam.real, -lam.imag, c=sc, cmap="viridis", marker="x", zorder=3, label="conjugate λ̄")
    ax.scatter(lam.real[:1], lam.imag[:1], s=160, facecolors="none", edgecolors="k", zorder=4,
               label=f"first point (scale {sc[0]:g})")
    bad = np.array([not p.stable for p in points])
    if bad.any():
        ax.scatter(lam.real[bad], lam.imag[bad], s=140, facecolors="none", edgecolors="red", zorder=4,
                   label="closed loop unstable (another mode)")
    fig.colorbar(h, ax=ax, label="gain scale (x paper)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("Re λ [1/s]")
    ax.set_ylabel("Im λ [rad/s]")
    ax.set_title(title or "base-mode root locus")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ax2.plot(sc, [p.mode.damping_ratio for p in points], "o-", label="damping ratio ζ")
    ax2.set_xlabel("gain scale (x paper)")
    ax2.set_ylabel("ζ")
    ax3 = ax2.twinx()
    ax3.plot(sc, [p.mode.frequency_hz for p in points], "s--", color="C1", label="natural frequency f_n [Hz]")
    ax3.set_ylabel("natural frequency [Hz]", color="C1")
    if bad.any():
        ax2.axvspan(float(sc[bad].min()), float(sc.max()), color="red", alpha=0.08, label="closed loop unstable")
    handles = [*ax2.get_legend_handles_labels()[0], *ax3.get_legend_handles_labels()[0]]
    ax2.legend(handles=handles, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ax2.grid(True, alpha=0.3)
    ax2.set_title("base mode vs gain scale")
    return fig


def plot_root_locus(points: Sequence[LocusPoint], path: str | Path, *, title: str = "") -> Path:
    """Plot the base-mode eigenvalues of a root locus (:func:`root_locus_figure`) to a PNG at ``path``."""
    path = Path(path)
    output_file(path, "path")
    root_locus_figure(points, title=title).savefig(path, dpi=110)
    return path
