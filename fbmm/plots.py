"""Figures of runs: EE position, contact force, base vibration, active force, joint torques, 3-D EE path.

Every ``plot_*`` function takes one :class:`~fbmm.result.Result` or a mapping ``{case_label: Result}`` (one
line per case), an optional Axes to draw into (``None``: a new figure), and an optional ``reference`` run drawn
as a thin grey line (e.g. the run without vibration control); it returns the Figure. Figures are
:class:`matplotlib.figure.Figure` objects with an Agg canvas attached: nothing goes through ``pyplot``, so
importing this module changes no global matplotlib state and needs no display.

:func:`comparison_figure` lays one plot out as columns (the paper's "Case 1 left, Case 2 right" figures);
:func:`save_run_figures` writes the standard figures of one run as small PNGs.

Coordinates follow the robots: the planar model's vertical axis is world ``z`` (the paper's ``y``), the
spatial model pushes along world ``y``. The "normal" coordinate of a run is the world axis of its first
contact surface's normal.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

from fbmm.files import output_file

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from fbmm.result import Result

__all__ = [
    "CASE_LABELS",
    "plot_ee_position",
    "plot_contact_force",
    "plot_base_vibration",
    "plot_active_force",
    "plot_joint_torques",
    "plot_ee_path_3d",
    "comparison_figure",
    "save_figure",
    "save_run_figures",
]

#: Legend labels of the vibration-control cases.
CASE_LABELS: dict[str, str] = {"none": "SMIC only", "avcb": "SMIC/AVCB", "avee": "SMIC/AVEE"}

_AXIS_NAMES = ("x", "y", "z")
_REF_STYLE: dict[str, Any] = {"color": "0.6", "lw": 0.8, "zorder": 1}
_DESIRED_STYLE: dict[str, Any] = {"color": "k", "ls": "--", "lw": 1.0, "zorder": 3}


# ---------------------------------------------------------------------------------------------- helpers
def _new_axes(ax: Axes | None, *, projection: str | None = None, figsize: tuple[float, float] = (6.0, 3.5)
              ) -> tuple[Figure, Axes]:
    if ax is not None:
        return _root_figure(ax), ax
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(projection=projection)


def _root_figure(ax: Axes) -> Figure:
    fig: Any = ax.figure
    while not isinstance(fig, Figure):  # a SubFigure: climb to the root figure
        fig = fig.figure
    return fig


def _label(result: Result) -> str:
    vib = (result.meta.get("scenario") or {}).get("vibration")
    return CASE_LABELS.get(vib, vib) if vib else "run"


def _as_dict(results: Result | Mapping[str, Result]) -> dict[str, Result]:
    if isinstance(results, Mapping):
        return dict(results)
    return {_label(results): results}


def _is_spatial(result: Result) -> bool:
    return result.meta.get("root") == "free_flyer"


def _normal_axis(result: Result) -> int:
    """World axis (0, 1, 2) of the first surface normal; planar default z, spatial default y."""
    surfaces = result.meta.get("surfaces") or []
    if surfaces:
        return int(np.argmax(np.abs(np.asarray(surfaces[0]["normal"], dtype=float))))
    return 1 if _is_spatial(result) else 2


def _desired_column(result: Result, axis: int) -> np.ndarray | None:
    """Column of ``info.x_d`` that is world ``axis`` (through ``meta['task_rows']``), or None."""
    x_d = result.arrays.get("info.x_d")
    rows = result.meta.get("task_rows")
    if x_d is None or rows is None or axis not in rows:
        return None
    return np.asarray(x_d)[:, list(rows).index(axis)]


def _onset(result: Result) -> float | None:
    fn = np.asarray(result.contact_normal_force)
    idx = np.flatnonzero(fn > 0.0)
    return float(result.t[idx[0]]) if idx.size else None


def _mark_onset(ax: Axes, result: Result) -> None:
    """A dotted vertical line at the first contact, with a legend entry that says so and when."""
    t_c = _onset(result)
    if t_c is not None:
        ax.axvline(t_c, color="0.55", ls=":", lw=0.9, zorder=0, label=f"contact onset ({t_c:g} s)")


def _finish(ax: Axes, ylabel: str, title: str | None) -> None:
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")


def _lines(ax: Axes, results: dict[str, Result], reference: Result | None, signal: Callable[[Result], np.ndarray],
           reference_label: str = "SMIC only (reference)") -> None:
    if reference is not None:
        ax.plot(reference.t, signal(reference), label=reference_label, **_REF_STYLE)
    for label, res in results.items():
        ax.plot(res.t, signal(res), lw=1.2, label=label, zorder=2)


# ---------------------------------------------------------------------------------------------- figures
def plot_ee_position(results: Result | Mapping[str, Result], ax: Axes | None = None, *,
                     reference: Result | None = None, title: str | None = None) -> Figure:
    """EE position along the contact normal [m] and its desired value, against time [s].

    Args:
        results: The run(s); one line each.
        ax: Axes to draw into; a new 6 x 3.5 in figure when None.
        reference: A run drawn as a thin grey line (e.g. SMIC without vibration control).
        title: Axes title.

    Returns:
        Figure: The figure holding ``ax``.

    Notes:
        The normal coordinate is world ``z`` for the planar model (the paper's ``y``, Figs 2-3) and world ``y``
        for the spatial one; the desired value is the matching column of ``info.x_d`` (the first run's).
    """
    runs = _as_dict(results)
    fig, ax = _new_axes(ax)
    first = next(iter(runs.values()))
    axis = _normal_axis(first)
    _lines(ax, runs, reference, lambda r: np.asarray(r.ee_position)[:, axis])
    desired = _desired_column(first, axis)
    if desired is not None:
        ax.plot(first.t, desired, label="desired", **_DESIRED_STYLE)
    _mark_onset(ax, first)
    _finish(ax, f"EE {_AXIS_NAMES[axis]} [m]", title)
    return fig


def plot_contact_force(results: Result | Mapping[str, Result], ax: Axes | None = None, *,
                       reference: Result | None = None, title: str | None = None) -> Figure:
    """Normal contact force [N] against time [s], with the desired force ``meta['F_d']`` (paper Figs 4-5, 16).

    Args:
        results: The run(s); one line each.
        ax: Axes to draw into; a new figure when None.
        reference: A run drawn as a thin grey line.
        title: Axes title.

    Returns:
        Figure: The figure holding ``ax``.
    """
    runs = _as_dict(results)
    fig, ax = _new_axes(ax)
    _lines(ax, runs, reference, lambda r: np.asarray(r.contact_normal_force))
    first = next(iter(runs.values()))
    f_d = first.meta.get("F_d")
    if f_d is not None:
        ax.axhline(float(f_d), label=f"F_d = {float(f_d):g} N", **_DESIRED_STYLE)
    _mark_onset(ax, first)
    _finish(ax, "contact force [N]", title)
    return fig


def _base_signal(result: Result, component: str) -> tuple[np.ndarray, str]:
    q = np.asarray(result.q)
    if not _is_spatial(result):
        names = list(result.meta.get("q_names", []))
        idx = names.index("y") if "y" in names else 1
        return q[:, idx], "base deflection y [m]"
    if component in ("auto", "heave"):
        return q[:, 2], "base heave z_b [m]"
    ypr = Rotation.from_quat(q[:, 3:7]).as_euler("ZYX")  # (x, y, z, w) quaternions, as Pinocchio stores them
    if component == "roll":
        return np.degrees(ypr[:, 2]), "base roll [deg]"
    if component == "pitch":
        return np.degrees(ypr[:, 1]), "base pitch [deg]"
    raise ValueError(f"component must be 'auto', 'heave', 'roll' or 'pitch', not {component!r}")


def plot_base_vibration(results: Result | Mapping[str, Result], ax: Axes | Sequence[Axes] | None = None, *,
                        reference: Result | None = None, title: str | None = None,
                        component: str = "auto") -> Figure:
    """Base vibration against time [s] (paper Figs 6-7, 15).

    Args:
        results: The run(s); one line each.
        ax: Where to draw. None: a new figure, with one panel (planar) or three stacked panels (spatial: heave,
            roll, pitch). A sequence of three Axes takes heave, roll and pitch of a spatial run.
        reference: A run drawn as a thin grey line.
        title: Title of the (first) panel.
        component: Spatial runs: the signal drawn into a single ``ax`` ("auto" = heave). Planar runs always show the
            suspension deflection ``y`` = ``q[:, 1]`` [m].

    Returns:
        Figure: The figure holding the panel(s).

    Notes:
        Spatial: heave ``z_b = q[:, 2]`` [m]; roll and pitch [deg] from the base quaternion ``q[:, 3:7]``
        (x, y, z, w) as ZYX Euler angles.
    """
    runs = _as_dict(results)
    first = next(iter(runs.values()))
    spatial = _is_spatial(first)
    if spatial and component == "auto" and (ax is None or isinstance(ax, Sequence)):
        if ax is None:
            fig = Figure(figsize=(6.0, 6.0), layout="constrained")
            FigureCanvasAgg(fig)
            axes = list(fig.subplots(3, 1, sharex=True))
        else:
            axes = list(ax)
            if len(axes) != 3:
                raise ValueError(f"a spatial base-vibration plot needs 3 Axes (heave, roll, pitch), got {len(axes)}")
            fig = _root_figure(axes[0])
        for i, (a, comp) in enumerate(zip(axes, ("heave", "roll", "pitch"), strict=True)):
            plot_base_vibration(runs, a, reference=reference, title=title if i == 0 else None, component=comp)
            if i < 2:
                a.set_xlabel("")
        return fig
    if isinstance(ax, Sequence):
        raise ValueError("pass a single Axes for a planar run or for one spatial component")
    fig, ax = _new_axes(ax)
    ylabel = _base_signal(first, component)[1]
    _lines(ax, runs, reference, lambda r: _base_signal(r, component)[0])
    _mark_onset(ax, first)
    _finish(ax, ylabel, title)
    return fig


def plot_active_force(results: Result | Mapping[str, Result], ax: Axes | None = None, *,
                      reference: Result | None = None, title: str | None = None) -> Figure:
    """Active vibration-control force [N] against time [s] (paper Figs 8-9).

    The force of a run is :attr:`Result.active_force`, the definition the metrics use: ``Σ_i |F_i|`` over the
    actuator points of every ``active.*`` series (one point for AVEE and planar AVCB, four for spatial AVCB),
    so the curve is a magnitude and its maximum in contact is ``peak_active_force_contact_N``.

    Args:
        results: The run(s); one line each.
        ax: Axes to draw into; a new figure when None.
        reference: A run drawn as a thin grey line.
        title: Axes title.

    Returns:
        Figure: The figure holding ``ax``.
    """
    runs = _as_dict(results)
    fig, ax = _new_axes(ax)
    _lines(ax, runs, reference, lambda r: np.asarray(r.active_force))
    _mark_onset(ax, next(iter(runs.values())))
    _finish(ax, "active force Σ|F_i| [N]", title)
    return fig


def _arm_joints(result: Result) -> list[tuple[int, str]]:
    names = list(result.meta.get("q_names", []))
    return [(i, n) for i, n in enumerate(names) if n.startswith("theta")]


def plot_joint_torques(results: Result | Mapping[str, Result], ax: Axes | None = None, *,
                       reference: Result | None = None, title: str | None = None,
                       joints: Sequence[str] | None = None) -> Figure:
    """Arm joint torques [N·m] against time [s] (paper Figs 10-13).

    Args:
        results: The run(s); one line per run and joint.
        ax: Axes to draw into; a new figure when None.
        reference: A run drawn as thin grey lines.
        title: Axes title.
        joints: Joint names (``meta['q_names']`` entries starting with ``theta``); all arm joints when None.

    Returns:
        Figure: The figure holding ``ax``.

    Notes:
        The torque of joint ``theta_k`` is the column of ``tau`` (velocity index) of that joint: the arm joints
        come after the base coordinates, and each has one velocity, so its index in ``tau`` is its index in
        ``q_names``.
    """
    runs = _as_dict(results)
    fig, ax = _new_axes(ax)
    first = next(iter(runs.values()))
    arm = _arm_joints(first)
    if joints is not None:
        unknown = [j for j in joints if j not in {n for _, n in arm}]
        if unknown:
            raise ValueError(f"unknown arm joint(s) {unknown}; arm joints: {[n for _, n in arm]}")
        arm = [(i, n) for i, n in arm if n in joints]
    single = len(arm) == 1
    if reference is not None:
        for k, (i, _n) in enumerate(arm):
            lbl = "SMIC only (reference)" if k == 0 else None
            ax.plot(reference.t, np.asarray(reference.tau)[:, i], label=lbl, **_REF_STYLE)
    for label, res in runs.items():
        for i, n in arm:
            ax.plot(res.t, np.asarray(res.tau)[:, i], lw=1.2, zorder=2,
                    label=label if single else (n if len(runs) == 1 else f"{label} {n}"))
    _mark_onset(ax, first)
    _finish(ax, f"torque {arm[0][1]} [N·m]" if single else "joint torque [N·m]", title)
    return fig


def plot_ee_path_3d(results: Result | Mapping[str, Result], ax: Axes | None = None, *,
                    reference: Result | None = None, title: str | None = None) -> Figure:
    """3-D path of the EE [m] with the desired path (paper Fig. 17).

    Args:
        results: The run(s); one path each.
        ax: A 3-D Axes (``projection="3d"``) to draw into; a new figure when None.
        reference: A run drawn as a thin grey path.
        title: Axes title.

    Returns:
        Figure: The figure holding ``ax``.

    Notes:
        The desired path is ``info.x_d`` of the first run when its task rows are the three world axes. The axes are
        equal (``set_aspect("equal")``): a metre has the same length along x, y and z, so the paper's circle is round.
    """
    runs = _as_dict(results)
    fig, ax = _new_axes(ax, projection="3d", figsize=(5.5, 5.0))
    if reference is not None:
        p = np.asarray(reference.ee_position)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label="SMIC only (reference)", **_REF_STYLE)
    for label, res in runs.items():
        p = np.asarray(res.ee_position)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, label=label)
    first = next(iter(runs.values()))
    x_d = first.arrays.get("info.x_d")
    if x_d is not None and list(first.meta.get("task_rows") or []) == [0, 1, 2]:
        x_d = np.asarray(x_d)
        ax.plot(x_d[:, 0], x_d[:, 1], x_d[:, 2], label="desired", **_DESIRED_STYLE)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")  # type: ignore[attr-defined]
    ax.set_aspect("equal")  # one metre is as long along every axis: a circle on the wall looks round
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return fig


# ---------------------------------------------------------------------------------------------- layouts
_PT = 1.0 / 72.0  # inch per point


def _text_size(renderer: Any, text: Any) -> tuple[float, float]:
    """Width and height [in] of a Text artist's string as the renderer will draw it (no layout pass)."""
    s = text.get_text()
    if not s or not text.get_visible():
        return 0.0, 0.0
    w, h, _ = renderer.get_text_width_height_descent(s, text.get_fontproperties(), ismath="$" in s)
    return w / renderer.dpi, h / renderer.dpi


def _axis_room(renderer: Any, axis: Any) -> float:
    """The room [in] an axis needs beside its panel: tick labels (widest y, tallest x), axis label, pads."""
    room = 0.0
    labels = [t for t in axis.get_ticklabels() if t.get_visible()]
    if labels:
        sizes = [_text_size(renderer, t) for t in labels]
        major = axis.get_major_ticks()
        room += (major[0].get_tick_padding() + major[0].get_pad()) * _PT if major else 0.1
        room += max(w for w, _ in sizes) if axis.axis_name == "y" else max(h for _, h in sizes)
    _, h = _text_size(renderer, axis.get_label())
    return room + (h + axis.labelpad * _PT if h else 0.0)


def _grid_layout(fig: Figure, axes: np.ndarray, suptitle: Any | None) -> None:
    """Place a grid of 2-D panels with margins measured from their tick labels, labels and titles, in one pass.

    What ``layout="constrained"`` gives these grids (every label inside the figure, columns apart by what the
    next column's y labels need), for less: constrained layout measures every artist of every panel twice and
    ``savefig`` draws the figure once more before it; here only the strings that set a margin are measured, once,
    and the figure is drawn once (the nine figures of ``fbmm reproduce``: 1.25-1.39 s instead of 1.84-2.03 s).
    Margins are the largest over the panels of a row/column.
    """
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    width, height = fig.get_size_inches()
    n_r, n_c = axes.shape
    gap = 4 * _PT
    left_need = [max(_axis_room(renderer, a.yaxis) for a in axes[:, c]) for c in range(n_c)]
    title_h = [max((_text_size(renderer, a.title)[1] + 6 * _PT) if a.get_title() else 0.0 for a in axes[r, :])
               for r in range(n_r)]
    offset_h = [max(_text_size(renderer, a.yaxis.get_offset_text())[1] for a in axes[r, :]) for r in range(n_r)]
    top = max(title_h[0], offset_h[0]) + gap
    if suptitle is not None:
        top += _text_size(renderer, suptitle)[1] + 2 * gap
    # x tick labels overhang the right edge of the last column by half the last label's width (the bottom row's:
    # the rows above hide theirs when the column shares x)
    last = [t for t in axes[-1, -1].xaxis.get_ticklabels() if t.get_visible()]
    right = max(_text_size(renderer, last[-1])[0] / 2 if last else 0.0, gap) + gap
    left = left_need[0] + gap
    wgap = max(left_need[1:], default=0.0) + 2 * gap
    # between rows: the upper row's x labels (none when the column shares x) and the lower row's title
    below = [max(_axis_room(renderer, a.xaxis) for a in axes[r, :]) for r in range(n_r)]
    inner_rows = [max(title_h[r], offset_h[r]) + below[r - 1] for r in range(1, n_r)]
    hgap = max(inner_rows, default=0.0) + 2 * gap
    bottom = below[-1] + 2 * gap
    aw = (width - left - right - (n_c - 1) * wgap) / n_c
    ah = (height - top - bottom - (n_r - 1) * hgap) / n_r
    if aw <= 0 or ah <= 0:  # labels larger than the figure: leave matplotlib's default placement
        return
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                        wspace=wgap / aw, hspace=hgap / ah)
    if suptitle is not None:
        suptitle.set_y(1 - gap / height)
        suptitle.set_va("top")


def comparison_figure(plot: Callable[..., Figure], columns: Sequence[tuple[str, Result | None]], *,
                      reference: Result | None = None, rows: Sequence[Mapping[str, Any]] | None = None,
                      suptitle: str | None = None, panel_size: tuple[float, float] = (4.2, 2.8),
                      **kwargs: Any) -> Figure:
    """One plot laid out in columns, one run per column (the paper's "Case 1 left, Case 2 right").

    Args:
        plot: One of the ``plot_*`` functions (called as ``plot(result, ax, reference=..., title=..., **kw)``).
        columns: Column titles and their runs; a None run (e.g. a run that diverged without samples) leaves a
            panel saying so.
        reference: Drawn as a thin grey line in every panel (e.g. the run without vibration control), except in the
            column of that run itself.
        rows: Extra keyword arguments per row (e.g. ``[{"component": "heave"}, {"component": "roll"}]``); one row
            when None.
        suptitle: Figure title.
        panel_size: Size of one panel [in].
        **kwargs: Passed to ``plot`` in every panel.

    Returns:
        Figure: The figure (Agg canvas attached).
    """
    row_kw = list(rows) if rows else [{}]
    n_r, n_c = len(row_kw), len(columns)
    fig = Figure(figsize=(panel_size[0] * n_c, panel_size[1] * n_r + (0.3 if suptitle else 0.0)))
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(n_r, n_c, squeeze=False, sharex="col"))
    for c, (col_title, res) in enumerate(columns):
        for r, kw in enumerate(row_kw):
            ax = axes[r, c]
            title = col_title if r == 0 else None
            if res is None:
                ax.text(0.5, 0.5, "no result", ha="center", va="center", transform=ax.transAxes)
                ax.set_title(title or "", fontsize=9)
                continue
            ref = None if res is reference else reference  # the reference column needs no copy of itself
            plot(res, ax, reference=ref, title=title, **{**kwargs, **kw})
            if r < n_r - 1:
                ax.set_xlabel("")
    sup = fig.suptitle(suptitle, fontsize=10) if suptitle else None
    _grid_layout(fig, axes, sup)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: float = 90) -> Path:
    """Write ``fig`` as a PNG at ``dpi`` [dots/in], creating the folder; returns the path."""
    path = Path(path)
    output_file(path, "path")
    if fig.canvas is None or not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def save_run_figures(result: Result, out_dir: str | Path, *, dpi: float = 90) -> list[Path]:
    """Write the standard figures of one run as PNGs into ``out_dir``.

    Args:
        result: The run.
        out_dir: Folder (created when missing).
        dpi: Resolution [dots/in]; 90 gives about 540 x 315 px per figure.

    Returns:
        list of Path: ``ee_position.png``, ``contact_force.png``, ``base_vibration.png``, ``active_force.png``,
            ``joint_torques.png`` and, for spatial runs, ``ee_path_3d.png``.
    """
    out = Path(out_dir)
    figs: list[tuple[str, Callable[..., Figure]]] = [
        ("ee_position", plot_ee_position),
        ("contact_force", plot_contact_force),
        ("base_vibration", plot_base_vibration),
        ("active_force", plot_active_force),
        ("joint_torques", plot_joint_torques),
    ]
    if _is_spatial(result):
        figs.append(("ee_path_3d", plot_ee_path_3d))
    paths = []
    for name, fn in figs:
        paths.append(save_figure(fn(result), out / f"{name}.png", dpi=dpi))
    return paths
