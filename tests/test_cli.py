"""The fbmm command: one-line errors with exit code 2, runs that write their files, replays."""

import json
import subprocess
import sys

import pytest

from sims.cli import main


def test_help_lists_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    for cmd in ("info", "run", "compare", "reproduce", "replay", "bench"):
        assert cmd in out


def test_info_robot_and_scenario(capsys):
    assert main(["info", "planar"]) == 0
    out = capsys.readouterr().out
    assert "nq = 4" in out and "suspension" in out.lower() and "'ee'" in out
    assert main(["info", "spatial"]) == 0
    out = capsys.readouterr().out
    assert "nv = 10" in out and out.count("Tyre ") == 4
    assert main(["info", "--scenario", "planar"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "assumption:" in out and "wall_stiffness" in out


def test_bad_input_is_one_line_and_exit_2(capsys):
    assert main(["info", "planar", "--set", "m1=-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "m1" in err and "> 0" in err and "Traceback" not in err
    assert main(["run", "planar", "--set", "nosuch=1", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert "nosuch" in err and "valid:" in err
    assert main(["run", "nosuch", "--out", "x"]) == 2
    assert "scenario" in capsys.readouterr().err


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sims.cli", "run", "planar", "--set", "dt=-1", "--out",
                           str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "dt" in proc.stderr


def test_run_writes_results_and_replay(tmp_path, capsys):
    out = tmp_path / "avee"
    assert main(["run", "planar", "--vibration", "avee", "--duration", "1.8", "--out", str(out), "--replay"]) == 0
    assert (out / "run.npz").is_file() and (out / "run.json").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["contact_onset_s"] is not None
    # 1.8 s: the base cannot have settled 0.2 s after contact; the file says so and keeps full precision
    assert metrics["base_settled"] is False and metrics["base_settling_time_s"] is None
    assert metrics["base_settling_residual"] > 0.05
    printed = json.loads(capsys.readouterr().out.splitlines()[0])
    assert printed["base_settled"] is False
    assert printed["contact_onset_s"] == round(metrics["contact_onset_s"], 3)  # times to the 1 ms sample spacing
    assert printed["contact_force_steady_N"] == float(f"{metrics['contact_force_steady_N']:.4g}")
    html = (out / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) < 5_000_000
    again = tmp_path / "again.html"
    assert main(["replay", str(out / "run.npz"), "--html", str(again)]) == 0
    assert again.is_file()


def test_replay_of_missing_file_is_an_error(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.npz"), "--html", str(tmp_path / "x.html")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_diverged_run_keeps_its_partial_result(tmp_path):
    from fbmm.result import load_result

    out = tmp_path / "div"
    proc = subprocess.run([sys.executable, "-m", "sims.cli", "run", "planar", "--set", "dt=0.08", "--set",
                           "control_period=0.08", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[0].startswith("fbmm: warning: dt = 0.08 s is above the stability estimate")
    assert lines[-1].startswith("fbmm: error: kinetic energy") or "max_speed" in lines[-1] or "diverged" in lines[-1]
    partial = load_result(out / "run.npz")
    assert partial.meta["status"] == "diverged" and 1 < len(partial) < 51


def test_an_operating_system_error_is_one_line_and_exit_2(capsys, monkeypatch):
    """What the OS refuses after the checks (here: a write denied) is one line too; a closed stdout is not hidden."""
    import sims.cli.info as info_cmd

    def denied(args):
        raise PermissionError(13, "Permission denied", "out/run.npz")

    monkeypatch.setattr(info_cmd, "cmd_info", denied)
    assert main(["info", "planar"]) == 2
    err = capsys.readouterr().err
    assert err == "fbmm: error: [Errno 13] Permission denied: 'out/run.npz'\n"

    def closed(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(info_cmd, "cmd_info", closed)
    with pytest.raises(BrokenPipeError):
        main(["info", "planar"])


def test_debug_shows_the_traceback(capsys):
    assert main(["--debug", "info", "planar", "--set", "m1=-1"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "ParameterError" in err


def test_run_plot_writes_the_standard_figures(tmp_path):
    out = tmp_path / "fig"
    assert main(["run", "planar", "--vibration", "avcb", "--duration", "1.8", "--out", str(out), "--plot"]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"ee_position.png", "contact_force.png", "base_vibration.png", "active_force.png",
            "joint_torques.png"} <= set(pngs)
    for name in pngs:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_usage_errors_are_one_line_with_a_hint(capsys):
    """argparse's errors as fbmm's: one ``fbmm: error:`` line naming the command's --help, exit code 2."""
    for argv, text in ((["run", "planar"], "the following arguments are required: --out (see 'fbmm run --help')"),
                       (["run", "planar", "--out", "x", "--bogus"], "unrecognized arguments: --bogus"),
                       (["nosuch"], "invalid choice: 'nosuch'"),
                       (["sweep", "planar", "--out", "x", "--samples", "two"], "argument --samples: invalid int")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("fbmm: error: ") and err.count("\n") == 1 and text in err, err
        assert "usage:" not in err
    proc = subprocess.run([sys.executable, "-m", "sims.cli", "run"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stderr.startswith("fbmm: error:")


def test_help_lists_every_registered_name(capsys):
    """``fbmm run --help`` and ``fbmm info --help`` list the names of the registries, and only those."""
    from fbmm.robot import robot_names
    from sims.scenario import scenario_names

    for command in ("run", "sweep", "modes", "compare"):
        assert main([command, "--help"]) == 0
        out = " ".join(capsys.readouterr().out.split())
        assert f"scenario: {', '.join(scenario_names())} " in out, command
    assert main(["info", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert f"robot: {', '.join(robot_names())}, or a" in out and ", ".join(scenario_names()) in out
    assert set(robot_names()) >= {"planar", "spatial", "ur5", "panda"}


def test_info_of_an_unknown_name_lists_both_kinds(capsys):
    from fbmm.robot import robot_names
    from sims.scenario import scenario_names

    assert main(["info", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert "wants a robot: 'nosuch' is neither a robot nor a description file" in err
    assert f"robots (fbmm info NAME): {', '.join(robot_names())}" in err
    assert f"scenarios (fbmm info --scenario NAME): {', '.join(scenario_names())}" in err
    assert main(["info", "--scenario", "ur5"]) == 2
    assert "wants a scenario: 'ur5' is not one (it is a robot: fbmm info ur5)" in capsys.readouterr().err
    assert main(["info", "panda"]) == 0  # every listed robot works


def test_robot_parameters_by_the_robots_own_name(tmp_path, capsys):
    assert main(["run", "planar", "--set", "k=500", "--duration", "0.05", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "run.json").read_text())["robot_params"]["k"] == 500.0


def test_sweep_says_what_is_missing(tmp_path, capsys):
    assert main(["sweep", "planar", "--samples", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--samples 2 needs the ranges to sample: at least one --vary PARAM=lo:hi" in err and "None" not in err
    assert main(["sweep", "planar", "--vary", "mu=0:1", "--out", str(tmp_path)]) == 2
    assert "--vary needs --samples N" in capsys.readouterr().err


def test_compare_json_carries_the_settled_flags_rounded(capsys):
    """``compare --json``: a run too short to settle says so (null time, flag false, residual); numbers printed to
    the digits the measurement supports, against the library's full-precision comparison of the same runs."""
    from fbmm.run_metrics import rounded
    from sims.reproduce import compare

    assert main(["compare", "planar", "--json", "--duration", "1.8"]) == 0
    printed = json.loads(capsys.readouterr().out)
    full = compare("planar", duration=1.8)
    for case, entry in printed["cases"].items():
        assert entry["base_settled"] is False and entry["base_settling_time_s"] is None
        assert entry["base_settling_residual"] > 0.05
        want = json.loads(json.dumps(rounded(full["cases"][case])))
        assert {k: v for k, v in entry.items() if k != "wall_time_s"} == \
            {k: v for k, v in want.items() if k != "wall_time_s"}
        onset = full["cases"][case]["contact_onset_s"]
        assert entry["contact_onset_s"] == round(onset, 3) and len(repr(entry["contact_onset_s"])) <= 6


def test_sweep_table_carries_the_settled_flags(tmp_path, capsys):
    from fbmm.sweep import read_results

    assert main(["sweep", "planar", "--grid", "mu=0,0.1", "--duration", "1.8", "--out", str(tmp_path), "--quiet"]) == 0
    rows = read_results(tmp_path / "results.csv")
    assert len(rows) == 2
    for row in rows:
        assert row["base_settled"] is False and row["base_settling_time_s"] is None
        assert row["contact_force_settled"] is False
