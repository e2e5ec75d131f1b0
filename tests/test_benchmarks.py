"""Smoke test of benchmarks/bench_step.py: it runs and writes the documented JSON keys (no timing checks)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_step.py"


def load_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_step", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_step_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "bench.json"
    assert load_bench().main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"benchmark", "quick", "dt", "durations_s", "steps", "repeats", "floor_iterations", "robots",
            "versions"} <= set(report)
    assert report["quick"] is True
    assert set(report["robots"]) == {"planar", "spatial"}
    for name, nv in (("planar", 4), ("spatial", 10)):
        r = report["robots"][name]
        assert {"nq", "nv", "step_us", "floor_us", "step_over_floor", "short_run_s", "long_run_s"} <= set(r)
        assert r["nv"] == nv
        assert isinstance(r["step_us"], float) and isinstance(r["floor_us"], float)
        assert r["floor_us"] > 0
    assert {"python", "pinocchio", "numpy", "fbmm"} <= set(report["versions"])
    table = capsys.readouterr().out
    assert "planar" in table and "spatial" in table and "floor" in table


def test_bench_step_rejects_bad_repeats() -> None:
    with pytest.raises(SystemExit):
        load_bench().main(["--quick", "--repeats", "0"])
