"""Standalone HTML replays: a meshcat animation of a recorded motion in one file that plays from ``file://``.

:func:`write_replay` takes plain arrays (time, configurations, optional force arrows and end-effector path)
and Pinocchio models, builds the scene and a meshcat ``Animation`` in meshcat's scene tree (by default in
this process, :class:`fbmm.viz.static_scene.StaticScene`, or on a running
:class:`fbmm.viz.server.MeshcatServer`), asks it for the static HTML (the viewer's JavaScript, every mesh and the
animation inlined as ``data:`` URLs) and writes it atomically. The file needs no server, no network and no other
file.

Animation layout (what the browser test inspects): one clip per animated scene node — each robot geometry
``robot/visuals/<geometry>`` (``.position``, ``.quaternion``), each arrow ``arrows/<name>`` (``.position``,
``.quaternion``, ``.visible``) with its ``shaft`` (``.scale``) and ``head`` (``.position``, ``.scale``).
Keys are at the recorded sample times, decimated to ``fps`` frames per second of simulated time, so the
replay runs in real time; it loops (``THREE.LoopRepeat``, infinite repetitions) and starts on load.
"""

from __future__ import annotations

import contextlib
import html
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..errors import ParameterError
from ..files import atomic_write
from .scene import (
    ARROW_RADIUS,
    add_path,
    add_plane,
    arrow_head_length,
    arrow_state,
    as_color,
    as_surface,
    create_arrow,
    geometry_node,
    load_robot,
)
from .server import MeshcatServer, import_meshcat
from .static_scene import StaticScene

__all__ = ["DEFAULT_ARROW_SCALE", "LOOP_ONCE", "LOOP_REPEAT", "frame_indices", "write_replay", "animate_robot"]

#: Default arrow length per newton [m/N].
DEFAULT_ARROW_SCALE = 0.05
#: three.js loop modes (``THREE.LoopOnce``, ``THREE.LoopRepeat``).
LOOP_ONCE = 2200
LOOP_REPEAT = 2201
_MAX_FPS = 240.0
_ROBOT_ROOT = "robot"
_DEFAULT_ARROW_COLOR = 0xDD2222


def frame_indices(t: NDArray[np.float64], fps: float) -> NDArray[np.intp]:
    """Pick the samples shown at ``fps`` frames per second of simulated time.

    Args:
        t: Strictly increasing sample times [s].
        fps: Frames per second of simulated time [1/s].

    Returns:
        numpy.ndarray: Increasing, unique sample indices: for each frame time ``t[0] + k / fps`` the nearest sample,
            plus
            the last sample (so the replay covers the whole run). Sparse data gives fewer frames, never repeats.
    """
    n_frames = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    times = t[0] + np.arange(n_frames) / fps
    right = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    left = right - 1
    nearest = np.where(times - t[left] <= t[right] - times, left, right)
    return np.unique(np.append(nearest, len(t) - 1))


def _validate_series(t: ArrayLike, q: ArrayLike, nq: int, fps: float) -> tuple[NDArray[np.float64], ...]:
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not 0 < float(fps) <= _MAX_FPS:
        raise ParameterError("fps", fps, f"frames per second of simulated time in (0, {_MAX_FPS:g}]")
    try:
        t_arr = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("t", t, "a 1-D array of sample times [s]") from None
    if t_arr.ndim != 1 or t_arr.size < 2:
        raise ParameterError("t", getattr(t_arr, "shape", t), "a 1-D array of at least 2 sample times [s]")
    if not np.all(np.isfinite(t_arr)) or np.any(np.diff(t_arr) <= 0):
        raise ParameterError("t", "non-monotonic or non-finite array", "finite, strictly increasing times [s]")
    try:
        q_arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("q", q, f"an array of shape (N, model.nq) = ({t_arr.size}, {nq})") from None
    if q_arr.shape != (t_arr.size, nq):
        raise ParameterError("q", q_arr.shape, f"an array of shape (N, model.nq) = ({t_arr.size}, {nq})")
    if not np.all(np.isfinite(q_arr)):
        raise ParameterError("q", "array with non-finite entries", "finite configurations")
    return t_arr, q_arr


def _validate_arrows(arrows: Mapping[str, Sequence[Any]] | None, n: int) -> list[tuple[str, Any, Any, int]]:
    if arrows is None:
        return []
    if not isinstance(arrows, Mapping):
        raise ParameterError("arrows", type(arrows).__name__, "{name: (origins (N,3), vectors (N,3), color)}")
    out = []
    for name, spec in arrows.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise ParameterError("arrows", name, "arrow names: non-empty strings without '/'")
        if not isinstance(spec, (tuple, list)) or len(spec) not in (2, 3):
            raise ParameterError(f"arrows[{name!r}]", type(spec).__name__, "(origins (N,3), vectors (N,3), color)")
        origins = np.asarray(spec[0], dtype=float)
        vectors = np.asarray(spec[1], dtype=float)
        for label, arr in (("origins", origins), ("vectors", vectors)):
            if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
                raise ParameterError(f"arrows[{name!r}].{label}", arr.shape, f"a finite array of shape ({n}, 3)")
        color = as_color(spec[2], f"arrows[{name!r}].color") if len(spec) == 3 else _DEFAULT_ARROW_COLOR
        out.append((name, origins, vectors, color))
    return out


def _validate_ee_path(ee_path: ArrayLike | None) -> NDArray[np.float64] | None:
    if ee_path is None:
        return None
    pts = np.asarray(ee_path, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
        raise ParameterError("ee_path", getattr(pts, "shape", ee_path), "a finite array of shape (M >= 2, 3) [m]")
    return pts


def _placements(model: Any, visual_model: Any, q_frames: NDArray[np.float64]) -> NDArray[np.float64]:
    """World placements of every visual geometry, shape ``(frames, n_geometries, 4, 4)`` (no mesh scale)."""
    data = model.createData()
    gdata = visual_model.createData()
    out = np.empty((len(q_frames), visual_model.ngeoms, 4, 4))
    for k, qk in enumerate(q_frames):
        pin.forwardKinematics(model, data, qk)
        pin.updateGeometryPlacements(model, data, visual_model, gdata)
        for g in range(visual_model.ngeoms):
            out[k, g] = gdata.oMg[g].homogeneous
    return out


def _poses(transforms: NDArray[np.float64]) -> tuple[list[Any], list[Any]]:
    """Positions ``(..., 3)`` and quaternions ``(..., 4)`` of homogeneous transforms ``(..., 4, 4)``, as nested lists.

    The quaternions are in meshcat's track order ``(x, y, z, w)`` with ``w >= 0``, the values
    ``meshcat.animation.js_quaternion`` gives one matrix at a time through an eigendecomposition each; scipy's
    ``Rotation`` converts them all at once.
    """
    arr = np.asarray(transforms)
    flat = arr[..., :3, :3].reshape(-1, 3, 3)
    quat = Rotation.from_matrix(flat).as_quat() if len(flat) else np.empty((0, 4))
    quat[quat[:, 3] < 0.0] *= -1.0
    return arr[..., :3, 3].tolist(), quat.reshape(*arr.shape[:-2], 4).tolist()


def _set_pose(node: Any, position: list[float], quaternion: list[float]) -> None:
    """Key a node's pose in an animation frame, as ``AnimationFrameVisualizer.set_transform`` does for a matrix."""
    node.set_property("position", "vector3", position)
    node.set_property("quaternion", "quaternion", quaternion)


def _auto_camera(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A camera (position, target) [m] looking at the scene's bounding box from -y, a little from above."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (lo + hi)
    extent = max(float(np.max(hi - lo)), 0.5)
    direction = np.array([0.35, -1.0, 0.55])
    return target + 1.5 * extent * direction / np.linalg.norm(direction), target


def _set_camera(vis: Any, position: NDArray[np.float64], target: NDArray[np.float64]) -> None:
    """Aim the default camera: meshcat 0.3.2's orbit controls always look at the origin, so shift the scene."""
    shift = np.eye(4)
    shift[:3, 3] = -target
    for node in (vis, vis["/Grid"], vis["/Axes"]):
        node.set_transform(shift)
    d = position - target
    # The camera sits in three.js' y-up frame below /Cameras/default/rotated: (x, y, z)_world -> (x, z, -y).
    vis["/Cameras/default/rotated/<object>"].set_property("position", [float(d[0]), float(d[2]), float(-d[1])])


def _animation_command(animation: Any, *, loop: bool) -> Any:
    SetAnimation = import_meshcat().commands.SetAnimation  # noqa: N806

    class _SetAnimation(SetAnimation):  # type: ignore[misc,valid-type]
        def lower(self) -> dict[str, Any]:
            data: dict[str, Any] = super().lower()
            data["options"].update(loopMode=LOOP_REPEAT if loop else LOOP_ONCE, clampWhenFinished=True)
            return data

    # repetitions=inf is THREE's own default for LoopRepeat; msgpack carries it as a float64 Infinity.
    return _SetAnimation(animation, play=True, repetitions=float("inf") if loop else 1)


def animate_robot(vis: Any, model: Any, visual_model: Any, t: ArrayLike, q: ArrayLike, *, fps: float = 30,
                  loop: bool = True, root: str = _ROBOT_ROOT) -> int:
    """Send the recorded motion ``(t, q)`` of a robot loaded into ``vis`` (under ``root``) as a meshcat animation.

    The browser(s) play it by themselves, looping (``loop``) at simulated-time speed: what the live view leaves on
    screen after its run. The robot must have been loaded with :func:`fbmm.viz.scene.load_robot` (same ``root``).

    Args:
        vis: ``meshcat.Visualizer``.
        model, visual_model: ``pinocchio.Model`` and the visual ``GeometryModel`` the robot was loaded from.
        t, q: Sample times, shape ``(N,)`` strictly increasing [s], and configurations ``(N, model.nq)``.
        fps: Frames per second of simulated time in ``(0, 240]``.
        loop: Loop forever, else play once and hold the last frame.
        root: The scene path the robot was loaded under.

    Returns:
        int: The number of animation frames sent.
    """
    ma = import_meshcat().animation
    t_arr, q_arr = _validate_series(t, q, int(model.nq), fps)
    idx = frame_indices(t_arr, float(fps))
    positions, quaternions = _poses(_placements(model, visual_model, q_arr[idx]))
    names = [geometry_node(root, g.name) for g in visual_model.geometryObjects]
    anim = ma.Animation(default_framerate=float(fps))
    for k, key in enumerate((t_arr[idx] - t_arr[0]) * float(fps)):
        frame = anim.at_frame(vis, float(key))
        for g, node in enumerate(names):
            _set_pose(frame[node], positions[k][g], quaternions[k][g])
    vis.window.send(_animation_command(anim, loop=loop))
    return int(idx.size)


def write_replay(path: str | os.PathLike[str], model: Any, visual_model: Any, t: ArrayLike, q: ArrayLike, *,
                 fps: float = 30, surfaces: Iterable[Any] = (),
                 arrows: Mapping[str, Sequence[Any]] | None = None, ee_path: ArrayLike | None = None,
                 loop: bool = True, title: str | None = None, arrow_scale: float = DEFAULT_ARROW_SCALE,
                 arrow_radius: float = ARROW_RADIUS,
                 camera: tuple[ArrayLike, ArrayLike] | None = None,
                 progress: Callable[[float], None] | None = None,
                 server: MeshcatServer | StaticScene | None = None) -> Path:
    """Write a standalone HTML replay of a recorded motion.

    Args:
        path: Output ``.html`` file; its directory must exist. Written atomically (temporary file in the same
            directory, then ``os.replace``: :func:`fbmm.files.atomic_write`), so readers never see a half-written file.
        model: ``pinocchio.Model`` whose configurations ``q`` are.
        visual_model: ``pinocchio.GeometryModel`` with the visual geometries (meshes resolved to absolute paths, e.g.
            through ``package_dirs`` when building from URDF).
        t: Sample times, shape ``(N,)``, N ≥ 2, strictly increasing [s].
        q: Configurations, shape ``(N, model.nq)``.
        fps: Frames per second of simulated time in ``(0, 240]``; the series is decimated to the nearest samples.
        surfaces: Surfaces to draw as thin translucent boxes: :class:`fbmm.viz.scene.Surface`, mappings with ``point``
            and ``normal`` (optional ``name``, ``size``, ``color``, ``opacity``), ``(name, point, normal[, size])``
            tuples, or objects with ``point``/``normal`` attributes. Shown under ``surfaces/<name>``.
        arrows: ``{name: (origins (N, 3) [m], vectors (N, 3) [N], color)}``; color ``0xRRGGBB`` or ``"#RRGGBB"``
            and optional. Each arrow is ``arrow_scale * |vector|`` long; zero vectors hide it.
        ee_path: End-effector path to draw as a line, shape ``(M, 3)`` [m].
        loop: Loop forever (``THREE.LoopRepeat``) if True, else play once and hold the last frame.
        title: HTML page title (default ``"fbmm replay"``).
        arrow_scale: Arrow length per unit of the vectors, e.g. [m/N].
        arrow_radius: Arrow shaft radius [m].
        camera: ``(position, target)`` in world coordinates [m]; default: looking at the scene's bounding box from
            −y (the paper's planar model lives in the x–z plane).
        progress: Called with the fraction (0..1) of the export done: the scene's set-up, each animation frame, the
            page's assembly.
        server: Where to build the page: a :class:`fbmm.viz.static_scene.StaticScene` or a running
            :class:`fbmm.viz.server.MeshcatServer` (its scene is cleared first and it is left running), to export
            several replays with one; default: a new ``StaticScene`` (no server process; the same page).

    Returns:
        pathlib.Path: The absolute path written.

    Raises:
        ParameterError: On malformed inputs (the error names the parameter).
        fbmm.viz.MeshcatServerError: If the scene refuses a command (or ``server`` is not running).
    """
    meshcat = import_meshcat()
    ma = meshcat.animation
    out = Path(os.fspath(path)).expanduser().resolve()
    if not out.parent.is_dir():
        raise ParameterError("path", str(path), "a file in an existing directory")
    if out.is_dir():
        raise ParameterError("path", str(path), "a file path, not a directory")
    t_arr, q_arr = _validate_series(t, q, int(model.nq), fps)
    fps = float(fps)
    arrow_specs = _validate_arrows(arrows, t_arr.size)
    pts = _validate_ee_path(ee_path)
    surface_list = [as_surface(s, i) for i, s in enumerate(surfaces)]
    if not (np.isfinite(arrow_scale) and arrow_scale > 0):
        raise ParameterError("arrow_scale", arrow_scale, "a positive length per unit of force [m/N]")
    if not (np.isfinite(arrow_radius) and arrow_radius > 0):
        raise ParameterError("arrow_radius", arrow_radius, "a positive length [m]")
    if title is not None and not isinstance(title, str):
        raise ParameterError("title", title, "a string or None")
    cam: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    if camera is not None:
        try:
            cam = (np.asarray(camera[0], dtype=float).reshape(3), np.asarray(camera[1], dtype=float).reshape(3))
        except (TypeError, ValueError, IndexError):
            raise ParameterError("camera", camera, "(position, target), two 3-vectors [m]") from None

    idx = frame_indices(t_arr, fps)
    keys = (t_arr[idx] - t_arr[0]) * fps  # key times in frames of the clip (clip.fps = fps)
    placements = _placements(model, visual_model, q_arr[idx])
    names = [geometry_node(_ROBOT_ROOT, g.name) for g in visual_model.geometryObjects]
    head_length = arrow_head_length(arrow_radius)

    if cam is None:
        cloud = [placements[:, :, :3, 3].reshape(-1, 3)]
        cloud += [np.asarray([s.point for s in surface_list])] if surface_list else []
        cloud += [pts] if pts is not None else []
        cam = _auto_camera(np.concatenate(cloud, axis=0))

    def report(fraction: float) -> None:
        if progress is not None:
            progress(fraction)

    report(0.0)
    with contextlib.nullcontext(server) if server is not None else StaticScene() as srv:
        vis = srv.visualizer()
        vis.window.send(meshcat.commands.Delete(meshcat.path.Path(())))  # an empty scene (a shared server)
        report(0.2)
        load_robot(vis, model, visual_model, root=_ROBOT_ROOT, q=q_arr[idx[0]])
        for s in surface_list:
            add_plane(vis["surfaces"], s.name, s.point, s.normal, s.size, color=s.color, opacity=s.opacity)
        if pts is not None:
            add_path(vis, "ee_path", pts)
        for name, _, _, color in arrow_specs:
            create_arrow(vis, f"arrows/{name}", color=color, radius=arrow_radius)
        _set_camera(vis, *cam)

        anim = ma.Animation(default_framerate=fps)
        last_rot: dict[str, Any] = {}
        # Hidden (zero) arrows keep the direction of the next visible one before it appears, the last one after.
        first_rot: dict[str, Any] = {}
        for name, origins, vectors, _ in arrow_specs:
            nonzero = np.flatnonzero(np.linalg.norm(vectors[idx], axis=1) * arrow_scale >= 1e-6)
            if nonzero.size:
                first_rot[name] = arrow_state(origins[idx[nonzero[0]]], vectors[idx[nonzero[0]]], arrow_scale,
                                              head_length=head_length).transform[:3, :3]
        states = []  # per frame, per arrow
        for i in idx:
            row = []
            for name, origins, vectors, _ in arrow_specs:
                st = arrow_state(origins[i], vectors[i], arrow_scale, head_length=head_length,
                                 last_rotation=last_rot.get(name, first_rot.get(name)))
                if st.visible:
                    last_rot[name] = st.transform[:3, :3]
                row.append(st)
            states.append(row)
        positions, quaternions = _poses(placements)
        arrow_positions, arrow_quaternions = (_poses(np.array([[st.transform for st in row] for row in states]))
                                              if arrow_specs else ([], []))
        for k, key in enumerate(keys):
            frame = anim.at_frame(vis, float(key))
            for g, node in enumerate(names):
                _set_pose(frame[node], positions[k][g], quaternions[k][g])
            for a, (name, _, _, _) in enumerate(arrow_specs):
                st = states[k][a]
                node = frame[f"arrows/{name}"]
                _set_pose(node, arrow_positions[k][a], arrow_quaternions[k][a])
                node.set_property("visible", "boolean", bool(st.visible))
                node["shaft"].set_property("scale", "vector3", [1.0, float(st.shaft_length), 1.0])
                node["head"].set_property("position", "vector3", [0.0, float(st.head_offset), 0.0])
                node["head"].set_property("scale", "vector3", [float(st.head_scale)] * 3)
            if k % 10 == 9:
                report(0.2 + 0.7 * (k + 1) / len(idx))
        vis.window.send(_animation_command(anim, loop=loop))
        report(0.9)
        page = vis.static_html()

    page = page.replace("<title>MeshCat</title>", f"<title>{html.escape(title or 'fbmm replay')}</title>", 1)
    atomic_write(out, page)
    report(1.0)
    return out
