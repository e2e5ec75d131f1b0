"""sims.reproduce: the paper's study end to end (quick mode), the table, the claims, and fbmm.plots."""

from __future__ import annotations

import copy
import gc
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fbmm import plots, run_metrics
from fbmm.errors import ParameterError
from fbmm.result import Result, load_result
from sims import reproduce as rp

PNG = b"\x89PNG\r\n\x1a\n"
CASES = ("none", "avcb", "avee")
PLANAR_FIGS = ("ee_position", "contact_force", "base_vibration", "active_force", "torque_link1", "torque_link2")
SPATIAL_FIGS = ("base_vibration", "contact_force", "ee_path_3d")


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("reproduce")
    seen: set[str] = set()
    thresholds: set[tuple[int, int, int]] = set()
    before = gc.get_threshold()

    def progress(label: str, fraction: float) -> None:
        seen.add(label)
        thresholds.add(gc.get_threshold())

    report = rp.reproduce(d, quick=True, progress=progress)
    assert report == d / "report.md"
    # the collector's young threshold is raised while the job runs, and restored after it
    assert thresholds == {(rp.GC_YOUNG_THRESHOLD, *before[1:])} and gc.get_threshold() == before
    assert seen == {f"{s}/{c}" for s in ("planar", "spatial") for c in CASES} | {"planar/avee replay",
                                                                                    "spatial/avee replay"}
    return d


def test_reproduce_writes_runs_and_metrics(out: Path) -> None:
    for study, duration in rp.QUICK_DURATIONS.items():
        for case in CASES:
            case_dir = out / study / case
            res = load_result(case_dir / "run.npz")
            assert res.t[-1] == pytest.approx(duration)
            metrics = json.loads((case_dir / "metrics.json").read_text())
            assert metrics["status"] == "ok"
            assert set(rp.METRIC_KEYS) <= set(metrics)
            # quick runs end 0.25-0.6 s after contact: nothing has settled, and the files say so
            assert metrics["base_settled"] is False and metrics["base_settling_time_s"] is None


def test_reproduce_writes_figures(out: Path) -> None:
    names = [f"planar_{n}" for n in PLANAR_FIGS] + [f"spatial_{n}" for n in SPATIAL_FIGS]
    assert sorted(p.stem for p in (out / "figures").glob("*.png")) == sorted(names)
    for name in names:
        data = (out / "figures" / f"{name}.png").read_bytes()
        assert data[:8] == PNG
        assert 5_000 < len(data) < 400_000  # small PNGs


def test_the_figures_drawn_in_a_worker_are_the_ones_drawn_here(out: Path, tmp_path: Path) -> None:
    """reproduce() hands its figures to forked workers (sims.background): the PNGs a worker draws are the same
    bytes as write_figures() draws in this process from the saved runs, and as reproduce() wrote. The workers
    are forked in a fresh interpreter, as by the CLI (this test process may run threads, which forbid forking)."""
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from fbmm.result import load_result
        from sims import reproduce as rp
        from sims.background import Background
        out, there = Path({str(out)!r}), Path({str(tmp_path / "there")!r})
        with Background(workers=1) as bg:
            assert bg.workers == 1, bg.why_inline
            for study in ("planar", "spatial"):
                results = {{c: load_result(out / study / c / "run.npz") for c in {CASES!r}}}
                stems, usable = rp._study_figures(study, results)
                futures = [bg.submit(rp._render_figure, study, s, usable, there, 90.0) for s in stems]
                print(*[p.name for p in Background.results(futures)])
    """)
    if not sys.platform.startswith("linux"):
        pytest.skip("the pool forks on Linux only")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for study, line in zip(("planar", "spatial"), done.stdout.splitlines(), strict=True):
        results = {c: load_result(out / study / c / "run.npz") for c in CASES}
        here = rp.write_figures(study, results, tmp_path / "here")
        assert [p.name for p in here] == line.split()
        for p in here:
            data = p.read_bytes()
            assert data == (tmp_path / "there" / p.name).read_bytes() == (out / "figures" / p.name).read_bytes()


def test_comparison_json_schema(out: Path) -> None:
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["quick"] is True and doc["command"].startswith("fbmm reproduce --out ")
    assert set(doc["studies"]) == {"planar", "spatial"}
    for study, cmp_ in doc["studies"].items():
        assert {"scenario", "cases", "paper", "claims"} <= set(cmp_)
        assert cmp_["scenario"] == study
        assert list(cmp_["cases"]) == list(CASES)
        for case, entry in cmp_["cases"].items():
            keys = set(rp.METRIC_KEYS) | {"status", "message", "wall_time_s"}
            if study == "spatial":
                keys |= set(rp._SPATIAL_KEYS)
            assert keys <= set(entry), (study, case, keys - set(entry))
            assert (entry["active_window_contact_s"] is None) == (case == "none")
        assert all(isinstance(c["holds"], bool) for c in cmp_["claims"])


def test_report_mentions_cases_claims_and_assumptions(out: Path) -> None:
    text = (out / "report.md").read_text()
    for case in CASES:
        assert f"`{case}`" in text
    assert "fbmm reproduce --out" in text
    assert "holds" in text and "assumption:" in text
    assert "not settled (residual" in text  # a settling time is never the run length posing as a result
    assert "1.71" in text and "1.52" in text
    for png in (out / "figures").glob("*.png"):
        assert f"figures/{png.name}" in text


def _cells(table: str, label: str) -> list[str]:
    """The cells of the table row whose metric label is ``label`` (columns are separated by 2+ spaces)."""
    row = next(line for line in table.splitlines() if line.startswith(label + "  "))
    return [c.strip() for c in row[len(label):].split("  ") if c.strip()]


def test_format_table_puts_each_number_in_its_row_and_column(out: Path) -> None:
    doc = json.loads((out / "comparison.json").read_text())
    cmp_ = doc["studies"]["planar"]
    table = rp.format_table(cmp_)
    header = table.splitlines()[1].split()
    assert header == ["metric", "none", "avcb", "paper", "avcb", "avee", "paper", "avee"]
    # ours, as printed by format_metric, and the paper's number with its marker, in the row of that metric
    cells = _cells(table, "peak active force in contact [N]")
    avcb, avee = cmp_["cases"]["avcb"], cmp_["cases"]["avee"]
    assert cells == ["0", run_metrics.format_metric(avcb, "peak_active_force_contact_N"), "~ 1.71",
                     run_metrics.format_metric(avee, "peak_active_force_contact_N"), "~ 1.52"]
    assert _cells(table, "base settling time [s]")[2] == "< 2.3"
    # a run that has not settled reads so, in its own column, with its residual
    assert avee["base_settled"] is False
    residual = f"{avee['base_settling_residual']:.2g}"
    assert _cells(table, "base settling time [s]")[3:5] == [f"not settled (residual {residual})", "< 1.8"]
    # rows with no value in any case are left out (the controller's own error: only with slow feedback)
    assert "controller's tangential RMS error" not in table
    spatial = rp.format_table(doc["studies"]["spatial"])
    assert "controller's tangential RMS error, rigid base [m]" in spatial
    assert "the paper reports no numbers for this study" in spatial


# ------------------------------------------------------------------------------- claims on hand-made numbers
def _entry(**kw: object) -> dict[str, object]:
    base: dict[str, object] = {"status": "ok", "message": None, **{k: None for k in rp.METRIC_KEYS}}
    base.update(kw)
    return base


PLANAR = {
    "scenario": "planar",
    "F_d_N": 2.25,
    "paper": rp.PAPER["planar"],
    "cases": {
        "none": _entry(contact_force_steady_N=2.25, ee_normal_steady_error_m=0.0),
        "avcb": _entry(peak_active_force_contact_N=1.7, active_window_contact_s=[1.6, 2.5], base_settling_time_s=2.3,
                       contact_force_settling_time_s=2.0, contact_force_steady_N=2.30, ee_normal_steady_error_m=5e-4,
                       gains={"smic": {}, "avcb": {"K_bI": 8.0, "K_bD": 80.0, "K_bP": 8.0}}),
        "avee": _entry(peak_active_force_contact_N=1.5, active_window_contact_s=[1.6, 1.75], base_settling_time_s=1.8,
                       contact_force_settling_time_s=2.6, contact_force_steady_N=2.50, ee_normal_steady_error_m=2e-3,
                       gains={"smic": {}, "avee": {"K_eI": 0.6, "K_eD": 7.0, "K_eP": 1.0}}),
    },
}


def _holds(cmp_: dict) -> list[bool]:
    return [c["holds"] for c in rp.claims(cmp_)]


def test_planar_claims_known_answers() -> None:
    result = rp.claims(PLANAR)
    assert all(set(c) == {"claim", "paper", "ours", "verdict", "holds"} for c in result)
    assert all(c["verdict"] in rp.VERDICTS and c["holds"] is (c["verdict"] == "holds") for c in result)
    # peak force, window, base settling hold; contact-force settling does not (2.6 > 2.0, beyond 20 %);
    # force: AVCB 2.2 % off holds, AVEE 11 % off does not; EE: AVCB 0.5 mm holds, AVEE 2 mm does not.
    assert _holds(PLANAR) == [True, True, True, False, True, False, True, False]
    assert "1.52" in result[0]["paper"] and "1.5 N" in result[0]["ours"]
    assert not any("gain" in c["claim"] for c in result)  # inputs, not results: no claim compares them


@pytest.mark.parametrize(("index", "key"), [(0, "peak_active_force_contact_N"), (1, "active_window_contact_s"),
                                            (2, "base_settling_time_s"), (3, "contact_force_settling_time_s")])
def test_planar_ordering_claims_flip_with_their_metric(index: int, key: str) -> None:
    """Swap AVEE's and AVCB's value of the claim's metric: the verdict flips, and no other claim changes."""
    before = _holds(PLANAR)
    cmp_ = copy.deepcopy(PLANAR)
    cases = cmp_["cases"]
    cases["avee"][key], cases["avcb"][key] = cases["avcb"][key], cases["avee"][key]
    after = _holds(cmp_)
    assert after[index] is not before[index]
    assert [a for i, a in enumerate(after) if i != index] == [b for i, b in enumerate(before) if i != index]


def test_planar_claims_tolerances_and_unsettled_runs() -> None:
    assert rp.claims(PLANAR, force_tolerance=0.2)[5]["holds"] is True  # AVEE 11 % off
    assert rp.claims(PLANAR, ee_tolerance_m=5e-3)[7]["holds"] is True  # AVEE 2 mm off
    cmp_ = copy.deepcopy(PLANAR)
    cmp_["cases"]["avee"].update(base_settling_time_s=None, base_settled=False, base_settling_residual=0.3)
    claim = rp.claims(cmp_)[2]
    assert claim["holds"] is False and "not settled (residual 0.3)" in claim["ours"]


def test_claims_on_diverged_or_missing_cases_do_not_hold() -> None:
    cmp_ = copy.deepcopy(PLANAR)
    cmp_["cases"]["avee"]["status"] = "diverged"
    result = rp.claims(cmp_)
    assert [c["holds"] for c in result[:4]] == [False] * 4
    assert "diverged" in result[0]["ours"]
    del cmp_["cases"]["avcb"]
    assert not any(c["holds"] for c in rp.claims(cmp_)[:5])
    assert rp.claims({"scenario": "other", "cases": {}}) == []


def test_spatial_claims_known_answers() -> None:
    cmp_ = {"scenario": "spatial", "F_d_N": 2.5, "cases": {
        "none": _entry(base_vibration_rms_after_contact_m=0.01, base_vibration_settling_time_s=8.0,
                       contact_force_settling_time_s=5.0, peak_contact_force_N=40.0, contact_force_steady_N=2.0),
        "avee": _entry(base_vibration_rms_after_contact_m=0.005, base_vibration_settling_time_s=6.0,
                       contact_force_settling_time_s=7.0, peak_contact_force_N=30.0, contact_force_steady_N=2.45,
                       ee_path_rms_error_m=0.017, ee_path_max_error_m=0.048),
    }}
    result = rp.claims(cmp_)
    assert [c["holds"] for c in result] == [True, True, False, True, False, True, False]
    assert "none" in result[0]["ours"] and "avee" in result[0]["ours"]
    assert "17 mm RMS, 48 mm max" in result[-1]["ours"]
    cmp_["cases"]["avee"]["ee_path_rms_error_m"] = 5e-4  # within 1 mm of the path: traced
    assert rp.claims(cmp_)[-1]["holds"] is True
    # F_d taken from steady - error when the comparison has no F_d_N
    del cmp_["F_d_N"]
    cmp_["cases"]["avee"]["contact_force_steady_error_N"] = -0.05
    assert rp.claims(cmp_)[-2]["holds"] is True


def test_compare_validates_before_running() -> None:
    with pytest.raises(ParameterError):
        rp.compare("planar", cases=("avcb", "bogus"))
    with pytest.raises(ParameterError):
        rp.compare("nowhere")
    with pytest.raises(ParameterError):
        rp.compare("planar", not_a_parameter=1.0)


def test_compare_records_divergence_and_goes_on(monkeypatch: pytest.MonkeyPatch) -> None:
    from fbmm.errors import SimulationDiverged

    real_run = rp.run

    def fake_run(scn, progress=None, **kw):  # the AVCB run diverges after its partial result
        res = real_run(scn, progress=progress, **kw)
        if scn.vibration == "avcb":
            part = Result({k: v[: len(v) // 2] for k, v in res.arrays.items()}, res.meta)
            raise SimulationDiverged("state became non-finite (test)", time=0.05, step=50, result=part)
        return res

    monkeypatch.setattr(rp, "run", fake_run)
    cmp_, results = rp.compare("planar", duration=0.1, return_results=True)
    assert cmp_["cases"]["avcb"]["status"] == "diverged"
    assert "non-finite" in cmp_["cases"]["avcb"]["message"]
    assert cmp_["cases"]["avcb"]["simulated_s"] == pytest.approx(0.049, abs=2e-3)
    assert cmp_["cases"]["none"]["status"] == cmp_["cases"]["avee"]["status"] == "ok"
    assert len(results["avcb"]) < len(results["avee"])
    assert "diverged" in rp.format_table(cmp_)


# ------------------------------------------------------------------------------- fbmm.plots on one run
def test_save_run_figures_and_plot_api(out: Path, tmp_path: Path) -> None:
    planar = load_result(out / "planar" / "avee" / "run.npz")
    spatial = load_result(out / "spatial" / "avee" / "run.npz")
    paths = plots.save_run_figures(planar, tmp_path / "p")
    assert [p.stem for p in paths] == ["ee_position", "contact_force", "base_vibration", "active_force",
                                       "joint_torques"]
    paths = plots.save_run_figures(spatial, tmp_path / "s")
    assert paths[-1].name == "ee_path_3d.png"
    assert all(p.read_bytes()[:8] == PNG for p in paths)
    fig = plots.plot_base_vibration(spatial)
    assert len(fig.axes) == 3
    fig = plots.plot_joint_torques({"a": planar, "b": planar}, joints=["theta2"])
    assert len(fig.axes[0].lines) >= 2
    line = plots.plot_ee_position(planar).axes[0].lines[0]
    assert np.allclose(line.get_ydata(), planar.ee_position[:, 2])  # planar normal coordinate is world z
    line = plots.plot_ee_position(spatial).axes[0].lines[0]
    assert np.allclose(line.get_ydata(), spatial.ee_position[:, 1])  # spatial pushes along world y
    with pytest.raises(ValueError):
        plots.plot_joint_torques(planar, joints=["theta9"])


# ---------------------------------------------------------------------------------------------- index.html
INDEX_JS = """
return {
    images: Array.from(document.images).map(i => ({src: i.getAttribute("src"), complete: i.complete,
                                                   width: i.naturalWidth})),
    links: Array.from(document.querySelectorAll("a[href]")).map(a => a.getAttribute("href")),
    replays: Array.from(document.querySelectorAll("a.replay")).map(a => a.href),
    tables: document.querySelectorAll("table").length,
    rows: Array.from(document.querySelectorAll("table tr")).map(r => r.cells[0].textContent),
    title: document.title,
};
"""


def test_reproduce_writes_the_replays_and_an_index(out: Path) -> None:
    """The two AVEE replays and index.html: relative links only, every one to a file that is there."""
    import re

    for study in ("planar", "spatial"):
        page = (out / study / "avee" / "replay.html").read_text()
        assert "<html" in page.lower() and "MeshCat.Viewer" in page
    index = (out / "index.html").read_text()
    targets = re.findall(r'(?:href|src)="([^"]+)"', index)
    assert "planar/avee/replay.html" in targets and "spatial/avee/replay.html" in targets
    assert "figures/planar_ee_position.png" in targets and "report.md" in targets
    for target in targets:
        if target.startswith("#"):
            continue
        assert "://" not in target and not target.startswith("/"), target  # relative: the folder can move
        assert (out / target).is_file(), target
    for name in PLANAR_FIGS:
        assert f'src="figures/planar_{name}.png"' in index
    table = rp.format_table(json.loads((out / "comparison.json").read_text())["studies"]["planar"])
    assert "contact onset [s]" in table and "<td>contact onset [s]</td>" in index  # the report's rows
    assert "<b>holds</b>" in index or "<b>does not hold</b>" in index


def test_reproduce_restores_the_collector_threshold_after_an_error_and_leaves_an_off_one_alone() -> None:
    before = gc.get_threshold()
    with pytest.raises(ParameterError, match="studies"):
        rp.reproduce("unused", studies=("nope",))
    assert gc.get_threshold() == before
    try:
        gc.set_threshold(0, *before[1:])  # automatic collection off: stays off
        with rp._fewer_collections():
            assert gc.get_threshold()[0] == 0
        gc.set_threshold(2 * rp.GC_YOUNG_THRESHOLD, *before[1:])  # already higher: kept
        with rp._fewer_collections():
            assert gc.get_threshold()[0] == 2 * rp.GC_YOUNG_THRESHOLD
    finally:
        gc.set_threshold(*before)


def test_reproduce_without_replays(tmp_path: Path) -> None:
    rp.reproduce(tmp_path, quick=True, studies=("planar",), replays=False)
    assert not (tmp_path / "planar" / "avee" / "replay.html").exists()
    index = (tmp_path / "index.html").read_text()
    assert "replay.html" not in index and 'src="figures/planar_ee_position.png"' in index


@pytest.mark.browser
def test_the_index_opens_from_file_with_its_images_and_replays(out: Path) -> None:
    """Headless Chromium from file:// with no server: the page loads, every image decodes, every link resolves,
    and each replay link opens a playing replay."""
    from fbmm.viz.browser import browser_missing, headless_chromium, open_replay

    reason = browser_missing()
    if reason is not None:
        pytest.skip(f"headless browser test needs Debian chromium + chromium-driver: {reason}")
    with headless_chromium((1100, 800)) as driver:
        driver.get((out / "index.html").resolve().as_uri())
        page = driver.execute_script(INDEX_JS)
        assert page["title"].startswith("fbmm: reproduction")
        assert len(page["images"]) == len(PLANAR_FIGS) + len(SPATIAL_FIGS)
        for img in page["images"]:
            assert img["complete"] and img["width"] > 100, img  # loaded and decoded
        for href in page["links"]:
            if not href.startswith("#"):
                assert (out / href).is_file(), href
        assert page["tables"] == 2 and "base settling time [s]" in page["rows"]
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert severe == []
        assert len(page["replays"]) == 2
        for url in page["replays"]:
            assert url.startswith("file://")
            count = open_replay(driver, Path(url.removeprefix("file://")), timeout=90)
            assert count > 3
            assert driver.execute_script("return window.viewer.animator.actions.length") > 0


def test_cli_reproduce_points_to_the_index(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    assert main(["reproduce", "--quick", "--no-replays", "--out", str(tmp_path)]) == 0
    assert f"open {tmp_path / 'index.html'} first" in capsys.readouterr().out
    assert (tmp_path / "index.html").is_file() and not list(tmp_path.glob("*/*/replay.html"))


def test_cli_reproduce_refuses_a_negative_worker_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    assert main(["reproduce", "--quick", "--workers", "-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "workers" in err and ">= 0" in err and "Traceback" not in err
