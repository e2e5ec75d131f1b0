"""Writing files so that a reader never sees half of one: the one atomic write every fbmm file goes through.

:func:`atomic_write` writes into a temporary file in the destination's folder, flushes it and calls ``fsync``
on it, gives it the usual ``0o644`` permissions, renames it over the destination with ``os.replace`` (atomic on
POSIX and Windows when both are on one file system) and calls ``fsync`` on the folder, so the rename itself
survives a power cut. A failure at any point removes the temporary file and leaves the destination as it was.
Results (:meth:`fbmm.Result.save`), replays, screenshots and the sweep table's rewrite use it.

:func:`output_folder` checks (and creates) the folder a user named for output, and :func:`output_file` the
folder of a file to write, before anything is computed or written there, so that a path under a file, or a folder
without write permission, is a :class:`~fbmm.errors.ParameterError` naming the parameter instead of an ``OSError``
after the work.

:func:`check_size` is the other direction: the one bound on a file fbmm reads whole (a mesh, a texture, a result's
metadata), checked before it is read.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from fbmm.errors import ParameterError

__all__ = ["atomic_write", "output_folder", "output_file", "check_size"]

_WRITABLE = "a folder that exists or can be created, and that can be written to"


def atomic_write(path: str | os.PathLike[str], data: bytes | str | Callable[[BinaryIO], object]) -> Path:
    """Replace ``path`` with new contents atomically.

    Args:
        path: the destination file; its folder must exist.
        data: the contents: bytes, text (written as UTF-8), or a function that writes them into the binary
            file object it is given (e.g. ``lambda f: np.savez_compressed(f, **arrays)``).

    Returns:
        The destination as a :class:`~pathlib.Path`.
    """
    out = Path(path)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, str):
                fh.write(data.encode("utf-8"))
            elif isinstance(data, bytes | bytearray):
                fh.write(data)
            else:
                data(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_folder(out.parent)
    return out


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX; a no-op where folders cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on a directory; the rename has happened
        pass
    finally:
        os.close(fd)


def output_folder(path: str | os.PathLike[str], name: str, *, create: bool = True) -> Path:
    """Make sure the output folder ``path`` exists (or, ``create=False``, could be created) and can be written to.

    Args:
        path: The folder.
        name: The parameter (or command-line option) that named it, for the error message.
        create: Create the folder and its missing parents; ``False`` only checks that they could be created (the
            nearest existing ancestor is a folder this process may write in).

    Returns:
        The folder as a :class:`~pathlib.Path`.

    Raises:
        ParameterError: The folder or one of its ancestors is not a folder (a file), the nearest existing
            ancestor cannot be written to, or the operating system refuses to create it; the message says which.
    """
    folder = Path(path)
    _check_folder(folder, name, str(path), create)
    return folder


def output_file(path: str | os.PathLike[str], name: str, *, create: bool = True) -> Path:
    """:func:`output_folder` for the folder of the file ``path``; the error shows ``path`` itself.

    Returns:
        The file as a :class:`~pathlib.Path`.

    Raises:
        ParameterError: As :func:`output_folder`, about ``name`` = ``path``.
    """
    file = Path(path)
    _check_folder(file.parent, name, str(path), create)
    return file


def _check_folder(folder: Path, name: str, shown: str, create: bool) -> None:
    """The check of :func:`output_folder`, with ``shown`` as the parameter's value in the message."""
    existing = next((p for p in (folder, *folder.parents) if p.exists()), Path.cwd())
    if not existing.is_dir():
        reason = f"{str(existing)!r} is not a folder"
    elif not os.access(existing, os.W_OK | os.X_OK):
        reason = f"no permission to write in {str(existing)!r}"
    else:
        try:
            if create:
                folder.mkdir(parents=True, exist_ok=True)
            return
        except OSError as exc:
            reason = f"{exc.strerror or exc}: {exc.filename!r}" if exc.filename else str(exc)
    raise ParameterError(name, shown, _WRITABLE, f"parameter {name!r} = {shown!r} cannot be written: {reason}")


def check_size(path: Path, limit: int, limit_name: str, what: str, label: str, error: type[Exception]) -> None:
    """Refuse a file of more than ``limit`` bytes before it is read whole.

    Args:
        path: The file (it exists).
        limit: The largest size read [bytes].
        limit_name: The constant that holds ``limit`` (e.g. ``"MAX_MESH_BYTES"``), named in the message.
        what: What the limit is for (e.g. ``"result metadata"``).
        label: How the message names the file.
        error: The exception raised (the caller's: :class:`~fbmm.errors.ModelError` for a description).

    Raises:
        Exception: ``error``, with the size and the limit.
    """
    size = path.stat().st_size
    if size > limit:
        raise error(f"{label} has {size} bytes; fbmm reads {what} of at most {limit} bytes ({limit_name})")
