"""sims.background: calls in forked workers, or here when forking is not safe; the same results either way."""

from __future__ import annotations

import functools
import os
import pickle
import signal
import sys
import threading
import time

import numpy as np
import pytest

import fbmm
from fbmm.errors import ParameterError
from sims.background import Background, available_cpus

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks on Linux only")


def _square(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def _fail(message: str) -> None:
    raise KeyError(message)


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _no_other_threads() -> None:
    deadline = time.monotonic() + 10.0  # a pool shut down without waiting (a dead worker's) ends its threads soon
    while threading.active_count() > 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    if threading.active_count() > 1:
        pytest.skip("other tests left threads running: the pool would (rightly) not fork")


@linux
def test_calls_run_in_worker_processes_and_come_back_in_order() -> None:
    _no_other_threads()
    with Background(workers=2) as bg:
        assert bg.workers == 2 and not bg.why_inline
        futures = [bg.submit(_square, i) for i in range(6)]
        results = Background.results(futures)
    assert [r[0] for r in results] == [i * i for i in range(6)]
    assert os.getpid() not in {r[1] for r in results}
    assert bg.workers == 0  # closed


def test_workers_0_runs_here_with_the_same_results() -> None:
    with Background(workers=0) as bg:
        assert bg.workers == 0 and bg.why_inline == "workers=0"
        results = Background.results([bg.submit(_square, i) for i in range(3)])
    assert results == [(0, os.getpid()), (1, os.getpid()), (4, os.getpid())]


@pytest.mark.parametrize("workers", [0, 1])
def test_an_exception_reaches_the_caller_with_its_type(workers: int) -> None:
    if workers:
        _no_other_threads()
    with Background(workers=workers) as bg:
        fut = bg.submit(_fail, "no such figure")
        with pytest.raises(KeyError, match="no such figure"):
            Background.results([fut])


@linux
def test_a_dead_worker_leaves_its_call_to_the_retry_and_later_calls_run_here() -> None:
    _no_other_threads()
    with Background(workers=1) as bg:
        dead = bg.submit(_die)
        assert Background.results([dead], retry=[lambda: "done here"]) == ["done here"]
        later = bg.submit(_square, 3)
        assert later.result() == (9, os.getpid())
        assert bg.why_inline == "a worker process died"


def _slow(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def _pid() -> int:
    return os.getpid()


@linux
def test_finish_runs_here_what_no_worker_has_started_and_keeps_the_order() -> None:
    _no_other_threads()
    calls = [functools.partial(_slow, 1.5)] + [functools.partial(_pid)] * 4 + [functools.partial(_fail, "late")]
    with Background(workers=1) as bg:
        futures = [bg.submit(c) for c in calls[:-1]]
        while not futures[0].running():  # handed to the worker (the pool hands calls over in its own thread)
            time.sleep(0.01)
        pids = bg.finish(futures, calls[:-1])
        # the worker is busy with the first call (and holds at most one more queued): the last ones ran here
        assert pids[0] != os.getpid() and pids[-1] == os.getpid() and pids[-2] == os.getpid()
        assert all(f.done() for f in futures)
        # a call that fails here raises as it would from a worker, after the results before it are in
        futures = [bg.submit(c) for c in calls[-3:]]
        with pytest.raises(KeyError, match="late"):
            bg.finish(futures, calls[-3:])
        with pytest.raises(ValueError, match="futures"):
            bg.finish(futures, calls)
    with Background(workers=0) as bg:  # no pool: every call ran at submit, finish only collects them
        assert bg.finish([bg.submit(c) for c in calls[1:3]], calls[1:3]) == [os.getpid()] * 2


@linux
def test_finish_redoes_here_the_call_of_a_dead_worker() -> None:
    _no_other_threads()
    with Background(workers=1) as bg:
        dead = bg.submit(_die)
        assert bg.finish([dead], [lambda: "done here"]) == ["done here"]


def test_a_process_with_threads_is_not_forked() -> None:
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        with Background(workers=2) as bg:
            assert bg.workers == 0
            assert "threads" in bg.why_inline or "fork" in bg.why_inline
            assert bg.submit(_square, 2).result() == (4, os.getpid())
    finally:
        stop.set()
        thread.join()


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_bad_worker_counts_are_refused(bad: object) -> None:
    with pytest.raises(ParameterError, match="workers"):
        Background(workers=bad)  # type: ignore[arg-type]


def test_available_cpus_is_positive() -> None:
    assert available_cpus() >= 1


def test_a_result_pickles_as_it_saves_and_rebuilds_its_robot() -> None:
    """Results cross to the figure workers pickled: the arrays and the metadata, not the robot's native caches."""
    robot = fbmm.load_robot("planar")
    res = fbmm.simulate(robot, duration=0.05, dt=1e-3)
    back = pickle.loads(pickle.dumps(res))
    assert set(back.arrays) == set(res.arrays)
    for k, v in res.arrays.items():
        np.testing.assert_array_equal(back.arrays[k], v)
        assert not back.arrays[k].flags.writeable
    assert back.meta == res.meta
    rebuilt = back.robot()
    assert rebuilt is not robot and rebuilt.nq == robot.nq
    np.testing.assert_allclose(rebuilt.ee_position(res.q[-1]), robot.ee_position(res.q[-1]), atol=1e-12)
