"""Put a Pinocchio robot and a few helper shapes (surfaces, paths, force arrows) into a meshcat scene.

All positions are in the world frame (z up) in metres; colours are ``0xRRGGBB`` integers (or ``"#RRGGBB"``).
``vis`` is a ``meshcat.Visualizer`` (e.g. from :meth:`fbmm.viz.MeshcatServer.visualizer`) and ``name`` a
slash-separated path below it, e.g. ``"surfaces/roof"``.

Arrows are drawn along the shape's local +y axis (three.js' cylinder axis): a node ``name`` carries the origin
and direction, its child ``name/shaft`` is a unit-length cylinder scaled along y to the shaft length and
``name/head`` a cone moved to the shaft's end. :func:`arrow_state` computes those per-node values; both
:func:`set_arrow` (live) and :mod:`fbmm.viz.replay` (animated) use it, so they draw the same arrow.
"""

from __future__ import annotations

import importlib.util
import sys
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..validation import check_finite_vector, check_unit_vector
from .server import import_meshcat

__all__ = [
    "ARROW_HEAD_LENGTH",
    "ARROW_RADIUS",
    "ArrowState",
    "Surface",
    "add_path",
    "add_plane",
    "arrow_head_length",
    "arrow_state",
    "as_color",
    "as_surface",
    "create_arrow",
    "geometry_node",
    "load_robot",
    "pinocchio_meshcat_visualizer",
    "set_arrow",
]

#: Radius of an arrow's shaft [m]; the head's base radius is twice this.
ARROW_RADIUS = 0.008
#: Length of a full-size arrow head [m]; arrows shorter than twice this get a proportionally smaller head.
ARROW_HEAD_LENGTH = 0.04
#: Arrows shorter than this are hidden [m].
_MIN_ARROW_LENGTH = 1e-6


# --------------------------------------------------------------------------------------------------- helpers
def as_color(color: int | str, name: str = "color") -> int:
    """Return a colour as a ``0xRRGGBB`` integer.

    Args:
        color: ``0xRRGGBB`` integer, or a string ``"#RRGGBB"`` / ``"0xRRGGBB"`` / ``"RRGGBB"``.
        name: Parameter name used in the error message.

    Returns:
        int: The colour in ``[0, 0xFFFFFF]``.
    """
    value: Any = color
    if isinstance(color, str):
        text = color.strip().lower().removeprefix("#").removeprefix("0x")
        try:
            value = int(text, 16) if len(text) == 6 else -1
        except ValueError:
            value = -1
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= 0xFFFFFF:
        raise ParameterError(name, color, "a colour 0xRRGGBB (int) or '#RRGGBB' (str)")
    return int(value)


def _vec3(value: ArrayLike, name: str) -> NDArray[np.float64]:
    return check_finite_vector(name, value, 3)


def _rotation_y_to(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix taking the unit +y axis onto the unit vector ``direction``."""
    y = np.array([0.0, 1.0, 0.0])
    c = float(y @ direction)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])  # half turn about x
    v = np.cross(y, direction)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _rotation_z_to(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix taking the unit +z axis onto the unit vector ``direction``."""
    # z -> y is a quarter turn about x; compose with y -> direction.
    r_zy = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # maps z to y
    return _rotation_y_to(direction) @ r_zy


def _homogeneous(rotation: NDArray[np.float64], translation: NDArray[np.float64],
                 scale: Sequence[float] = (1.0, 1.0, 1.0)) -> NDArray[np.float64]:
    t = np.eye(4)
    t[:3, :3] = rotation @ np.diag(scale)
    t[:3, 3] = translation
    return t


def _shifted_geometry(base: type, shift: Sequence[float]) -> type:
    """Subclass a meshcat geometry so that its vertices are translated by ``shift`` [m]."""
    m = np.eye(4)
    m[:3, 3] = shift
    # meshcat lowers the intrinsic matrix with a row-major flatten while three.js reads it column-major,
    # so hand it the transpose.
    mt = m.T.copy()
    return type(f"Shifted{base.__name__}", (base,), {"intrinsic_transform": lambda self: mt})


def _material(color: int, opacity: float = 1.0) -> Any:
    mg = import_meshcat().geometry

    return mg.MeshPhongMaterial(color=color, opacity=float(opacity), transparent=opacity < 1.0)


# --------------------------------------------------------------------------------------------------- robot
def geometry_node(root: str, geometry_name: str) -> str:
    """Return the scene path of a visual geometry loaded by :func:`load_robot`.

    Args:
        root: The ``root`` given to :func:`load_robot`.
        geometry_name: ``GeometryObject.name``.

    Returns:
        str: ``"{root}/visuals/{geometry_name}"``, relative to the visualizer the robot was loaded into.
    """
    return f"{root}/visuals/{geometry_name}"


def load_robot(vis: Any, model: Any, visual_model: Any, *, root: str = "robot", q: ArrayLike | None = None,
               color: Sequence[float] | None = None) -> Any:
    """Load a robot's visual geometry into ``vis`` and show it at configuration ``q``.

    Mesh files must already be resolved to absolute paths, as Pinocchio does when the model is built with
    ``package_dirs`` (``pinocchio.buildModelsFromUrdf(urdf, package_dirs, geometry_types=VISUAL)``); for
    example-robot-data robots pass the ``cmeel.prefix/share`` folder of the installed distribution.

    Args:
        vis: ``meshcat.Visualizer``.
        model: ``pinocchio.Model``.
        visual_model: ``pinocchio.GeometryModel`` of the visual geometries.
        root: Scene path under which the robot goes; geometry ``g`` ends up at :func:`geometry_node` ``(root, g)``.
        q: Configuration, shape ``(model.nq,)``; default the neutral configuration.
        color: Optional RGBA in ``[0, 1]`` overriding every geometry's colour.

    Returns:
        pinocchio.visualize.MeshcatVisualizer: The Pinocchio visualizer bound to ``vis``; call ``.display(q)`` to move
            the robot.
    """
    MeshcatVisualizer = pinocchio_meshcat_visualizer()  # noqa: N806

    if not isinstance(root, str) or not root.strip("/"):
        raise ParameterError("root", root, "a non-empty scene path such as 'robot'")
    viz = MeshcatVisualizer(model, collision_model=None, visual_model=visual_model)
    viz.initViewer(viewer=vis)
    viz.loadViewerModel(rootNodeName=root.strip("/"), visual_color=None if color is None else list(color))
    if q is None:
        q0 = pin.neutral(model)
    else:
        q0 = np.asarray(q, dtype=float).reshape(-1)
        if q0.shape != (model.nq,) or not np.all(np.isfinite(q0)):
            raise ParameterError("q", q, f"a finite vector of length model.nq = {model.nq}")
    viz.display(q0)
    return viz


def pinocchio_meshcat_visualizer() -> type:
    """Import Pinocchio's ``MeshcatVisualizer`` class (and meshcat, the extra "viz": only when a robot is drawn).

    ``pinocchio.visualize`` imports all of Pinocchio's viewers. Its viser viewer imports ``trimesh`` first and
    only then ``viser``; without viser that viewer cannot be used at all, yet the trimesh import (with lxml,
    shapely, scipy.ndimage) costs 0.4-0.6 s of every process that draws a robot, a third of a replay. So when
    viser is not installed and neither ``trimesh`` nor ``pinocchio.visualize`` is imported yet, ``trimesh`` is
    hidden for the duration of that one import (a ``None`` in ``sys.modules`` makes ``import trimesh`` fail)
    and the entry removed afterwards: Pinocchio's viser viewer reports the missing viser as it would anyway,
    and a later ``import trimesh`` (yourdfpy's, or the user's) works as usual. With viser installed nothing is
    hidden.

    Returns:
        type: ``pinocchio.visualize.MeshcatVisualizer``.
    """
    import_meshcat()  # before pinocchio.visualize imports it (silences meshcat's import-time warning)
    hide = ("pinocchio.visualize" not in sys.modules and "trimesh" not in sys.modules
            and importlib.util.find_spec("viser") is None)
    if hide:
        sys.modules["trimesh"] = None  # type: ignore[assignment]
    try:
        from pinocchio.visualize import MeshcatVisualizer
    finally:
        if hide and sys.modules.get("trimesh", 0) is None:
            del sys.modules["trimesh"]
    return cast(type, MeshcatVisualizer)


# --------------------------------------------------------------------------------------------------- surfaces
@dataclass(frozen=True)
class Surface:
    """A planar surface (wall, roof, floor) drawn as a thin translucent box.

    Attributes:
        name: Scene name (below ``surfaces/`` in replays).
        point: A point on the surface [m].
        normal: Outward normal (towards the robot); need not be unit length.
        size: Side length of the drawn square [m], or ``(width, height)``.
        color: ``0xRRGGBB``.
        opacity: In ``(0, 1]``.
    """

    name: str
    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    size: float | tuple[float, float] = 2.0
    color: int = 0x6699CC
    opacity: float = 0.35


def as_surface(spec: Any, index: int = 0) -> Surface:
    """Turn a surface description into a :class:`Surface`.

    Args:
        spec: A :class:`Surface`; a mapping with keys ``point``, ``normal`` and optional ``name``, ``size``,
            ``color``, ``opacity``; a tuple ``(name, point, normal[, size])``; or any object with ``point`` and
            ``normal`` attributes (and optionally ``name``, ``size``).
        index: Position in the caller's sequence, used for the default name ``surface{index}``.

    Returns:
        Surface: The normalised surface.
    """
    if isinstance(spec, Surface):
        return spec
    fields: dict[str, Any]
    if isinstance(spec, Mapping):
        fields = dict(spec)
    elif isinstance(spec, tuple) and 3 <= len(spec) <= 4 and isinstance(spec[0], str):
        fields = dict(zip(("name", "point", "normal", "size"), spec, strict=False))
    elif hasattr(spec, "point") and hasattr(spec, "normal"):
        fields = {k: getattr(spec, k) for k in ("name", "point", "normal", "size", "color", "opacity")
                  if hasattr(spec, k)}
    else:
        raise ParameterError("surfaces", spec,
                             "a Surface, a mapping with point/normal, or (name, point, normal[, size])")
    if "point" not in fields or "normal" not in fields:
        raise ParameterError("surfaces", spec, "a surface needs 'point' and 'normal'")
    fields.setdefault("name", f"surface{index}")
    fields["point"] = tuple(_vec3(fields["point"], "surfaces.point"))
    fields["normal"] = tuple(_vec3(fields["normal"], "surfaces.normal"))
    unknown = set(fields) - {"name", "point", "normal", "size", "color", "opacity"}
    for key in unknown:
        del fields[key]
    return Surface(**fields)


def add_plane(vis: Any, name: str, point: ArrayLike, normal: ArrayLike,
              size: float | Sequence[float] = 2.0, *, thickness: float = 0.005, color: int | str = 0x6699CC,
              opacity: float = 0.35) -> None:
    """Draw a planar surface as a thin translucent box whose front face lies in the plane.

    The box extends ``thickness`` behind the plane (against ``normal``), so a contact point on the plane
    touches the visible face.

    Args:
        vis: ``meshcat.Visualizer``.
        name: Scene path of the surface.
        point: A point on the plane; the square is centred on it [m].
        normal: Outward normal (towards the robot), any non-zero length.
        size: Side length of the square [m], or ``(width, height)`` [m] along the plane's two in-plane axes.
        thickness: Box thickness [m].
        color: ``0xRRGGBB`` or ``"#RRGGBB"``.
        opacity: In ``(0, 1]``.
    """
    mg = import_meshcat().geometry

    p = _vec3(point, "point")
    n = check_unit_vector("normal", normal)
    sizes = np.atleast_1d(np.asarray(size, dtype=float))
    if sizes.shape == (1,):
        sizes = np.repeat(sizes, 2)
    if sizes.shape != (2,) or not np.all(np.isfinite(sizes)) or np.any(sizes <= 0):
        raise ParameterError("size", size, "a positive length [m] or (width, height)")
    if not (np.isfinite(thickness) and thickness > 0):
        raise ParameterError("thickness", thickness, "a positive length [m]")
    if not 0 < opacity <= 1:
        raise ParameterError("opacity", opacity, "a number in (0, 1]")
    rgb = as_color(color)
    node = vis[name]
    node.set_object(mg.Box([float(sizes[0]), float(sizes[1]), float(thickness)]), _material(rgb, opacity))
    node.set_transform(_homogeneous(_rotation_z_to(n), p - 0.5 * thickness * n))


# --------------------------------------------------------------------------------------------------- paths
def add_path(vis: Any, name: str, points: ArrayLike, *, color: int | str = 0xFF8800,
             linewidth: float = 2.0) -> None:
    """Draw a polyline through ``points`` (e.g. the end-effector path).

    Args:
        vis: ``meshcat.Visualizer``.
        name: Scene path of the line.
        points: Array of shape ``(M, 3)``, M ≥ 2, world positions [m].
        color: ``0xRRGGBB`` or ``"#RRGGBB"``.
        linewidth: Line width [px] (WebGL renderers mostly draw 1 px whatever this says).
    """
    mg = import_meshcat().geometry

    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
        raise ParameterError("points", getattr(pts, "shape", points), "a finite array of shape (M >= 2, 3)")
    geometry = mg.PointsGeometry(np.ascontiguousarray(pts.T, dtype=np.float32))
    material = mg.LineBasicMaterial(color=as_color(color), linewidth=float(linewidth))
    vis[name].set_object(mg.Line(geometry, material))


# --------------------------------------------------------------------------------------------------- arrows
@dataclass(frozen=True)
class ArrowState:
    """Pose of the three nodes of an arrow for one vector (see the module docstring).

    Attributes:
        transform: 4×4 pose of the arrow node (origin, +y along the vector).
        shaft_length: Scale of the unit shaft along y [m].
        head_offset: y position of the head's base in the arrow node [m].
        head_scale: Uniform scale of the head (1 = full size).
        visible: False for a (near-)zero vector.
    """

    transform: NDArray[np.float64]
    shaft_length: float
    head_offset: float
    head_scale: float
    visible: bool


def arrow_state(origin: ArrayLike, vector: ArrayLike, scale: float, *, head_length: float = ARROW_HEAD_LENGTH,
                last_rotation: NDArray[np.float64] | None = None) -> ArrowState:
    """Compute the node poses of an arrow of length ``scale * |vector|`` starting at ``origin``.

    Args:
        origin: Tail of the arrow [m].
        vector: The quantity drawn (e.g. a force [N]).
        scale: Length per unit of ``vector`` (e.g. [m/N]).
        head_length: Length of the full-size head geometry [m]; arrows shorter than twice this get a head half their
            length (scaled down uniformly).
        last_rotation: Rotation to keep when the vector is zero (so an animation does not swing the hidden arrow).

    Returns:
        ArrowState: The poses; ``visible`` is False when the arrow is shorter than 1 µm.
    """
    o = np.asarray(origin, dtype=float).reshape(3)
    v = np.asarray(vector, dtype=float).reshape(3)
    length = float(np.linalg.norm(v)) * float(scale)
    if not np.isfinite(length) or length < _MIN_ARROW_LENGTH:
        rot = np.eye(3) if last_rotation is None else last_rotation
        return ArrowState(_homogeneous(rot, o), _MIN_ARROW_LENGTH, 0.0, _MIN_ARROW_LENGTH, False)
    rot = _rotation_y_to(v / np.linalg.norm(v))
    head = min(head_length, 0.5 * length)
    return ArrowState(_homogeneous(rot, o), length - head, length - head, head / head_length, True)


def arrow_head_length(radius: float) -> float:
    """Length of the full-size head of an arrow with shaft radius ``radius`` [m]."""
    return ARROW_HEAD_LENGTH * float(radius) / ARROW_RADIUS


# live arrows already created, per meshcat window: scene path -> [(colour, radius), last visibility]
_ARROWS: weakref.WeakKeyDictionary[Any, dict[str, list[Any]]] = weakref.WeakKeyDictionary()


def create_arrow(vis: Any, name: str, *, color: int | str = 0xDD2222, radius: float = ARROW_RADIUS) -> None:
    """Create the shapes of an arrow at ``name`` (a unit shaft along +y and a head), hidden until set.

    Args:
        vis: ``meshcat.Visualizer``.
        name: Scene path of the arrow.
        color: ``0xRRGGBB`` or ``"#RRGGBB"``.
        radius: Shaft radius [m]; the head is :func:`arrow_head_length` ``(radius)`` long with base radius
            ``2 * radius``.
    """
    mg = import_meshcat().geometry

    if not (np.isfinite(radius) and radius > 0):
        raise ParameterError("radius", radius, "a positive length [m]")
    rgb = as_color(color)
    material = _material(rgb)
    head_len = arrow_head_length(radius)
    shaft = _shifted_geometry(mg.Cylinder, (0.0, 0.5, 0.0))(1.0, float(radius))
    head = _shifted_geometry(mg.Cylinder, (0.0, 0.5 * head_len, 0.0))(
        head_len, radiusTop=0.0, radiusBottom=2.0 * float(radius))
    node = vis[name]
    node["shaft"].set_object(shaft, material)
    node["head"].set_object(head, material)
    node.set_property("visible", False)
    _ARROWS.setdefault(vis.window, {})[str(node.path.lower())] = [(rgb, float(radius)), False]


def set_arrow(vis: Any, name: str, origin: ArrayLike, vector: ArrayLike, scale: float = 0.05, *,
              color: int | str = 0xDD2222, radius: float = ARROW_RADIUS) -> None:
    """Draw (or move) an arrow from ``origin`` along ``vector``, ``scale * |vector|`` long.

    The arrow's shapes are created on the first call for a given ``vis``/``name`` (and again if ``color``
    or ``radius`` change); later calls only send transforms. A zero vector hides the arrow.

    Args:
        vis: ``meshcat.Visualizer``.
        name: Scene path of the arrow.
        origin: Tail position [m].
        vector: The quantity drawn, e.g. a force [N].
        scale: Arrow length per unit of ``vector`` [m per unit], e.g. 0.05 m/N.
        color: ``0xRRGGBB`` or ``"#RRGGBB"``.
        radius: Shaft radius [m].
    """
    o = _vec3(origin, "origin")
    v = _vec3(vector, "vector")
    if not (np.isfinite(scale) and scale > 0):
        raise ParameterError("scale", scale, "a positive length per unit of the vector, e.g. 0.05 [m/N]")
    rgb = as_color(color)
    node = vis[name]
    key = str(node.path.lower())
    entry = _ARROWS.get(vis.window, {}).get(key)
    if entry is None or entry[0] != (rgb, float(radius)):
        create_arrow(vis, name, color=rgb, radius=radius)
        entry = _ARROWS[vis.window][key]
    state = arrow_state(o, v, scale, head_length=arrow_head_length(radius))
    node.set_transform(state.transform)
    node["shaft"].set_transform(_homogeneous(np.eye(3), np.zeros(3), (1.0, state.shaft_length, 1.0)))
    node["head"].set_transform(
        _homogeneous(np.eye(3), np.array([0.0, state.head_offset, 0.0]), (state.head_scale,) * 3))
    if entry[1] != state.visible:  # the server keeps every property message: send only changes
        node.set_property("visible", bool(state.visible))
        entry[1] = state.visible
