"""Smoke tests of benchmarks/bench_*.py and ``fbmm bench``: they run and write the documented JSON keys.

No timing assertions (the figures are machine- and load-dependent); the MuJoCo model checks are asserted,
since they are properties of the model, not of the machine.
"""

from __future__ import annotations

import importlib.util
import json
import pickle
import sys
from pathlib import Path
from types import ModuleType

import pytest

from sims.reproduce import reproduce

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load_bench(name: str = "bench_step") -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def common_keys(report: dict, name: str) -> None:
    assert report["benchmark"] == name
    assert report["quick"] is True
    assert {"python", "pinocchio", "numpy", "fbmm", "mujoco"} <= set(report["versions"])
    assert {"arch", "nproc", "cpu"} <= set(report["machine"])
    assert {"commit", "uncommitted"} <= set(report["source"])


def quick_report(tmp_path: Path, name: str, *argv: str) -> dict:
    """Run ``benchmarks/<name>.py --quick *argv --json FILE`` in process; its report, the common keys checked."""
    out = tmp_path / f"{name}.json"
    assert load_bench(name).main(["--quick", *argv, "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    common_keys(report, name)
    return report


def test_bench_step_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "bench.json"
    # --memory-duration keeps the tracemalloc run (several times slower than a plain run) short in the tests.
    assert load_bench().main(["--quick", "--memory-duration", "0.2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"benchmark", "quick", "dt", "repeats", "floor", "passive", "closed_loop", "robots", "memory",
            "versions", "machine", "source"} <= set(report)
    common_keys(report, "bench_step")
    assert report["floor"]["calls"][0].startswith("forwardKinematics")
    assert {"crba", "nonLinearEffects", "aba", "computeJointJacobiansTimeVariation"} <= set(report["floor"]["calls"])
    assert set(report["robots"]) == {"planar", "spatial"}
    assert report["closed_loop"]["spatial"]["overrides"]["mu"] > 0
    for name, nv in (("planar", 4), ("spatial", 10)):
        r = report["robots"][name]
        assert r["nv"] == nv
        for floor in (r["floor"], r["passive_floor"]):
            assert floor["us"] > 0 and floor["cpu_us"] > 0
        for kind in ("passive", "closed_loop"):
            entry = r[kind]
            assert {"step_us", "step_cpu_us", "rtf", "rtf_cpu", "over_floor", "over_floor_cpu", "runs_s",
                    "runs_cpu_s", "steps"} <= set(entry)
            assert isinstance(entry["step_us"], float)
        assert {"over_passive_floor", "over_passive_floor_cpu"} <= set(r["passive"])
        assert {"contact_onset_s", "contact_fraction_in_window", "durations_s"} <= set(r["closed_loop"])
        assert r["closed_loop"]["status"] == "ok"
    m = report["memory"]
    assert {"tracemalloc_peak_MiB", "rss_growth_peak_MiB", "rss_before_MiB", "rss_peak_MiB", "result_arrays_MiB",
            "duration_s", "steps", "samples"} <= set(m)
    assert m["duration_s"] == 0.2 and m["tracemalloc_peak_MiB"] > 0 and m["status"] == "ok"
    table = capsys.readouterr().out
    assert "planar" in table and "spatial" in table and "floor" in table and "memory" in table


def test_bench_step_rejects_bad_arguments() -> None:
    for argv in (["--quick", "--repeats", "0"], ["--quick", "--memory-duration", "0"]):
        with pytest.raises(SystemExit):
            load_bench().main(argv)


@pytest.mark.parametrize(("name", "option"), [("bench_overhead", "--steps"), ("bench_rollout", "--members"),
                                              ("bench_gym", "--repeats"), ("bench_scaling", "--repeats")])
def test_every_script_refuses_a_count_below_one(name: str, option: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The scripts share bench_step's parser: a count option below 1 exits 2, naming it, before anything runs."""
    with pytest.raises(SystemExit) as exc:
        load_bench(name).main(["--quick", option, "0"])
    assert exc.value.code == 2 and f"{option} must be >= 1" in capsys.readouterr().err


def test_best_times_alternates_the_calls_and_keeps_each_ones_best(monkeypatch: pytest.MonkeyPatch) -> None:
    """The two run lengths' repeats alternate, so that a burst of load falls on both (bench_step's step times)."""
    bs = load_bench()
    # the start and end of each call: short 5, 3, 2 s; long 1, 4, 6 s
    clock = iter([0.0, 5.0, 5.0, 6.0, 6.0, 9.0, 9.0, 13.0, 13.0, 15.0, 15.0, 21.0])
    monkeypatch.setattr(bs.time, "perf_counter", lambda: next(clock))
    monkeypatch.setattr(bs.time, "process_time", lambda: 0.0)
    calls: list[str] = []

    def short() -> str:
        calls.append("short")
        return "s"

    def long() -> str:
        calls.append("long")
        return "l"

    (w0, c0, v0), (w1, c1, v1) = bs.best_times([short, long], 3)
    assert calls == ["short", "long"] * 3
    assert (w0, w1) == (2.0, 1.0)
    assert (c0, c1, v0, v1) == (0.0, 0.0, "s", "l")


def test_bench_mujoco_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = quick_report(tmp_path, "bench_mujoco")
    assert {"benchmark", "quick", "dt", "steps", "repeats", "model_notes", "robots"} <= set(report)
    for name, nv in (("planar", 4), ("spatial", 10)):
        r = report["robots"][name]
        assert r["nv"] == nv and r["mj_nv"] == nv
        assert {"mj_step_us", "mj_step_cpu_us", "mj_step_nstep_us", "mj_step_nstep_cpu_us", "fbmm_passive_step_us",
                "fbmm_passive_step_cpu_us", "fbmm_over_mj_step", "fbmm_over_mj_step_cpu", "fbmm_over_mj_step_nstep",
                "fbmm_over_mj_step_nstep_cpu", "fbmm_step_us", "fbmm_step_cpu_us", "fbmm_step_over_mj_step_nstep",
                "fbmm_step_over_mj_step_nstep_cpu", "checks"} <= set(r)
        assert r["mj_step_us"] > 0
        c = r["checks"]
        assert c["mass_equal"] and c["static_within_1pc"]
        assert c["mass_matrix_max_rel_diff"] < 1e-9
    # Same model, same semi-implicit Euler: the planar trajectories agree to rounding.
    assert report["robots"]["planar"]["checks"]["track_max_abs_diff"] < 1e-9
    assert "mj_step" in capsys.readouterr().out


def test_bench_scaling_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scaling.json"
    module = load_bench("bench_scaling")
    assert module.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"benchmark", "dt", "repeats", "durations_s", "link", "controller", "sizes", "series", "fits",
            "closed_loop_status"} <= set(report)
    common_keys(report, "bench_scaling")
    names = {"passive_us", "closed_loop_us", "passive_floor_us", "floor_us"}
    assert names | {n.replace("_us", "_cpu_us") for n in names} == set(report["series"]) == set(report["fits"])
    for values in report["series"].values():
        assert len(values) == len(report["sizes"])
    for f in report["fits"].values():
        assert {"a_us", "b_us_per_link", "r_squared", "rms_residual_us", "max_rel_residual", "quad_c_us_per_link2",
                "quad_rms_residual_us", "quad_minus_linear_at_n_max"} <= set(f)
    assert set(report["closed_loop_status"]) == {"ok"}
    robot = module.chain_robot(4)
    assert robot.nv == 6 and list(robot.flexible) == [1] and robot.total_mass == pytest.approx(7.5 + 4 * 0.5)
    assert "fit a + b·N" in capsys.readouterr().out


def test_bench_overhead_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = quick_report(tmp_path, "bench_overhead", "--steps", "50", "--repeats", "1")
    assert set(report["robots"]) == {"planar", "spatial"}
    for r in report["robots"].values():
        assert {"per_call_us", "per_call_with_reads_us", "inside_us", "overhead_us", "overhead_with_reads_us"} <= set(r)
        assert r["per_call_us"] > 0 and r["inside_us"] > 0
    assert {"per_call_us", "inside_us", "overhead_us"} <= set(report["mujoco"])
    assert "mj_step" in capsys.readouterr().out


def test_bench_rollout_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = quick_report(tmp_path, "bench_rollout", "--members", "2", "--steps", "20")
    for kind in ("closed_loop", "passive"):
        assert set(report[kind]) == {"planar", "spatial"}
        for table in report[kind].values():
            assert set(table) == {str(t) for t in report["threads"]}
            assert all(r["steps_per_s"] > 0 and r["efficiency"] > 0 for r in table.values())
    assert set(report["mujoco"]) == {str(t) for t in report["threads"]}
    assert "mujoco.rollout" in capsys.readouterr().out


def test_bench_gym_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = quick_report(tmp_path, "bench_gym", "--steps", "20")
    assert {"benchmark", "quick", "steps", "repeats", "single", "native_vector", "vectorised"} <= set(report)
    assert "gymnasium" in report["versions"]
    assert set(report["single"]) == {"planar", "spatial"}
    for r in report["single"].values():
        assert {"env_steps_per_s", "env_steps_per_cpu_s", "env_step_us", "env_step_cpu_us", "simulator_steps_per_s",
                "simulator_step_us", "simulator_step_cpu_us", "env_over_simulator", "env_over_simulator_cpu",
                "control_period_s"} <= set(r)
        assert r["env_steps_per_s"] > 0 and r["control_period_s"] == 1e-3
        assert r["python_env_steps_per_s"] > 0 and r["native_over_python"] > 0
    assert set(report["native_vector"]) == {"1", "2"} and set(report["native_vector"]["1"]) == {"1", "4", "16", "64"}
    for table in report["native_vector"].values():
        for v in table.values():
            assert {"n_envs", "threads", "steps_per_s", "env_step_us", "stepper_steps_per_s", "batch_steps_per_s",
                    "vs_batch", "speedup", "speedup_vs_python"} <= set(v)
            assert v["steps_per_s"] > 0 and v["batch_steps_per_s"] > 0 and v["threads"] <= v["n_envs"]
    assert set(report["vectorised"]) == {"2", "4"}
    for n, v in report["vectorised"].items():
        assert v["n_envs"] == int(n) and v["steps_per_s"] > 0 and {"elapsed_s", "speedup"} <= set(v)
    printed = capsys.readouterr().out
    assert "AsyncVectorEnv" in printed and "FbmmVectorEnv x16" in printed


def test_bench_linearise_quick_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = quick_report(tmp_path, "bench_linearise")
    assert {"benchmark", "quick", "repeats", "cases", "modes_command"} <= set(report)
    assert set(report["cases"]) == {"planar-avee", "spatial-avee"}
    for c in report["cases"].values():
        assert {"scenario", "vibration", "t_op_s", "states", "in_contact", "friction", "fd_ms", "fd_cpu_ms",
                "exact_ms", "exact_cpu_ms", "fd_over_exact", "fd_over_exact_cpu", "rel_error"} <= set(c)
        assert c["in_contact"] and c["rel_error"] < 1e-6
    assert report["cases"]["spatial-avee"]["friction"]
    assert {"argv", "fd_s", "exact_s", "fd_over_exact"} <= set(report["modes_command"])
    assert "time per closed-loop Jacobian" in capsys.readouterr().out


def fake_scripts(monkeypatch: pytest.MonkeyPatch, calls: list[tuple[str, list[str]]]) -> None:
    """Replace every benchmark script by one that records its call, writes its JSON and prints two lines."""
    from sims import cli

    def fake(name: str) -> ModuleType:
        module = ModuleType(name)

        def main(argv: list[str]) -> int:
            calls.append((name, list(argv)))
            path = Path(argv[argv.index("--json") + 1])
            path.write_text(json.dumps({"benchmark": name}))
            print(f"{name}: a table line")
            print(f"wrote {path}")
            return 0

        module.main = main  # type: ignore[attr-defined]
        return module

    for name in cli.BENCHMARKS:
        monkeypatch.setitem(sys.modules, name, fake(name))


def test_fbmm_bench_merges_one_key_per_script(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``fbmm bench --json`` calls each script's main with --quick and nests its JSON under its name."""
    from sims import cli

    calls: list[tuple[str, list[str]]] = []
    fake_scripts(monkeypatch, calls)
    out = tmp_path / "all.json"
    assert cli.main(["bench", "--quick", "--json", str(out)]) == 0
    assert [c[0] for c in calls] == ["bench_step", "bench_mujoco", "bench_jiminy", "bench_scaling", "bench_sweep",
                                     "bench_reproduce", "bench_gym", "bench_linearise", "bench_overhead",
                                     "bench_rollout"]
    assert all(c[1][0] == "--quick" for c in calls)
    assert json.loads(out.read_text()) == {name: {"benchmark": name} for name in cli.BENCHMARKS}


def test_bench_sweep_quick_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "sweep.json"
    assert load_bench("bench_sweep").main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["benchmark"] == "sweep" and report["quick"] is True and report["cases"] == 4
    assert report["one_worker"]["runs_per_s"] > 0 and report["two_workers"]["runs_per_s"] > 0
    assert report["repeats"] == 1 and len(report["two_workers"]["elapsed_each_s"]) == 1
    assert [len(e) for e in report["two_processes"]["elapsed_each_s"]] == [1, 1]
    assert report["two_processes"]["efficiency"] > 0
    assert report["baseline"] is None and report["throughput_vs_baseline"] is None
    assert {"commit", "uncommitted"} <= set(report["source"])


def test_bench_reproduce_quick_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "reproduce.json"
    assert load_bench("bench_reproduce").main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["benchmark"] == "reproduce" and report["quick"] is True
    assert len(report["current"]["runs_s"]) == 1 and report["baseline"] is None
    # the job without its studies ran to its end (run_timed raises otherwise) and printed its loading time
    assert len(report["current"]["without_studies_s"]) == 1 and report["current"]["results_load_s"][0] > 0
    assert report["speedup_without_studies"] is None
    assert {"planar/runs_and_metrics", "planar/started", "planar/save", "spatial/started", "figures_and_replays",
            "report"} <= set(report["phases_s"])


def test_the_job_without_its_studies_is_the_same_job(tmp_path: Path) -> None:
    """The bound's job (studies replaced by their loaded results) writes the figures and tables of the real job."""
    bench = load_bench("bench_reproduce")
    reproduce(tmp_path / "job", quick=True)
    done = bench.save_studies(tmp_path / "studies.pickle", quick=True)
    with done.open("rb") as fh:  # mark the saved runs, to see below that the job used them instead of running
        saved = pickle.load(fh)
    for comparison, _ in saved.values():
        for entry in comparison["cases"].values():
            entry["wall_time_s"] = 1234.5
    with done.open("wb") as fh:
        pickle.dump(saved, fh)
    got = bench.run_timed(bench.without_studies_command(done, tmp_path / "bare", quick=True))
    assert got["json"]["load_s"] > 0
    figures = sorted(p.name for p in (tmp_path / "job" / "figures").glob("*.png"))
    assert len(figures) == 9
    for name in figures:
        assert (tmp_path / "bare" / "figures" / name).read_bytes() == (tmp_path / "job" / "figures" / name).read_bytes()

    def tables(root: Path) -> dict:  # comparison.json less what differs by design: the command and the runs' times
        doc = json.loads((root / "comparison.json").read_text())
        doc.pop("command")
        for study in doc["studies"].values():
            for case in study["cases"].values():
                case.pop("wall_time_s")
        return doc

    assert tables(tmp_path / "bare") == tables(tmp_path / "job")
    # and the studies were not run again: the runs' wall times are the marked ones of the pickle
    bare = json.loads((tmp_path / "bare" / "comparison.json").read_text())
    assert {e["wall_time_s"] for study in bare["studies"].values() for e in study["cases"].values()} == {1234.5}


def test_baseline_runs_the_other_tree_not_this_one(tmp_path: Path) -> None:
    """The baseline runner imports fbmm from the given tree, not from this checkout's editable install."""
    baseline = load_bench("baseline")
    tree = tmp_path / "old"
    (tree / "fbmm").mkdir(parents=True)
    (tree / "sims").mkdir()
    (tree / "fbmm" / "__init__.py").write_text('__version__ = "0.0-test"\n')
    got = baseline.run_timed(baseline.baseline_python(baseline.check_baseline(tree),
                                                      "import json; print(json.dumps({'v': fbmm.__version__}))"))
    assert got["json"] == {"v": "0.0-test"} and got["wall_s"] > 0
    (tree / "fbmm" / "native").mkdir()
    with pytest.raises(SystemExit, match="pure Python"):
        baseline.check_baseline(tree)
    with pytest.raises(SystemExit, match="not an fbmm source tree"):
        baseline.check_baseline(tmp_path)


def test_run_timed_counts_the_cpu_time_of_the_processes_under_the_command() -> None:
    """A job's workers are its CPU time too: a grandchild that burns 0.3 s of CPU is in ``cpu_s``."""
    baseline = load_bench("baseline")
    burn = "import time\nwhile time.process_time() < 0.3: pass"
    code = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {burn!r}], check=True)"
    got = baseline.run_timed([sys.executable, "-c", code])
    assert got["cpu_s"] >= 0.3 and got["wall_s"] > 0


def test_fbmm_bench_names_no_deleted_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """The scripts' ``wrote <temporary file>`` lines are not shown (the folder is gone after the run)."""
    from sims import cli

    fake_scripts(monkeypatch, [])
    out = tmp_path / "all.json"
    assert cli.main(["bench", "--quick", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    merged = f"wrote {out} ({', '.join(cli.BENCHMARKS)})"
    assert lines == [*(f"{name}: a table line" for name in cli.BENCHMARKS), merged]
    assert out.is_file()


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_quick_closed_loop_window_is_in_contact(name: str) -> None:
    """``--quick`` measures the closed loop in contact, as its name says: the roof/wall force is on in the whole
    measured window (from the shorter run's end to the longer's), read from the recorded contact force."""
    bench = load_bench()
    durations = bench.CLOSED_LOOP[name]["quick_durations_s"]
    r = bench.closed_loop_step(name, durations, 1, 1e-3)
    assert r["status"] == "ok" and r["contact_onset_s"] < durations[0]
    assert r["contact_fraction_in_window"] == 1.0


def test_bench_jiminy_without_an_interpreter_says_not_measured(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "jiminy.json"
    assert load_bench("bench_jiminy").main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["available"] is False and "--python" in report["reason"]
    assert "Jiminy not measured" in capsys.readouterr().out


def test_bench_jiminy_model_is_the_spatial_robot_without_fbmm_tags(tmp_path: Path) -> None:
    """The URDF Jiminy loads has no <fbmm_*> tag; the four tyres are the robot's own points, K2 and damping."""
    import fbmm

    bench = load_bench("bench_jiminy")
    spec = bench._spec(1e-3, 1, (0.05, 0.15), tmp_path / "m.urdf")
    text = (tmp_path / "m.urdf").read_text()
    assert "fbmm_" not in text and "<robot" in text
    robot = fbmm.load_robot("spatial")
    tyres = [e for e in robot.force_elements if type(e).__name__ == "Tyre"]
    assert [t["name"] for t in spec["tyres"]] == [e.name for e in tyres]
    for t, e in zip(spec["tyres"], tyres, strict=True):
        assert t["K2"] == e.K2 and t["c"] == e.c
        assert t["point"] == e.point.tolist()
