"""Replays of saved results: rebuild the robot from the result's URDF text and animate it."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fbmm.files import output_file
from fbmm.result import Result
from fbmm.viz.replay import write_replay
from fbmm.viz.server import MeshcatServer
from fbmm.viz.static_scene import StaticScene

__all__ = ["replay_from_result", "robot_from_result"]


def robot_from_result(result: Result) -> Any:
    """The :class:`fbmm.Robot` a result was computed with (:meth:`fbmm.Result.robot`)."""
    return result.robot()


def replay_from_result(result: Result, path: str | Path, *, fps: float = 30.0,
                       progress: Callable[[float], None] | None = None,
                       server: MeshcatServer | StaticScene | None = None) -> Path:
    """Write a standalone HTML replay of ``result``: robot, surfaces, EE path and force arrows.

    Arrows: the surface force on the EE (green), the AVEE force (red) and the AVCB forces at the base
    suspension points (blue), each with a length that follows the force (0.05 m/N) and drawn only if that force
    is nonzero at some sample (a run without AVEE records its channel as zeros). ``progress`` gets the
    fraction of the export done, and ``server`` is the scene to build it on (both
    :func:`fbmm.viz.replay.write_replay`). The folder of ``path`` is created if need be
    (:func:`fbmm.files.output_folder`).
    """
    output_file(path, "path")
    robot = robot_from_result(result)
    t, q, ee = result.t, result.q, result.ee_position
    arrows: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
    if np.any(result.contact_force):
        arrows["contact"] = (ee, np.asarray(result.contact_force), 0x22AA22)
    surfaces = result.meta.get("surfaces") or []
    act = result.series("active")
    if "avee" in act and surfaces and np.any(act["avee"]):
        normal = np.asarray(surfaces[0]["normal"])
        arrows["avee"] = (ee, np.outer(act["avee"].reshape(-1), normal), 0xDD2222)
    if "avcb" in act and robot.suspension_frames and np.any(act["avcb"]):
        pos = robot.frame_positions(q, list(robot.suspension_frames))
        forces = np.reshape(act["avcb"], (len(t), -1))
        for j, name in enumerate(robot.suspension_frames):
            if np.any(forces[:, j]):
                vec = np.zeros((len(t), 3))
                vec[:, 2] = forces[:, j]
                arrows[f"avcb_{name}"] = (pos[:, j], vec, 0x2255DD)
    surf = [(s["name"], s["point"], s["normal"]) for s in surfaces]
    scen = result.meta.get("scenario") or {}
    title = f"fbmm {scen.get('name', robot.name)} / {scen.get('vibration', '')}".strip(" /")
    return write_replay(path, robot.model, robot.visual_model, t, q, fps=fps, surfaces=surf, arrows=arrows,
                        ee_path=ee, title=title, progress=progress, server=server)
