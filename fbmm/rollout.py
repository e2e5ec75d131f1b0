"""Closed-loop batches on native threads: :func:`rollout` advances many states at once (docs/design.md §8, "Batches").

``fbmm.rollout(sims, states, n, threads=None, record_every=0)`` advances every state by ``n`` steps on a pool of
C++ threads with the GIL released, the native controllers in the loop. ``sims`` is one :class:`fbmm.Simulator`
for all the states, or one per state, so that members can differ in gains, stiffness, surfaces and seeds.

* **Bit-identical to stepping each member alone**, for every thread count: a member's numbers depend only on its
  simulator's setup and its state (the engines' workspaces are scratch), and each member is stepped by one thread.
* **Threads and engines.** A simulator's engine has one workspace, so a simulator shared by several members gets
  one engine per thread (built from the same setup, kept on the simulator for the next batch); thread ``t`` steps
  the members of its contiguous chunk with its engines. A member whose loop calls Python (a Python force element or
  controller) runs on its simulator's own engine, its callbacks taking the GIL: such members take turns with each
  other and with the calling thread's Python, so they run at Python speed and do not scale with threads (the batch
  says so with a :class:`BatchWarning` when they are more than one).
* **Failures stay with their member.** A member that diverges, or whose callback raises, is left at its last
  completed step; the others finish. Then a :class:`~fbmm.errors.RolloutError` reports every failed member by
  index, with its exception (``.errors``) and every member's result (``.results``; partial for the failed ones).
* **Ctrl-C** stops every member at its next step boundary (within about 10 ms); ``KeyboardInterrupt`` is raised
  with each state at a completed step.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from fbmm.core.compiled import NativeEngine, divergence_error
from fbmm.core.extension import engine as native_module
from fbmm.core.recorder import Recorder, record_rows
from fbmm.core.state import State
from fbmm.errors import ParameterError, RolloutError, SimulationDiverged
from fbmm.result import Result
from fbmm.simulator import MAX_RECORDS, MAX_STEPS, Simulator

__all__ = ["rollout", "BatchWarning"]


class BatchWarning(UserWarning):
    """Some members of a batch call Python in their loop: they take turns on the GIL instead of running in parallel."""


def rollout(sims: Simulator | Sequence[Simulator], states: Sequence[State], n: int, *, threads: int | None = None,
            record_every: int = 0) -> list[Result] | None:
    """Advance every state by ``n`` steps on native threads (see the module docstring).

    Args:
        sims: One simulator for every state, or one per state (native engine).
        states: The members (advanced in place); each state once.
        n: Steps per member, an integer in [0, 1e8].
        threads: Worker threads, an integer >= 1 (default: the machine's CPU count); never more than the members.
        record_every: 0: record nothing (return None); k >= 1: record every k-th step of each member and return
            one :class:`~fbmm.result.Result` per member, as ``sim.run(state, n * dt, record_every)`` would.

    Returns:
        None, or the members' results in order.

    Raises:
        ParameterError: a bad argument (named): no states, a state twice, a simulator count that is neither 1 nor
            the number of states, a reference-engine simulator, ``threads`` < 1 or not an integer.
        StateError, ConcurrentUseError: a state that does not fit its simulator or is being stepped elsewhere
            (nothing is run).
        RolloutError: some members failed (the others finished).
    """
    members = _members(sims, states)
    n = _integer("n", n, 0, MAX_STEPS, "steps")
    record_every = _integer("record_every", record_every, 0, MAX_STEPS, "(0: no recording)")
    if threads is None:
        threads = os.cpu_count() or 1
    threads = _integer("threads", threads, 1, 4096, "worker threads")
    threads = min(threads, len(members))
    if record_every and n == 0:
        raise ParameterError("n", n, "at least 1 step when recording (record_every >= 1)")
    if record_every and (n // record_every) > MAX_RECORDS:
        raise ParameterError("record_every", record_every, f"an integer >= {n // MAX_RECORDS + 1} (at most "
                             f"{MAX_RECORDS:.0e} recorded samples per member)")
    for sim, state in members:
        sim.attach(state)
    slow = [i for i, (sim, _) in enumerate(members) if sim._fast_step is None]
    if len(slow) > 1:
        warnings.warn(f"{len(slow)} members of the batch call Python in their loop (a Python force element or "
                      "controller): they take turns on the GIL and do not run in parallel", BatchWarning,
                      stacklevel=2)
    shared = {id(sim) for sim, _ in members if sum(1 for s, _ in members if s is sim) > 1}
    tasks, recorders, natives = [], [], []
    for i, (sim, state) in enumerate(members):
        thread = i * threads // len(members)  # as fbmm::rollout chunks the members
        engine = engine_pool(sim, thread if id(sim) in shared and sim._fast_step is not None else 0)
        recorder = native_rec = hook = None
        if record_every:
            recorder = Recorder(sim.channels(), record_rows(n, record_every), sim.aliases())
            native_rec = engine._bind(recorder, n, record_every)
            if engine._py_elements or engine.controller_in_python:
                def hook(row: int, engine: NativeEngine = engine, state: State = state,
                         recorder: Recorder = recorder) -> None:
                    engine._record_python(state, recorder, row)
        tasks.append((engine._eng, state.core._s, native_rec, bool(record_every), hook, state))
        recorders.append(recorder)
        natives.append(native_rec)
    outcomes = native_module().rollout(tasks, n, threads)
    results: list[Result | None] = []
    errors: dict[int, BaseException] = {}
    for i, ((sim, state), (status, exc), recorder, native_rec) in enumerate(
            zip(members, outcomes, recorders, natives, strict=True)):
        if recorder is not None and native_rec is not None:
            recorder.filled = int(native_rec.filled)
        if status is not None and status[0] != 0:
            exc = divergence_error(sim.setup, state, status)
        if exc is not None:
            errors[i] = exc
        if recorder is None:
            results.append(None)
            continue
        meta = sim.result_meta(n * sim.dt, record_every)
        if exc is None:
            results.append(Result(recorder.view(recorder.n_rows), {**meta, "status": "ok"}, robot=sim.robot))
        else:
            kind = "diverged" if isinstance(exc, SimulationDiverged) else "failed"
            partial = Result(recorder.view(), {**meta, "status": kind}, robot=sim.robot)
            if isinstance(exc, SimulationDiverged):
                exc.result = partial
            try:
                exc.partial_result = partial  # type: ignore[attr-defined]
            except AttributeError:  # an exception type with __slots__
                pass
            results.append(partial)
    if errors:
        raise RolloutError(errors, results if record_every else None)
    return [r for r in results if r is not None] if record_every else None


def _members(sims: Any, states: Any) -> list[tuple[Simulator, State]]:
    if isinstance(states, State) or not isinstance(states, Sequence) or isinstance(states, str | bytes):
        raise ParameterError("states", states, "a sequence of fbmm.State (from Simulator.reset)")
    states = list(states)
    if not states:
        raise ParameterError("states", states, "at least one fbmm.State (an empty batch has nothing to step)")
    for s in states:
        if not isinstance(s, State):
            raise ParameterError("states", type(s).__name__, "fbmm.State objects (from Simulator.reset)")
    if len({id(s) for s in states}) != len(states):
        raise ParameterError("states", "a state given twice", "distinct states (one member steps one state)")
    if isinstance(sims, Simulator):
        sim_list = [sims] * len(states)
    elif isinstance(sims, Sequence) and not isinstance(sims, str | bytes) and len(sims) == len(states) \
            and all(isinstance(s, Simulator) for s in sims):
        sim_list = list(sims)
    else:
        raise ParameterError("sims", sims, f"one fbmm.Simulator, or one per state ({len(states)})")
    for sim in sim_list:
        if sim.engine_name != "native":
            raise ParameterError("sims", sim, "simulators of the native engine (engine='native'): the reference "
                                 "engine runs in Python, on one thread")
    return list(zip(sim_list, states, strict=True))


def _integer(name: str, value: Any, lo: int, hi: int, what: str) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or not lo <= int(value) <= hi:
        raise ParameterError(name, value, f"an integer in [{lo}, {hi:g}] ({what})")
    return int(value)


def engine_pool(sim: Simulator, index: int) -> NativeEngine:
    """Engine ``index`` of ``sim``'s pool: 0 is its own; the others are built from its setup once and kept.

    One engine per thread that steps states of ``sim`` (an engine's workspace serves one step at a time); the
    batch (:func:`rollout`) and the vector environments (:mod:`fbmm.vector`) share the pool.
    """
    if index == 0:
        return sim._engine  # type: ignore[no-any-return]
    pool: list[NativeEngine] = sim.__dict__.setdefault("_engine_pool", [sim._engine])
    while len(pool) <= index:
        pool.append(NativeEngine(sim.setup))
    return pool[index]
