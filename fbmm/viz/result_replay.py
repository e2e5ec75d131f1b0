"""Replays of saved results: rebuild the robot from the result's URDF text and animate it."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from fbmm.errors import ResultFileError
from fbmm.files import output_file
from fbmm.result import Result
from fbmm.viz.replay import write_replay
from fbmm.viz.server import MeshcatServer
from fbmm.viz.static_scene import StaticScene

__all__ = ["replay_from_result", "robot_from_result"]


def robot_from_result(result: Result, mesh_dirs: Iterable[str | Path] = ()) -> Any:
    """The :class:`fbmm.Robot` a result was computed with (:meth:`fbmm.Result.robot`)."""
    return result.robot(mesh_dirs)


def replay_from_result(result: Result, path: str | Path, *, fps: float = 30.0,
                       progress: Callable[[float], None] | None = None,
                       server: MeshcatServer | StaticScene | None = None,
                       mesh_dirs: Iterable[str | Path] = ()) -> Path:
    """Write a standalone HTML replay of ``result``: robot, surfaces, EE path and force arrows.

    Arrows: the surface force on the EE (green), the AVEE force (red) and the AVCB forces at the base
    suspension points (blue), each with a length that follows the force (0.05 m/N) and drawn only if that force
    is nonzero at some sample (a run without AVEE records its channel as zeros). ``progress`` gets the
    fraction of the export done, and ``server`` is the scene to build it on (both
    :func:`fbmm.viz.replay.write_replay`). The folder of ``path`` is created if need be
    (:func:`fbmm.files.output_folder`).

    The robot's meshes are read only from fbmm's robots, example-robot-data, the result's own folder and
    ``mesh_dirs`` (docs/design.md, "Trust model"); the series and metadata the replay uses are checked first.

    Raises:
        ResultFileError: a series the replay needs is missing, of the wrong shape or not finite, or the metadata is
            malformed. ModelError: the robot's URDF or a mesh is refused.
    """
    output_file(path, "path")
    robot = robot_from_result(result, mesh_dirs)
    t = _series(result, "t", (None,))
    n = len(t)
    q = _series(result, "q", (n, robot.nq))
    ee = _series(result, "ee_position", (n, 3))
    surfaces = _surfaces(result.meta.get("surfaces"))
    arrows: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
    if "contact_force" in result.arrays:
        contact = _series(result, "contact_force", (n, 3))
        if np.any(contact):
            arrows["contact"] = (ee, contact, 0x22AA22)
    act = result.series("active")
    for added in result.added_actuators():  # a point actuator at the EE (the paper's AVEE): its force there
        name = str(added.get("name"))
        if name in act and list(added.get("frames") or []) == [robot.ee_frame] and np.any(act[name]):
            force = _series(result, f"active.{name}", (n, 1), flat=True)
            arrows[name] = (ee, np.outer(force[:, 0], _direction(added.get("direction"))), 0xDD2222)
    if "avcb" in act and robot.suspension_frames and np.any(act["avcb"]):
        pos = robot.frame_positions(q, list(robot.suspension_frames))
        forces = _series(result, "active.avcb", (n, len(robot.suspension_frames)), flat=True)
        for j, name in enumerate(robot.suspension_frames):
            if np.any(forces[:, j]):
                vec = np.zeros((n, 3))
                vec[:, 2] = forces[:, j]
                arrows[f"avcb_{name}"] = (pos[:, j], vec, 0x2255DD)
    scen = result.meta.get("scenario")
    scen = scen if isinstance(scen, dict) else {}
    title = f"fbmm {scen.get('name', robot.name)} / {scen.get('vibration', '')}".strip(" /")
    return write_replay(path, robot.model, robot.visual_model, t, q, fps=fps, surfaces=surfaces, arrows=arrows,
                        ee_path=ee, title=title, progress=progress, server=server)


def _series(result: Result, name: str, shape: tuple[int | None, ...], *, flat: bool = False) -> np.ndarray:
    """The series ``name`` as finite floats of ``shape`` (None: any length), or a ResultFileError saying why not.

    With ``flat``, every dimension after the first is flattened (an actuator's points) before the comparison.
    """
    if name not in result.arrays:
        raise ResultFileError(f"the result has no series {name!r}, which a replay needs (series: "
                              f"{', '.join(sorted(result.arrays)) or 'none'})")
    arr = np.asarray(result.arrays[name])
    if flat and arr.ndim >= 1:
        arr = arr.reshape(arr.shape[0], -1) if arr.shape[0] else arr.reshape(0, 0)
    want = "(" + ", ".join("N" if d is None else str(d) for d in shape) + ")"
    if arr.ndim != len(shape) or any(d is not None and d != k for d, k in zip(shape, arr.shape, strict=True)):
        raise ResultFileError(f"the result's series {name!r} has shape {arr.shape}; a replay needs {want}")
    if arr.dtype.kind not in "biuf" or not np.all(np.isfinite(arr)):
        raise ResultFileError(f"the result's series {name!r} holds values that are not finite numbers")
    return arr.astype(float, copy=False)


def _direction(raw: Any) -> np.ndarray:
    """An added actuator's recorded direction as 3 finite numbers, or a ResultFileError."""
    try:
        d = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        d = np.zeros(0)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise ResultFileError("the result's meta['added_actuators'] gives an actuator a direction that is not 3 "
                              "finite numbers")
    return d


def _surfaces(raw: Any) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The result's ``meta['surfaces']`` as (name, point, normal), or a ResultFileError naming what is malformed."""
    if not raw:
        return []
    if not isinstance(raw, list):
        raise ResultFileError(f"the result's meta['surfaces'] is a {type(raw).__name__}, not a list of surfaces")
    out = []
    for i, s in enumerate(raw):
        try:
            name, point, normal = s["name"], np.asarray(s["point"], dtype=float), np.asarray(s["normal"], dtype=float)
        except (TypeError, KeyError, ValueError):
            raise ResultFileError(f"the result's meta['surfaces'][{i}] is not a surface (name, point, "
                                  "normal)") from None
        if not isinstance(name, str) or point.shape != (3,) or normal.shape != (3,) \
                or not np.all(np.isfinite(point)) or not np.all(np.isfinite(normal)) or not np.any(normal):
            raise ResultFileError(f"the result's meta['surfaces'][{i}] is not a surface (a name, a finite point and "
                                  "a nonzero normal, 3 numbers each)")
        out.append((name, point, normal))
    return out
