"""Visualisation: a loopback-only meshcat server, robots and scene helpers in meshcat, standalone replays.

Independent of the simulator: everything here takes plain arrays and Pinocchio models. Needs the ``viz`` extra
(``meshcat``); the browser helpers also need ``selenium`` and Debian's ``chromium`` + ``chromium-driver``.
Submodules import meshcat lazily, so ``import fbmm.viz`` is cheap.
"""

from __future__ import annotations

from .browser import screenshot_replay
from .replay import write_replay
from .scene import add_path, add_plane, load_robot, set_arrow
from .server import MeshcatServer, MeshcatServerError, start_meshcat_server

__all__ = [
    "MeshcatServer",
    "MeshcatServerError",
    "add_path",
    "add_plane",
    "load_robot",
    "screenshot_replay",
    "set_arrow",
    "start_meshcat_server",
    "write_replay",
]
