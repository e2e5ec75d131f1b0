"""The sweep engine (fbmm.sweep), scenario sweeps (sims.scenario_sweep) and ``fbmm sweep``: ids, table, resume,
threads, Dask.

Short on purpose: tiny grids of 1 s planar runs whose approach is moved early (contact at ~0.5 s), so the
metrics are those of a real contact transient.
"""

from __future__ import annotations

import gc
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

import fbmm
from fbmm import description
from fbmm.sweep import (
    MAX_BATCH,
    ResultsTable,
    batch_size,
    flatten,
    grid,
    local_cluster,
    random_samples,
    read_results,
    run_id,
    run_sweep,
)
from sims.cli import main
from sims.scenario_sweep import build_cases, run_case, sweep

ROOT = Path(__file__).resolve().parent.parent
FAST = {"approach_start": 0.1, "approach_end": 0.6, "duration": 1.0}
# Dask may warn (UserWarning from its own modules) while a cluster starts or closes; only that is let through.
DASK_NOISE = pytest.mark.filterwarnings("ignore::UserWarning:distributed.*")


def rows_by_id(path: Path) -> dict[str, dict[str, Any]]:
    rows = read_results(path)
    ids = [r["run_id"] for r in rows]
    assert len(ids) == len(set(ids)), "duplicate run ids in the table"
    return {r["run_id"]: {k: v for k, v in r.items() if k != "elapsed_s"} for r in rows}


def test_run_id_is_stable_and_order_free() -> None:
    a = {"scenario": "planar", "K_bD": 80.0, "mu": 0.3}
    b = {"mu": 0.3, "K_bD": 80.0, "scenario": "planar"}
    assert run_id(a) == run_id(b)
    assert run_id(a) != run_id({**a, "K_bD": 80.1})
    code = "from fbmm.sweep import run_id; print(run_id({'scenario': 'planar', 'K_bD': 80.0, 'mu': 0.3}))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert other.stdout.strip() == run_id(a)


def test_cases_grid_samples_and_flatten() -> None:
    g = grid({"a": [1, 2], "b": ["x", "y", "z"]}, {"c": 0})
    assert len(g) == 6 and g[0] == {"c": 0, "a": 1, "b": "x"} and g[-1] == {"c": 0, "a": 2, "b": "z"}
    s1 = random_samples({"k": (100.0, 10000.0, "log"), "mu": (0.0, 0.6)}, 50, seed=3)
    assert s1 == random_samples({"k": (100.0, 10000.0, "log"), "mu": (0.0, 0.6)}, 50, seed=3)
    assert s1 != random_samples({"k": (100.0, 10000.0, "log"), "mu": (0.0, 0.6)}, 50, seed=4)
    k = np.array([c["k"] for c in s1])
    assert np.all((k >= 100) & (k <= 10000)) and np.median(k) < 3000  # log-uniform: median near 1000
    assert flatten({"a": {"b": 1, "c": [1.5, None]}, "d": np.float64(2.0)}) == \
        {"a.b": 1, "a.c[0]": 1.5, "a.c[1]": None, "d": 2.0}
    cases = build_cases("planar", "avcb", grid_axes={"K_bD": [40, 80]}, base={"duration": 1})
    assert [c["K_bD"] for c in cases] == [40.0, 80.0] and all(isinstance(c["duration"], float) for c in cases)


def _toy(params: dict[str, Any]) -> dict[str, Any]:
    if params["x"] == 1:
        raise fbmm.SimulationDiverged("blew up", time=0.1, step=100)
    if params["x"] == 2:
        raise ValueError("bad\nthing")
    return {"y": params["x"] * 0.1, "nested": {"w": [params["x"], None]}}


def test_statuses_header_widening_and_torn_rows(tmp_path: Path) -> None:
    out = tmp_path / "toy"
    summary = run_sweep(_toy, [{"x": 2}, {"x": 1}, {"x": 3}, {"x": 3}], out, progress=False)
    assert summary.total == 3 and summary.ran == 3
    assert summary.statuses == {"ok": 1, "error": 1, "diverged": 1}
    rows = {r["param.x"]: r for r in read_results(out)}
    assert rows[2]["status"] == "error" and rows[2]["error"] == "ValueError: bad thing"
    assert rows[1]["status"] == "diverged" and "blew up" in rows[1]["error"]
    assert rows[3]["status"] == "ok" and rows[3]["y"] == 3 * 0.1 and rows[3]["nested.w[0]"] == 3
    assert rows[2]["y"] is None  # the header was widened after the error rows, which were kept
    # A row torn by a kill in mid-write is cut off and its run redone; the finished rows stay.
    with open(out / "results.csv", "a") as fh:
        fh.write("deadbeef,ok,,0.1,4")
    table = ResultsTable(out, ["x"])
    assert len(table.done) == 3 and (out / "results.csv").read_text().endswith("\n")
    again = run_sweep(_toy, [{"x": v} for v in (1, 2, 3, 4)], out, progress=False)
    assert again.skipped == 3 and again.ran == 1
    assert len(rows_by_id(out / "results.csv")) == 4


def test_unknown_parameter_fails_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bad"
    with pytest.raises(fbmm.ParameterError, match="K_xx"):
        sweep("planar", out, "avcb", grid_axes={"K_bD": [40.0], "K_xx": [1.0]}, progress=False)
    assert not out.exists()
    assert main(["sweep", "planar", "--grid", "K_bD=40,80", "--samples", "3", "--vary", "no_such=0:1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no_such" in err and err.count("\n") == 1
    assert main(["sweep", "planar", "--grid", "mu=0.1,-1", "--out", str(out)]) == 2  # a bad value, also up front
    assert not out.exists()


@pytest.mark.parametrize("workers", [1, 2])
def test_resume_after_sigkill_loses_and_duplicates_nothing(tmp_path: Path, workers: int) -> None:
    out = tmp_path / "resume"
    args = ["sweep", "planar", "--vibration", "avee", "--grid", "K_eD=2,4,6,8", "--grid", "K_eP=0.5,1,2",
            "--set", "approach_start=0.1", "--set", "approach_end=0.3", "--duration", "0.5", "--out", str(out),
            "--workers", str(workers), "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "sims.cli", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    table = out / "results.csv"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            if table.exists() and table.read_text().count("\n") >= 3:  # header + 2 finished rows
                break
            assert proc.poll() is None, "the sweep finished before it could be killed"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    before = rows_by_id(table)
    assert 2 <= len(before) < 12
    assert main(args) == 0
    after = rows_by_id(table)
    assert len(after) == 12 and all(r["status"] == "ok" for r in after.values())
    for rid, row in before.items():
        assert after[rid] == row
    # Everything is in: a third run does nothing.
    assert main(args) == 0 and len(rows_by_id(table)) == 12


def _listening_addresses() -> list[str]:
    addrs = []
    me = psutil.Process()
    for proc in [me, *me.children(recursive=True)]:
        try:
            conns = proc.net_connections(kind="inet")
        except psutil.NoSuchProcess:
            continue
        addrs += [c.laddr.ip for c in conns if c.status == psutil.CONN_LISTEN]
    return addrs


def _sweep_rows(tmp_path: Path, name: str, cases: list[dict[str, Any]], **how: Any) -> dict[str, dict[str, Any]]:
    summary = run_sweep(run_case, cases, tmp_path / name, progress=False, **how)
    assert summary.ran == len(cases)
    return rows_by_id(tmp_path / name / "results.csv")


@DASK_NOISE
def test_threads_and_dask_write_the_rows_of_the_sweep_in_process(tmp_path: Path) -> None:
    # Cases that differ in the robot (a xacro argument: each case builds its own description) and in a gain, and
    # one that diverges (an AVCB damping gain of 1e4 throws the base faster than max_speed): the same rows bit for
    # bit however the sweep runs, statuses and messages included.
    cases = build_cases("planar", "avcb", base=FAST, grid_axes={"robot_k": [1500.0, 2000.0, 2500.0],
                                                                   "K_bD": [40.0, 80.0]})
    cases += build_cases("planar", "avcb", base=FAST, grid_axes={"K_bD": [1e4]})
    local = _sweep_rows(tmp_path, "local", cases, workers=1)
    assert sorted(r["status"] for r in local.values()) == ["diverged"] + ["ok"] * 6
    assert _sweep_rows(tmp_path, "threads2", cases, workers=2) == local
    assert _sweep_rows(tmp_path, "threads3", cases, workers=3) == local
    cluster = local_cluster(2)
    seen: list[list[str]] = []

    def check(row: dict[str, Any]) -> None:
        if not seen:
            seen.append(_listening_addresses())

    try:
        summary = run_sweep(run_case, cases, tmp_path / "dask", scheduler=cluster.scheduler_address,
                            progress=False, on_row=check, batch=3)
    finally:
        cluster.close()
    assert summary.workers == 2 and summary.ran == len(cases)  # three tasks: 3, 3 and 1 cases
    assert rows_by_id(tmp_path / "dask" / "results.csv") == local  # floats as their shortest round-trip repr
    row = next(r for r in local.values() if r["status"] == "ok")
    assert row["contact_onset_s"] is not None
    # settled flags are columns: a flag, not a run length posing as a settling time
    assert isinstance(row["base_settled"], bool) and isinstance(row["contact_force_settled"], bool)
    assert (row["base_settling_time_s"] is None) == (row["base_settled"] is False)
    addrs = seen[0]
    assert len(addrs) >= 3  # the scheduler and two workers (and their nannies)
    assert set(addrs) == {"127.0.0.1"}


def test_threads_run_cases_at_once_and_write_rows_in_the_calling_thread(tmp_path: Path) -> None:
    running: list[int] = []
    most = [0]
    lock = threading.Lock()

    def slow(params: dict[str, Any]) -> dict[str, Any]:
        with lock:
            running.append(params["x"])
            most[0] = max(most[0], len(running))
        time.sleep(0.05)
        with lock:
            running.remove(params["x"])
        return _toy(params)

    writers: set[int] = set()
    summary = run_sweep(slow, [{"x": x} for x in range(9)], tmp_path / "t", workers=3, progress=False,
                        on_row=lambda row: writers.add(threading.get_ident()))
    assert summary.ran == 9 and summary.workers == 3 and most[0] == 3
    assert summary.statuses == {"ok": 7, "error": 1, "diverged": 1}
    assert writers == {threading.get_ident()}
    assert len(rows_by_id(tmp_path / "t" / "results.csv")) == 9


@pytest.mark.usefixtures("default_sigint")
def test_ctrl_c_writes_the_running_cases_and_starts_no_other(tmp_path: Path) -> None:
    started: list[int] = []

    def case(params: dict[str, Any]) -> dict[str, Any]:
        started.append(params["x"])
        time.sleep(0.1)
        return {"y": params["x"]}

    def interrupt(row: dict[str, Any]) -> None:  # Ctrl-C, while the calling thread waits for the cases
        if len(rows_seen) == 0:
            threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGINT)).start()
        rows_seen.append(row)

    rows_seen: list[dict[str, Any]] = []
    cases = [{"x": x} for x in range(40)]
    with pytest.raises(KeyboardInterrupt):
        run_sweep(case, cases, tmp_path / "i", workers=2, progress=False, on_row=interrupt)
    rows = rows_by_id(tmp_path / "i" / "results.csv")
    assert 2 <= len(rows) == len(started) < 10  # every case that started is in the table; the queued ones never ran
    again = run_sweep(case, cases, tmp_path / "i", workers=2, progress=False)
    assert again.skipped == len(rows) and again.ran == 40 - len(rows)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True, "2", None])
def test_workers_is_an_integer_of_at_least_one(tmp_path: Path, workers: Any) -> None:
    with pytest.raises(fbmm.ParameterError, match="parameter 'workers'"):
        run_sweep(_toy, [{"x": 3}], tmp_path / "w", workers=workers, progress=False)
    assert not (tmp_path / "w").exists()


def test_cli_workers_below_one_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "planar", "--vibration", "avee", "--grid", "K_eD=2,4", "--workers", "0",
                 "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fbmm: error:") and "workers" in err and err.count("\n") == 1
    assert main(["sweep", "planar", "--vibration", "avee", "--grid", "K_eD=2,4", "--workers", "two",
                 "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fbmm: error:") and "--workers" in err and err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_xacro_runs_one_at_a_time_under_threads() -> None:
    # xacro keeps a run's arguments in module globals: two threads building robots of different parameters got
    # each other's (or no) arguments before fbmm.description serialised its runs (4 wrong texts and 6 errors in 40
    # builds at this switch interval).
    path = ROOT / "urdf" / "planar.urdf.xacro"
    ks = [1000.0 + 10.0 * i for i in range(24)]
    expected = {}
    for k in ks:
        description._XACRO_CACHE.clear()
        expected[k] = description.process_xacro(path, {"k": k})
    description._XACRO_CACHE.clear()
    got: dict[float, Any] = {}
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)

    def build(part: list[float]) -> None:
        for k in part:
            try:
                got[k] = description.process_xacro(path, {"k": k})
            except fbmm.ModelError as exc:
                got[k] = exc

    try:
        threads = [threading.Thread(target=build, args=(ks[i::3],)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(interval)
    assert got == expected


def test_batch_size_balances_the_workers() -> None:
    assert batch_size(4, 2) == 1  # fewer than 4 tasks per worker otherwise
    assert batch_size(48, 2) == 6 and batch_size(10_000, 2) == MAX_BATCH
    with pytest.raises(fbmm.ParameterError, match="batch"):
        run_sweep(run_case, [], "unused", batch=0)


@DASK_NOISE
def test_local_cluster_starts_cleanly_when_port_8787_is_taken() -> None:
    # Dask's scheduler tries 8787 for its HTTP server by default and leaked the failed socket (a
    # ResourceWarning, an error under this suite's filterwarnings) when another program held the port.
    holder = socket.socket()
    try:
        holder.bind(("0.0.0.0", 8787))
        holder.listen()
    except OSError:
        pass  # already taken by someone else: the same situation
    try:
        cluster = local_cluster(1)
        try:
            addr = cluster.scheduler.http_server._sockets  # tornado's listening sockets of the HTTP server
            hosts = {sock.getsockname()[0] for sock in addr.values()}
            assert hosts == {"127.0.0.1"}
        finally:
            cluster.close()
        gc.collect()  # a leaked socket would be reported here
    finally:
        holder.close()


@DASK_NOISE
def test_scheduler_address_uses_an_existing_cluster(tmp_path: Path) -> None:
    cluster = local_cluster(1)
    try:
        cases = build_cases("planar", "none", base=FAST, grid_axes={"mu": [0.0, 0.3]})
        summary = run_sweep(run_case, cases, tmp_path / "ext", scheduler=cluster.scheduler_address, progress=False)
        assert summary.statuses == {"ok": 2} and summary.workers == 1
        assert len(cluster.workers) == 1  # the cluster outlives the sweep's client
    finally:
        cluster.close()


@DASK_NOISE
def test_bench_sweep_quick_writes_json(tmp_path: Path) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_sweep", ROOT / "benchmarks" / "bench_sweep.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--cases", "2", "--duration", "0.3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"benchmark", "quick", "cases", "one_worker", "two_workers", "speedup", "efficiency"} <= set(report)
    assert report["one_worker"]["runs_per_s"] > 0 and report["two_workers"]["runs_per_s"] > 0
