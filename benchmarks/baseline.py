"""Run a benchmark's code against another checkout of fbmm, for before/after figures measured in one run.

A *baseline* is a folder holding an older fbmm source tree, for example the 0.1.0 release::

    git worktree add ../fbmm-0.1.0 5920ed5

(``5920ed5`` is the commit of the release; a clone that fetched the tag can name it ``v0.1.0``.)

It must be pure Python (fbmm 0.1.x): a checkout with a compiled part would need its own build. Its code runs in a
fresh interpreter of this virtualenv (the same numpy, Pinocchio and scipy), with this checkout's editable install
taken off the import path and the baseline put first, so ``import fbmm`` finds the baseline's files (checked).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["check_baseline", "baseline_python", "run_timed"]

_BOOTSTRAP = """
import sys
from pathlib import Path
checkout = Path({checkout!r}).resolve()
# the editable install of this checkout maps fbmm, controllers and sims to its files: remove its finder
sys.meta_path = [f for f in sys.meta_path if "ScikitBuild" not in type(f).__name__]
sys.path.insert(0, str(checkout))
import fbmm
if not Path(fbmm.__file__).resolve().is_relative_to(checkout):
    raise SystemExit(f"baseline: imported fbmm from {{fbmm.__file__}}, not from {{checkout}}")
"""


def check_baseline(path: str | Path) -> Path:
    """The baseline folder, resolved; ``SystemExit`` with a one-line reason if it is not a pure-Python fbmm tree."""
    root = Path(path).resolve()
    if not (root / "fbmm" / "__init__.py").is_file() or not (root / "sims").is_dir():
        raise SystemExit(f"--baseline {path}: not an fbmm source tree (no fbmm/__init__.py and sims/)")
    if (root / "fbmm" / "native").is_dir():
        raise SystemExit(f"--baseline {path}: has a compiled part (fbmm/native/); a baseline must be pure Python "
                         "(fbmm 0.1.x, e.g. `git worktree add ../fbmm-0.1.0 5920ed5`)")
    return root


def describe_baseline(checkout: Path) -> dict[str, Any]:
    """What the JSON says about a baseline tree: its fbmm version and git commit, never its path on this machine."""
    version = None
    init = (checkout / "fbmm" / "__init__.py").read_text(encoding="utf-8")
    for line in init.splitlines():
        if line.startswith("__version__"):
            version = line.split("=", 1)[1].strip().strip("\"'")
    try:
        commit = subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"fbmm_version": version, "commit": commit}


def baseline_label(described: dict[str, Any]) -> str:
    """How the scripts print a baseline: ``fbmm 0.1.0 (5920ed5)`` from :func:`describe_baseline`'s dict."""
    return f"fbmm {described.get('fbmm_version')} ({str(described.get('commit'))[:7]})"


def baseline_python(checkout: Path, code: str) -> list[str]:
    """The command that runs ``code`` against ``checkout`` in a fresh interpreter of this environment."""
    return [sys.executable, "-c", _BOOTSTRAP.format(checkout=str(checkout)) + code]


def run_timed(command: list[str], *, cwd: str | Path | None = None, timeout: float = 1800.0) -> dict[str, Any]:
    """Run ``command``; its wall time [s], exit code and, when its last stdout line is JSON, that object.

    ``cpu_s`` is the CPU time (user + system) [s] of the command and of every process under it that was waited for
    (e.g. its worker processes), from ``getrusage(RUSAGE_CHILDREN)`` before and after.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise SystemExit(f"{' '.join(command[:3])} ... failed (exit {proc.returncode}):\n" + "\n".join(tail))
    out: dict[str, Any] = {"wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode}
    lines = proc.stdout.strip().splitlines()
    if lines:
        try:
            out["json"] = json.loads(lines[-1])
        except json.JSONDecodeError:
            pass
    return out
