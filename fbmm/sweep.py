"""The sweep engine: many runs of one function, resumable, in this process (one thread or many) or on Dask (issue 6).

Generic: a sweep is a function ``run_case(params: dict) -> dict`` (metrics, possibly nested) and a list of
parameter dicts. Each finished run becomes one row of ``DIR/results.csv``: its run id (a stable hash of its
parameters, :func:`run_id`), status (``ok``, ``error`` — any exception, its message kept — or ``diverged`` — a
:class:`~fbmm.errors.SimulationDiverged`), the wall time, its parameters and its metrics flattened to scalars
(:func:`flatten`). Rows are appended as runs finish, each with one ``write``, a flush and an ``fsync``, so a
sweep killed at any moment (even ``kill -9``) loses no finished row; rerunning the same sweep skips the run ids
already in the table (a torn last line is cut off first and that run redone). If a row brings metric names the
header does not have (for instance the first successful row after error rows), the table is rewritten with the
wider header into a temporary file that atomically replaces the old one.

Execution (:func:`run_sweep`): ``workers=1`` runs in this process, one case after the other; ``workers=N > 1``
runs the cases on a pool of N threads of this process (:func:`_run_on_threads`); ``scheduler=ADDRESS`` sends them
to an existing Dask cluster (a sweep that outgrows one machine; :func:`local_cluster` starts a local one of worker
processes). Threads, not processes, on one machine: a case of a built-in scenario spends most of its time in the
native step, which runs with the GIL released, and in NumPy's FFT of the settling metrics, which releases it too,
so N threads step N cases at once with no scheduler, no pickling and no worker start-up (docs/design.md §10,
"Sweeps", gives the measurements behind the choice). A case function given ``workers > 1`` must be thread-safe:
the built-in ones are (each case builds its own robot and simulator); one that runs Python for most of its time
(a Python controller, the reference engine) takes turns on the GIL and gains nothing from threads: run it on a
Dask cluster. On Dask, runs are submitted in batches of a few cases per task (``client.submit`` of
:func:`execute_batch`, collected with ``distributed.as_completed``): a run of a built-in scenario takes tens of
milliseconds, comparable with what the scheduler spends on a task. Wherever the cases run, the rows are written by
the calling thread as the cases finish, so a ``kill -9`` loses only the cases running at that moment (at most
one per worker, or the cases of the running Dask tasks). Floats are written with Python's shortest round-trip
repr, so a table read back compares bitwise with the numbers computed.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from fbmm.errors import ParameterError, ResultFileError, SimulationDiverged
from fbmm.files import atomic_write, output_folder
from fbmm.validation import check_integer

__all__ = ["RESULTS_FILE", "FIXED_COLUMNS", "run_id", "flatten", "grid", "random_samples", "ResultsTable",
           "SweepSummary", "execute", "execute_batch", "run_sweep", "Progress", "read_results", "local_cluster",
           "batch_size"]

RESULTS_FILE = "results.csv"
#: The first columns of every table; parameter columns follow (prefix ``param.``), then metric columns.
FIXED_COLUMNS = ("run_id", "status", "error", "elapsed_s")
PARAM_PREFIX = "param."


# --------------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------------
def _canonical(value: Any) -> Any:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        x = float(value)
        return x if math.isfinite(x) else repr(x)
    if isinstance(value, str):
        return value
    if value is None:
        return None
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items())}
    if isinstance(value, list | tuple | np.ndarray):
        return [_canonical(v) for v in value]
    raise ParameterError("params", value, "numbers, strings, booleans, None, lists and dicts of them")


def run_id(params: Mapping[str, Any]) -> str:
    """A stable id of a parameter set: 16 hex digits of the SHA-256 of its canonical JSON.

    Key order does not matter; ``1`` and ``1.0`` differ (as they would in the run); the id is the same in every
    process and Python version (no ``hash()`` randomisation).
    """
    text = json.dumps(_canonical(dict(params)), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def grid(axes: Mapping[str, Sequence[Any]], base: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """The Cartesian product of ``axes`` (name → values, the first axis varying slowest), each on top of ``base``."""
    cases: list[dict[str, Any]] = [dict(base or {})]
    for name, values in axes.items():
        values = list(values)
        if not values:
            raise ParameterError(name, values, "at least one value")
        cases = [{**c, name: v} for c in cases for v in values]
    return cases


def random_samples(ranges: Mapping[str, tuple[float, float] | tuple[float, float, str]], n: int, seed: int = 0,
                   base: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """``n`` random cases: each parameter drawn independently from its range with ``numpy.random.default_rng(seed)``.

    A range is ``(lo, hi)`` (uniform) or ``(lo, hi, "log")`` (log-uniform, ``0 < lo``). The parameters are drawn in
    the order given, sample by sample, so the same seed and ranges give the same cases.
    """
    n = check_integer("samples", n, 1)
    specs = []
    for name, rng_spec in ranges.items():
        lo, hi = float(rng_spec[0]), float(rng_spec[1])
        kind = rng_spec[2] if len(rng_spec) > 2 else "uniform"  # type: ignore[misc]
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ParameterError(name, f"{lo}:{hi}", "a range lo:hi with finite lo <= hi")
        if kind not in ("uniform", "log"):
            raise ParameterError(name, kind, "'uniform' or 'log'")
        if kind == "log" and lo <= 0:
            raise ParameterError(name, f"{lo}:{hi}", "a log range with 0 < lo")
        specs.append((name, lo, hi, kind))
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(int(n)):
        case = dict(base or {})
        for name, lo, hi, kind in specs:
            u = float(rng.random())
            case[name] = math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if kind == "log" \
                else lo + u * (hi - lo)
        out.append(case)
    return out


def flatten(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metrics as scalar columns: ``{"a": {"b": 1}, "w": [1, 2]}`` → ``{"a.b": 1, "w[0]": 1, "w[1]": 2}``.

    Scalars are kept (numpy scalars become Python ones); ``None`` stays ``None`` (an empty cell).
    """
    out: dict[str, Any] = {}
    for key, val in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(val, Mapping):
            out.update(flatten(val, name + "."))
        elif isinstance(val, list | tuple | np.ndarray):
            for i, x in enumerate(np.asarray(val, dtype=object).reshape(-1).tolist()):
                out.update(flatten({f"[{i}]": x}, name))
        elif isinstance(val, np.generic):
            out[name] = val.item()
        else:
            out[name] = val
    return out


# --------------------------------------------------------------------------------------------------
# The results table
# --------------------------------------------------------------------------------------------------
def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parse_cell(text: str) -> Any:
    """A table cell back to a Python value (``""`` → None, ints, floats by round-trip repr, booleans, text)."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


class ResultsTable:
    """``DIR/results.csv``: append-only, durable rows, one per finished run; resumable.

    Args:
        directory: the sweep folder (created on the first row, not before).
        param_names: the parameter names in column order (prefixed ``param.`` in the header).
    """

    def __init__(self, directory: str | Path, param_names: Sequence[str]) -> None:
        self.directory = Path(directory)
        self.path = self.directory / RESULTS_FILE
        self.param_names = list(param_names)
        self.header: list[str] = []
        self.done: set[str] = set()
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            return
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            # A row torn by a kill in the middle of its write: cut it off (that run is redone).
            raw = raw[: raw.rfind(b"\n") + 1]
            with open(self.path, "r+b") as fh:
                fh.truncate(len(raw))
                fh.flush()
                os.fsync(fh.fileno())
        if not raw:
            return
        reader = csv.reader(io.StringIO(raw.decode()))
        try:
            header = next(reader)
        except StopIteration:
            return
        if tuple(header[:len(FIXED_COLUMNS)]) != FIXED_COLUMNS:
            raise ResultFileError(f"{self.path}: not a sweep table (header starts {header[:4]})")
        self.header = header
        for row in reader:
            if row:
                self.done.add(row[0])

    def _columns_for(self, row: Mapping[str, Any]) -> list[str]:
        params = [PARAM_PREFIX + p for p in self.param_names]
        metrics = [k for k in row if k not in FIXED_COLUMNS and not k.startswith(PARAM_PREFIX)]
        base = self.header or [*FIXED_COLUMNS, *params]
        extra = [c for c in [*params, *metrics] if c not in base]
        return base + extra

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one finished run (keys: the fixed columns, ``param.*`` and metric names) durably."""
        columns = self._columns_for(row)
        self.directory.mkdir(parents=True, exist_ok=True)
        if self.header and columns != self.header:
            self._rewrite(columns)
        line = io.StringIO()
        writer = csv.writer(line, lineterminator="\n")
        if not self.header:
            writer.writerow(columns)
            self.header = columns
        writer.writerow([_cell(row.get(c)) for c in self.header])
        with open(self.path, "a", encoding="utf-8", newline="") as fh:
            fh.write(line.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        self.done.add(str(row["run_id"]))

    def _rewrite(self, columns: list[str]) -> None:
        rows = read_results(self.path)
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(columns)
        for r in rows:
            writer.writerow([_cell(r.get(c)) for c in columns])
        atomic_write(self.path, text.getvalue())
        self.header = columns


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a results table (a file or a sweep folder) as dicts of parsed values."""
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_FILE
    if not path.is_file():
        raise ResultFileError(f"{path}: no results table")
    with open(path, encoding="utf-8", newline="") as fh:
        text = fh.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text))
    return [{k: parse_cell(v) for k, v in row.items()} for row in reader]


# --------------------------------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------------------------------
def execute(run_case: Callable[[dict[str, Any]], Mapping[str, Any]], params: dict[str, Any]) -> dict[str, Any]:
    """Run one case and return its table row (never raises for a failing case: the status says it)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"run_id": run_id(params)}
    try:
        metrics = flatten(run_case(dict(params)))
        row.update(status="ok", error=None)
    except SimulationDiverged as exc:
        metrics = {}
        row.update(status="diverged", error=_one_line(exc))
    except Exception as exc:  # any failure of a case is recorded, not fatal to the sweep
        metrics = {}
        row.update(status="error", error=f"{type(exc).__name__}: {_one_line(exc)}")
    row["elapsed_s"] = round(time.perf_counter() - t0, 4)
    row.update({PARAM_PREFIX + k: v for k, v in params.items()})
    for k, v in metrics.items():
        if k in FIXED_COLUMNS or k.startswith(PARAM_PREFIX):
            k = f"metric.{k}"
        row[k] = v
    return row


def execute_batch(run_case: Callable[[dict[str, Any]], Mapping[str, Any]],
                  cases: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`execute` of each case in turn: the rows, in the order of ``cases`` (one Dask task of a sweep)."""
    return [execute(run_case, c) for c in cases]


#: Largest number of cases in one Dask task of :func:`run_sweep`.
MAX_BATCH = 8


def batch_size(n_cases: int, workers: int) -> int:
    """Cases per Dask task: at most :data:`MAX_BATCH`, and at least 4 tasks per worker to balance the load."""
    return max(1, min(MAX_BATCH, n_cases // (4 * max(1, workers))))


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:500]


@dataclass
class SweepSummary:
    """What a sweep did: cases in total, skipped (already in the table), run now, and their statuses."""

    path: Path
    total: int
    skipped: int
    ran: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    elapsed_s: float = 0.0
    workers: int = 1

    @property
    def runs_per_second(self) -> float:
        """Runs finished per wall-clock second."""
        return self.ran / self.elapsed_s if self.elapsed_s > 0 else math.nan

    def __str__(self) -> str:
        st = ", ".join(f"{k} {v}" for k, v in sorted(self.statuses.items())) or "nothing run"
        return (f"{self.total} cases: {self.skipped} already in {self.path}, {self.ran} run ({st}) in "
                f"{self.elapsed_s:.1f} s on {self.workers} worker(s)")


class Progress:
    """A small progress bar on a stream: redrawn in place on a terminal, a line every 10 % otherwise."""

    def __init__(self, total: int, label: str = "sweep", stream: TextIO | None = None,
                 enabled: bool = True) -> None:
        self.total, self.label = total, label
        self.stream = stream or sys.stderr
        self.enabled = enabled and total > 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.done = 0
        self.failed = 0
        self._last_decile = -1

    def update(self, status: str) -> None:
        """One more run finished with ``status``."""
        self.done += 1
        self.failed += status != "ok"
        if not self.enabled:
            return
        frac = self.done / self.total
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / frac * (1 - frac) if frac > 0 else math.nan
        bar = "#" * int(frac * 30)
        text = (f"{self.label} [{bar:<30}] {self.done}/{self.total} ({self.failed} not ok) "
                f"{elapsed:6.1f} s, eta {eta:5.1f} s")
        decile = int(frac * 10)
        if self.tty:
            self.stream.write("\r" + text + ("\n" if self.done == self.total else ""))
        elif decile != self._last_decile or self.done == self.total:
            self.stream.write(text + "\n")
        self._last_decile = decile
        self.stream.flush()


def local_cluster(workers: int) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` single-threaded processes, listening on 127.0.0.1 only.

    No dashboard. The scheduler's HTTP server (health and metrics routes, started even without a dashboard) is
    put on a free loopback port: left to its default it tries port 8787 on every interface and, when another
    program holds that port, leaks the socket of the failed attempt.
    """
    from distributed import LocalCluster  # dask[distributed] is the optional extra "dist"

    return LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, worker_dashboard_address=None,
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})


#: Cases queued per thread beyond the one it runs (:func:`_run_on_threads`): enough that a thread never waits for
#: the calling thread to hand it the next case, few enough that an interrupted sweep has little to cancel.
QUEUED_PER_THREAD = 2


def _run_on_threads(run_case: Callable[[dict[str, Any]], Mapping[str, Any]], cases: Sequence[dict[str, Any]],
                    threads: int, finish: Callable[[dict[str, Any]], None]) -> None:
    """:func:`execute` every case on a pool of ``threads`` threads; ``finish`` each row in this thread as it ends.

    Each case is one task (no batching: a task costs a queue operation, not a scheduler round trip). Rows are
    handed to ``finish`` in the order the cases end, by the calling thread only (the table is not shared between
    threads). An exception in this thread — Ctrl-C's ``KeyboardInterrupt`` (signals reach the main thread only;
    the native steps of the worker threads do not see them), or ``finish`` failing to write — cancels the cases
    not yet started; after an interrupt the running ones (at most one per thread) end and their rows are written
    first, so Ctrl-C loses no finished case; a failed write writes nothing more. Then the exception propagates.
    """
    todo = iter(cases)
    running: set[Future[dict[str, Any]]] = set()
    writing = False
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="fbmm-sweep") as pool:

        def refill() -> None:
            while len(running) < threads * (1 + QUEUED_PER_THREAD):
                case = next(todo, None)
                if case is None:
                    return
                running.add(pool.submit(execute, run_case, case))

        try:
            refill()
            while running:
                # a timeout, so that this thread runs Python often: a signal delivered to another thread is
                # handled here within that time
                done, _ = wait(running, timeout=0.05, return_when=FIRST_COMPLETED)
                for fut in done:
                    running.discard(fut)
                    row = fut.result()  # execute returns a row for any failure of the case itself
                    writing = True
                    finish(row)
                    writing = False
                refill()
        except BaseException:
            started = [f for f in running if not f.cancel()]
            if not writing:
                for fut in started:
                    if fut.exception() is None:
                        finish(fut.result())
            raise


def _client(scheduler: str) -> Any:
    """A ``distributed.Client`` of the scheduler at ``scheduler``."""
    try:
        from distributed import Client  # dask[distributed] is the optional extra "dist"
    except ImportError as exc:  # pragma: no cover - dask is an optional extra
        raise ParameterError("scheduler", scheduler, "none (dask[distributed] is not installed; pip install "
                             "'fbmm[dist]')") from exc
    try:
        return Client(scheduler, timeout="10s")
    except OSError as exc:
        raise ParameterError("scheduler", scheduler, f"the address of a running Dask scheduler ({exc})") from exc


def run_sweep(run_case: Callable[[dict[str, Any]], Mapping[str, Any]], cases: Iterable[Mapping[str, Any]],
              directory: str | Path, *, workers: int = 1, scheduler: str | None = None,
              progress: bool | Progress = True, label: str = "sweep",
              on_row: Callable[[dict[str, Any]], None] | None = None, batch: int | None = None) -> SweepSummary:
    """Run every case not yet in ``DIR/results.csv``, appending each row as it finishes.

    Args:
        run_case: ``params -> metrics``; thread-safe for ``workers > 1``, picklable (a module-level function) for
            Dask.
        cases: Parameter dicts (duplicates, by run id, are run once).
        directory: The sweep folder (``results.csv`` inside; created with the first row, but checked before any
            case runs: :func:`fbmm.files.output_folder`).
        workers: 1: in this process, one case after the other; N > 1: N threads of this process (the module
            docstring says when that pays).
        scheduler: Address of an existing Dask scheduler (``tcp://host:port``; :func:`local_cluster` starts one on
            this machine); ``workers`` is then ignored.
        progress: Show a progress bar on stderr (or a :class:`Progress` to use).
        on_row: Called with every row written (tests, live summaries).
        batch: Cases per Dask task (default :func:`batch_size`); the rows of a task are written when it finishes.
            Threads take one case at a time.

    Returns:
        SweepSummary

    Raises:
        ParameterError: ``workers`` or ``batch`` not an integer >= 1, a folder that cannot be written, parameters
            that are not numbers, strings, booleans, None or lists and dicts of them.
    """
    workers = check_integer("workers", workers, 1)
    if batch is not None:
        batch = check_integer("batch", batch, 1)
    output_folder(directory, "directory", create=False)
    unique: dict[str, dict[str, Any]] = {}
    names: list[str] = []
    for c in cases:
        c = dict(c)
        unique.setdefault(run_id(c), c)
        names += [k for k in c if k not in names]
    table = ResultsTable(directory, names)
    todo = [(rid, c) for rid, c in unique.items() if rid not in table.done]
    summary = SweepSummary(table.path, len(unique), len(unique) - len(todo), workers=workers)
    bar = progress if isinstance(progress, Progress) else Progress(len(todo), label, enabled=bool(progress))
    t0 = time.perf_counter()

    def finish(row: dict[str, Any]) -> None:
        table.append(row)
        summary.ran += 1
        summary.statuses[row["status"]] = summary.statuses.get(row["status"], 0) + 1
        bar.update(row["status"])
        if on_row is not None:
            on_row(row)

    if todo and workers == 1 and not scheduler:
        for _, c in todo:
            finish(execute(run_case, c))
    elif todo and not scheduler:
        _run_on_threads(run_case, [c for _, c in todo], workers, finish)
    elif todo and scheduler:
        from distributed import as_completed  # the extra "dist", only with a scheduler

        client = _client(scheduler)
        try:
            summary.workers = len(client.scheduler_info().get("workers", {}))
            size = batch if batch is not None else batch_size(len(todo), summary.workers)
            batches = [todo[i:i + size] for i in range(0, len(todo), size)]
            futures = [client.submit(execute_batch, run_case, [c for _, c in b], key=f"fbmm-runs-{b[0][0]}",
                                     pure=False) for b in batches]
            for fut in as_completed(futures):
                for row in fut.result():
                    finish(row)
                fut.release()
        finally:
            client.close()
    summary.elapsed_s = time.perf_counter() - t0
    return summary
