"""The examples are runnable scripts; run them headless (the README's example is one of them)."""

import runpy
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parent.parent / "examples").glob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(path, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(path), run_name="__main__")
    out = capsys.readouterr().out
    assert out.strip()
    if path.name == "planar_smic_avee.py":
        # The README quotes this line: the contact force settles on F_d = 2.25 N.
        assert "steady force 2.250 N" in out
        assert (tmp_path / "planar_smic_avee.npz").is_file()
