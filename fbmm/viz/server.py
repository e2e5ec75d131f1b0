"""A meshcat server bound to loopback only, always stopped when we are done with it.

:func:`start_meshcat_server` runs :mod:`fbmm.viz._meshcat_server` (meshcat's own ZMQ ↔ websocket bridge with
both sockets bound to one address) in a child process and returns a :class:`MeshcatServer` that owns it. The
server is stopped — SIGTERM, wait, SIGKILL on timeout — by :meth:`MeshcatServer.close`, on leaving a ``with``
block (also through an exception or ``KeyboardInterrupt``), at interpreter exit (``atexit``), and by the child
itself when its parent process dies.

By default both the ZMQ socket and the HTTP/websocket port listen on ``127.0.0.1`` only; another address is
used only when the caller passes it explicitly as ``host``.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import os
import queue
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path
from types import TracebackType
from typing import IO, Any, cast

from ..errors import FbmmError, ParameterError
from ._meshcat_server import BROWSERS_COMMAND

__all__ = ["MeshcatServer", "MeshcatServerError", "command_frames", "import_meshcat", "packb", "start_meshcat_server"]

_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def packb(data: Any) -> bytes:
    """The msgpack bytes of a lowered meshcat command (``command.lower()``), as the viewer reads them.

    meshcat packs with ``umsgpack``, pure Python: the 48 commands of a spatial replay (its animation holds thousands
    of transforms) took 127 ms to pack. The C ``msgpack`` package (a dependency of the extra "viz") gives the same
    bytes in 3.4 ms (same encodings for every type meshcat lowers to, ``umsgpack.Ext`` as ``msgpack.ExtType``;
    tested on every command of a replay); without it, umsgpack.
    """
    import umsgpack  # meshcat's packer (the extra "viz"): the type of its typed-array extensions

    try:
        import msgpack  # the C packer (the extra "viz")
    except ImportError:
        return cast(bytes, umsgpack.packb(data))

    def ext(obj: Any) -> Any:
        if isinstance(obj, umsgpack.Ext):
            return msgpack.ExtType(obj.type, obj.data)
        raise TypeError(f"meshcat command: cannot pack {type(obj).__name__}")

    return cast(bytes, msgpack.packb(data, default=ext, use_bin_type=True))


def command_frames(command: Any) -> list[bytes]:
    """The three ZMQ frames of a meshcat command as meshcat's server reads them: type, path, packed data."""
    data = command.lower()
    return [data["type"].encode("utf-8"), data["path"].encode("utf-8"), packb(data)]


def import_meshcat() -> Any:
    """Import and return the ``meshcat`` package, silencing only its own import-time deprecation warning.

    meshcat 0.3.2 imports ``zmq.eventloop.ioloop``, which pyzmq ≥ 17 flags with a ``DeprecationWarning``
    on import; under ``-W error`` that import would fail although nothing is wrong.

    Returns:
        module: The ``meshcat`` package.
    """
    with warnings.catch_warnings():  # meshcat is the optional extra "viz": imported here, when first needed
        warnings.filterwarnings("ignore", message=r"zmq\.eventloop\.ioloop is deprecated",
                                category=DeprecationWarning)
        import meshcat
        import meshcat.animation
        import meshcat.commands
        import meshcat.geometry
        import meshcat.path
        import meshcat.visualizer
    return meshcat


class MeshcatServerError(FbmmError):
    """The meshcat server process could not be started (or died before it was ready)."""


def _check_port(name: str, port: int | None) -> int | None:
    if port is None:
        return None
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ParameterError(name, port, "None (pick a free port) or an integer in [1, 65535]")
    return port


class MeshcatServer:
    """A running meshcat ZMQ/web server in a child process (use :func:`start_meshcat_server`).

    Args:
        host: Address both sockets bind to.
        zmq_port, web_port: TCP ports; ``None`` lets the server pick free ones.
        timeout: How long to wait for the server to report its URLs [s].
        wait: Wait for the server to be ready before returning (default). With False the process is started and
            :meth:`ready` (called by :meth:`visualizer`) waits for it later, so that its start-up (about a second of
            imports in the child) overlaps the caller's own work; ``zmq_url`` and ``web_url`` are empty until then.

    Attributes:
        host: The address both sockets are bound to.
        zmq_url: ZMQ endpoint for ``meshcat.Visualizer(zmq_url=...)``, e.g. ``tcp://127.0.0.1:41234``.
        web_url: Page to open in a browser for the live view, e.g. ``http://127.0.0.1:43210/static/``.
    """

    def __init__(self, host: str = "127.0.0.1", zmq_port: int | None = None, web_port: int | None = None,
                 *, timeout: float = 30.0, wait: bool = True) -> None:
        if not isinstance(host, str) or not host.strip():
            raise ParameterError("host", host, "a non-empty address string, e.g. '127.0.0.1'")
        if not timeout > 0:
            raise ParameterError("timeout", timeout, "a positive number of seconds")
        _check_port("zmq_port", zmq_port)
        _check_port("web_port", web_port)
        self.host = host.strip()
        self.zmq_url = self.web_url = ""
        self._windows: list[Any] = []
        self._query: Any = None  # a ZMQ socket for fbmm's own requests (browsers), made when first needed
        self._closed = False
        args = [sys.executable, "-u", "-m", "fbmm.viz._meshcat_server", "--host", self.host,
                "--parent-pid", str(os.getpid())]
        if zmq_port is not None:
            args += ["--zmq-port", str(zmq_port)]
        if web_port is not None:
            args += ["--web-port", str(web_port)]
        self._stderr: IO[bytes] = tempfile.TemporaryFile(prefix="fbmm-meshcat-", suffix=".log")
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH", "")) if p)
        self._proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=self._stderr, env=env, start_new_session=True)
        atexit.register(self.close)
        self._timeout = timeout
        if wait:
            self.ready()

    def ready(self) -> MeshcatServer:
        """Wait until the server has reported its URLs (at once if it already has); returns the server.

        Raises:
            MeshcatServerError: If the server did not come up within the timeout (the server is then stopped).
        """
        if not self.zmq_url:
            try:
                self.zmq_url, self.web_url = self._read_urls(self._timeout)
            except BaseException:
                self.close()
                raise
        return self

    # -- start-up -------------------------------------------------------------------------------------------
    def _read_urls(self, timeout: float) -> tuple[str, str]:
        lines: queue.Queue[str | None] = queue.Queue()
        stdout = self._proc.stdout
        assert stdout is not None

        def reader() -> None:
            for raw in stdout:
                lines.put(raw.decode("utf-8", "replace").strip())
            lines.put(None)  # EOF: the process exited (or closed stdout) before reporting

        threading.Thread(target=reader, name="fbmm-meshcat-startup", daemon=True).start()
        found: dict[str, str] = {}
        try:
            while len(found) < 2:
                line = lines.get(timeout=timeout)
                if line is None:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        self._proc.wait(timeout=5.0)
                    break
                key, sep, value = line.partition("=")
                if sep and key in ("zmq_url", "web_url"):
                    found[key] = value
        except queue.Empty:
            pass
        if len(found) < 2:
            raise MeshcatServerError(
                f"meshcat server on {self.host!r} did not start within {timeout:g} s "
                f"(exit code {self._proc.poll()}): {self._stderr_tail()}")
        return found["zmq_url"], found["web_url"]

    def _stderr_tail(self, n: int = 2000) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._stderr.flush()
            self._stderr.seek(0)
            return self._stderr.read().decode("utf-8", "replace")[-n:].strip() or "(no output)"
        return "(no output)"

    # -- state ----------------------------------------------------------------------------------------------
    @property
    def pid(self) -> int:
        """Process id of the server process."""
        return self._proc.pid

    @property
    def running(self) -> bool:
        """Whether the server process is alive."""
        return self._proc.poll() is None

    def visualizer(self, *, timeout: float = 120.0) -> Any:
        """Return a ``meshcat.Visualizer`` connected to this server.

        Args:
            timeout: Receive timeout of the ZMQ request socket [s]: a request to a server that died fails with
                ``zmq.Again`` after this long instead of blocking forever.

        Returns:
            meshcat.Visualizer: The visualizer; its ZMQ socket is closed when this server is closed.
        """
        if self._closed or not self.running:
            raise MeshcatServerError("the meshcat server is not running")
        self.ready()
        import zmq  # meshcat's transport (the extra "viz"), imported with it

        meshcat = import_meshcat()
        ViewerWindow = meshcat.visualizer.ViewerWindow  # noqa: N806

        rcvtimeo = int(timeout * 1000)

        class _Window(ViewerWindow):  # type: ignore[misc,valid-type]
            # meshcat reconnects once after asking for the web URL and leaks the first socket; close it.
            def connect_zmq(self) -> None:
                old = getattr(self, "zmq_socket", None)
                if old is not None:
                    old.close(linger=0)
                super().connect_zmq()
                self.zmq_socket.setsockopt(zmq.RCVTIMEO, rcvtimeo)
                self.zmq_socket.setsockopt(zmq.LINGER, 0)

            # meshcat's send, packing with packb (the C msgpack when installed) instead of pure-Python umsgpack.
            def send(self, command: Any) -> None:
                self.zmq_socket.send_multipart(command_frames(command))
                self.zmq_socket.recv()

        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints "You can open the visualizer..."
            window = _Window(self.zmq_url, start_server=False, server_args=[])
        self._windows.append(window)
        return meshcat.Visualizer(window=window)

    def browsers(self, *, timeout: float = 5.0) -> int:
        """The number of browsers connected to the viewer page now (websockets of the server).

        Args:
            timeout: How long to wait for the server's answer [s].

        Raises:
            MeshcatServerError: If the server is not running or does not answer.
        """
        if self._closed or not self.running:
            raise MeshcatServerError("the meshcat server is not running")
        self.ready()
        import zmq  # meshcat's transport (the extra "viz")

        if self._query is None:
            self._query = zmq.Context.instance().socket(zmq.REQ)
            self._query.setsockopt(zmq.LINGER, 0)
            self._query.setsockopt(zmq.RCVTIMEO, int(timeout * 1000))
            self._query.connect(self.zmq_url)
        try:
            self._query.send(BROWSERS_COMMAND)
            return int(self._query.recv().decode("ascii"))
        except (zmq.ZMQError, ValueError) as exc:
            self._query.close(linger=0)  # a REQ socket without its answer cannot ask again
            self._query = None
            raise MeshcatServerError(f"the meshcat server did not say how many browsers it has: {exc}") from exc

    # -- shutdown -------------------------------------------------------------------------------------------
    def close(self, timeout: float = 5.0) -> None:
        """Stop the server: SIGTERM, wait up to ``timeout`` seconds, then SIGKILL. Idempotent.

        Args:
            timeout: Grace period before the process is killed [s].
        """
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)
        for window in self._windows:
            with contextlib.suppress(Exception):
                window.zmq_socket.close(linger=0)
        self._windows.clear()
        if self._query is not None:
            with contextlib.suppress(Exception):
                self._query.close(linger=0)
            self._query = None
        proc = self._proc
        try:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        finally:
            for stream in (proc.stdout, self._stderr):
                if stream is not None:
                    with contextlib.suppress(Exception):
                        stream.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            if not self._closed:
                self.close()

    def __repr__(self) -> str:
        state = "running" if not self._closed and self.running else "stopped"
        return (f"MeshcatServer(pid={self._proc.pid}, zmq_url={self.zmq_url!r}, web_url={self.web_url!r}, "
                f"{state})")


def start_meshcat_server(host: str = "127.0.0.1", zmq_port: int | None = None, web_port: int | None = None,
                         *, timeout: float = 30.0, wait: bool = True) -> MeshcatServer:
    """Start a meshcat ZMQ/web server whose sockets listen on ``host`` only (loopback by default).

    Args:
        host: Address both the ZMQ socket and the HTTP/websocket port bind to. Defaults to ``127.0.0.1``; pass
            another address only if the viewer must be reachable from elsewhere.
        zmq_port: ZMQ port; ``None`` picks a free one.
        web_port: HTTP/websocket port; ``None`` picks a free one.
        timeout: How long to wait for the server to be ready [s].
        wait: Wait until it is ready (default); with False, :meth:`MeshcatServer.ready` waits when it is first needed.

    Returns:
        MeshcatServer: The running server; use it as a context manager or call :meth:`MeshcatServer.close`.

    Raises:
        ParameterError: On a bad host, port or timeout.
        MeshcatServerError: If the server does not come up (e.g. the port is taken).

    Examples:
        >>> with start_meshcat_server() as server:          # doctest: +SKIP
        ...     vis = server.visualizer()
        ...     print(server.web_url)                       # open this page for the live view
    """
    return MeshcatServer(host, zmq_port, web_port, timeout=timeout, wait=wait)
