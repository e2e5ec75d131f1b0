"""A meshcat scene kept in this process, for standalone pages: no server process, the same page.

A replay file is the page meshcat's server assembles from its scene tree (``Visualizer.static_html()``): the
viewer's JavaScript and every stored command as msgpack bytes. Starting that server (a second Python process
importing tornado and pyzmq) and sending it every command cost more than the rest of an export (about a second
of CPU for the two replays of ``fbmm reproduce``). :class:`StaticScene` runs the server's own request handler,
``meshcat.servers.zmqserver.ZMQWebSocketBridge.handle_zmq``, in this process on a bridge that has no sockets and
no browsers: the same scene tree, the same caching of repeated objects, the same page, byte for byte (tested
against a real server), and no process to start or stop.

Only the commands a static page needs arrive here (``set_object``, ``set_transform``, ``set_property``,
``set_animation``, ``delete`` and ``get_scene``); a live view in a browser still needs
:class:`fbmm.viz.server.MeshcatServer`.
"""

from __future__ import annotations

import warnings
from typing import Any

from .server import MeshcatServerError, command_frames, import_meshcat

__all__ = ["StaticScene"]


class _Reply:
    """Stands in for the bridge's ZMQ socket: keeps the answer to the request being handled."""

    def __init__(self) -> None:
        self.last: bytes | None = None

    def send(self, data: bytes) -> None:
        self.last = bytes(data)


def _bridge() -> Any:
    with warnings.catch_warnings():
        # meshcat's server module imports zmq.eventloop.ioloop, which pyzmq >= 17 flags as deprecated
        warnings.simplefilter("ignore", DeprecationWarning)
        import_meshcat()
        from meshcat.servers import zmqserver  # meshcat's server (the extra "viz"): its handler and scene tree

    bridge = zmqserver.ZMQWebSocketBridge.__new__(zmqserver.ZMQWebSocketBridge)  # no sockets, no web server
    bridge.tree = zmqserver.SceneTree()
    bridge.websocket_pool = set()
    bridge.zmq_socket = _Reply()
    return bridge


class _Window:
    """The part of ``meshcat.visualizer.ViewerWindow`` a ``meshcat.Visualizer`` uses to build a page."""

    def __init__(self, bridge: Any) -> None:
        self._bridge = bridge
        self.web_url = ""
        self.zmq_url = ""

    def _request(self, frames: list[bytes]) -> bytes:
        reply: _Reply = self._bridge.zmq_socket
        reply.last = None
        self._bridge.handle_zmq(frames)
        if reply.last is None:
            raise MeshcatServerError(f"meshcat's scene did not answer the request {frames[0]!r}")
        return reply.last

    def send(self, command: Any) -> None:
        frames = command_frames(command)
        answer = self._request(frames)
        if answer != b"ok":
            raise MeshcatServerError(f"meshcat's scene refused a {frames[0].decode()} command: {answer[:200]!r}")

    def get_scene(self) -> str:
        return self._request([b"get_scene"]).decode("utf-8")


class StaticScene:
    """A meshcat scene in this process, from which standalone HTML pages are written.

    Used like :class:`fbmm.viz.server.MeshcatServer` by :func:`fbmm.viz.replay.write_replay` (``server=``): one
    scene can serve several exports in turn (each clears it first). A context manager; :meth:`close` does nothing
    but mark it closed, as there is no process.

    Raises:
        ImportError: meshcat is not installed (the extra "viz").
        MeshcatServerError: this meshcat's server module has not the handler this relies on (then use a
            :class:`~fbmm.viz.server.MeshcatServer`).
    """

    def __init__(self) -> None:
        try:
            self._bridge = _bridge()
        except (AttributeError, TypeError) as exc:
            raise MeshcatServerError(f"this meshcat's server cannot build a scene in-process: {exc}") from exc
        self._closed = False

    def visualizer(self) -> Any:
        """A ``meshcat.Visualizer`` drawing into this scene (``static_html()`` gives the page)."""
        if self._closed:
            raise MeshcatServerError("the static scene is closed")
        return import_meshcat().Visualizer(window=_Window(self._bridge))

    def close(self) -> None:
        """Mark the scene closed (nothing to stop). Idempotent."""
        self._closed = True

    def __enter__(self) -> StaticScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"StaticScene({'closed' if self._closed else 'open'})"
