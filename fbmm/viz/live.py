"""Live view: show a run in meshcat while it is computed (server on 127.0.0.1, stopped when done)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fbmm.validation import check_positive

__all__ = ["LiveView"]


class LiveView:
    """A meshcat window following a simulation.

    Starts fbmm's loopback-only meshcat server (:func:`fbmm.viz.server.start_meshcat_server`), prints its URL,
    and redraws the robot at most ``rate`` times per second of simulated time; with ``realtime`` it also
    sleeps so that simulated time does not run ahead of the wall clock. :meth:`close` (also on errors and
    Ctrl-C, through the caller's ``finally``) stops the server.

    Args:
        robot: the :class:`fbmm.Robot`.
        surfaces: surfaces to draw (objects with ``point`` and ``normal``).
        rate: redraws per simulated second, > 0.
        realtime: pace the run to real time.
        host: address the server binds (loopback by default).
    """

    def __init__(self, robot: Any, surfaces: Sequence[Any] = (), *, rate: float = 30.0, realtime: bool = False,
                 host: str = "127.0.0.1") -> None:
        from fbmm.viz.scene import add_plane, load_robot
        from fbmm.viz.server import start_meshcat_server

        self.rate = check_positive("rate", rate, "Hz")
        self.realtime = bool(realtime)
        self.server = start_meshcat_server(host=host)
        try:
            self.vis = self.server.visualizer()
            self.viz = load_robot(self.vis, robot.model, robot.visual_model, q=robot.q0)
            for i, s in enumerate(surfaces):
                add_plane(self.vis, f"surface_{i}", np.asarray(s.point), np.asarray(s.normal))
        except BaseException:
            self.server.close()
            raise
        print(f"fbmm: live view at {self.server.web_url}")
        self._last = -np.inf
        self._t0_wall: float | None = None

    def observe(self, t: float, q: np.ndarray) -> None:
        """Redraw at time ``t`` [s] if due (rate-limited), pacing to real time if asked."""
        if t - self._last < 1.0 / self.rate:
            return
        self._last = t
        if self._t0_wall is None:
            self._t0_wall = time.monotonic() - t
        if self.realtime:
            ahead = (self._t0_wall + t) - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
        self.viz.display(q)

    def progress_hook(self, progress: Callable[[float], None]) -> Callable[[float], None]:
        """The progress callback to pass on (unchanged; the view draws through :meth:`observe`)."""
        return progress

    def close(self) -> None:
        """Stop the meshcat server."""
        self.server.close()
