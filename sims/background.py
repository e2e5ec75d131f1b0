"""Work handed to other processes while this one goes on (the figures of ``fbmm reproduce``).

:class:`Background` is a small pool of worker processes made by ``fork``: the children start with every module this
process has imported (matplotlib, Pinocchio, fbmm), so a task costs its own work and the pickling of its arguments,
not an interpreter start and a second import of the toolkit (about a second). ``fork`` is the safe choice only on
Linux and only in a process with one thread: a thread holding a lock at the moment of the fork would leave that
lock held forever in the child. Everywhere else (macOS, Windows, one CPU, a process that already runs threads)
there is no pool and :meth:`Background.submit` runs the call in this process, so a caller writes the same code for
both and gets the same results, only later. :meth:`Background.finish` collects the results with this process
helping: once its own work is done it runs the calls no worker has started yet, rather than waiting idle.

The workers are forked when the pool is made (not at the first task), so make it before starting threads or helper
processes whose handles the children should not inherit; they ignore SIGINT (Ctrl-C reaches this process, which
stops them) and are stopped by :meth:`Background.close` (or the ``with`` block's end).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from types import TracebackType
from typing import Any, TypeVar

from fbmm.errors import ParameterError

__all__ = ["Background", "available_cpus"]

T = TypeVar("T")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else ``os.cpu_count()``)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _worker_start(initializer: Callable[[], None] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it stops the pool
    if initializer is not None:
        initializer()


def _nothing() -> None:
    return None


class Background:
    """Run picklable calls in forked worker processes, or here when forking is not safe.

    Args:
        workers: Worker processes; default :func:`available_cpus` (this process keeps working beside them, and the
            OS shares the CPUs). ``0`` runs every call in this process.
        initializer: Called once in each worker when it starts (e.g. to warm a cache), not in this process.

    Attributes:
        workers: The worker processes running (0 when the calls run here).
        why_inline: Why there is no pool (empty when there is one).
    """

    def __init__(self, workers: int | None = None, *, initializer: Callable[[], None] | None = None) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
            raise ParameterError("workers", workers, "an integer >= 0, or None for the available CPUs")
        wanted = available_cpus() if workers is None else workers
        self._pool: ProcessPoolExecutor | None = None
        self.why_inline = self._why_inline(wanted, workers is None)
        if not self.why_inline:
            self._pool = ProcessPoolExecutor(max_workers=wanted, mp_context=multiprocessing.get_context("fork"),
                                             initializer=_worker_start, initargs=(initializer,))
            # ProcessPoolExecutor forks every worker at the first submit, before its own manager thread starts:
            # submit one empty task now, while this process has a single thread.
            self._pool.submit(_nothing)
        self.workers = wanted if self._pool is not None else 0

    @staticmethod
    def _why_inline(wanted: int, default: bool) -> str:
        if wanted == 0:
            return "workers=0"
        if default and wanted < 2:
            return "one CPU"
        if not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods():
            return f"fork is not the safe start method on {sys.platform}"
        if threading.active_count() > 1:
            return f"this process runs {threading.active_count()} threads (forking it is not safe)"
        return ""

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Start ``fn(*args)`` in a worker (or run it now, here); returns its future.

        With a pool, ``fn`` and ``args`` are pickled to the worker (``fn``: a module-level function, or a
        ``functools.partial`` of one). A pool whose worker died (killed, out of memory) runs this and later calls
        here instead.
        """
        if self._pool is not None:
            try:
                return self._pool.submit(fn, *args)
            except BrokenProcessPool:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool, self.workers, self.why_inline = None, 0, "a worker process died"
        return self._here(fn, *args)

    @staticmethod
    def _here(fn: Callable[..., T], *args: Any) -> Future[T]:
        """Run ``fn(*args)`` in this process; its result or exception in a done future, as a worker's would be."""
        future: Future[T] = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # noqa: BLE001 - handed to the caller through the future, as a pool would
            future.set_exception(exc)
        return future

    @staticmethod
    def results(futures: Sequence[Future[T]], retry: Sequence[Callable[[], T]] | None = None) -> list[T]:
        """The results of ``futures`` in order; the first exception raised by a call is raised here.

        ``retry[i]`` (optional) is called here instead when the worker of ``futures[i]`` died before answering.
        """
        out: list[T] = []
        for i, fut in enumerate(futures):
            try:
                out.append(fut.result())
            except BrokenProcessPool:
                if retry is None:
                    raise
                out.append(retry[i]())
        return out

    def finish(self, futures: Sequence[Future[T]], calls: Sequence[Callable[[], T]]) -> list[T]:
        """The results of ``futures`` in order, this process helping: the calls no worker has started yet run here.

        ``calls[i]`` is the call of ``futures[i]`` (e.g. the ``functools.partial`` that was submitted). Working
        from the last future back, each one still waiting in the pool is cancelled and its call run here, so that
        this process, its own work done, shares the rest with the workers (which take them from the first)
        instead of waiting idle; a call whose worker died also runs here. The first exception raised by a call,
        in the order of ``futures``, is raised here.
        """
        if len(calls) != len(futures):
            raise ValueError(f"finish: {len(futures)} futures but {len(calls)} calls")
        done = list(futures)
        for i in reversed(range(len(done))):
            if done[i].cancel():  # not started by a worker: do it here
                done[i] = self._here(calls[i])
        return self.results(done, calls)

    def close(self) -> None:
        """Stop the workers (waiting for the tasks they have started). Idempotent."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self.workers = 0

    def __enter__(self) -> Background:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Background(workers={self.workers}" + (f", inline: {self.why_inline})" if self.why_inline else ")")
