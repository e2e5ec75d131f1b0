"""``fbmm bench``: every benchmark script of ``benchmarks/`` in this process, their JSON merged into one file.

Each script writes its JSON into a temporary folder that is deleted at the end; the scripts' ``wrote PATH`` lines
for those files are not shown (only ``--json``'s merged file is kept, and named).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import sys
import tempfile
from pathlib import Path
from typing import Any, TextIO

from fbmm.files import output_file
from sims.cli.common import Progress

__all__ = ["register", "cmd_bench", "BENCHMARKS"]

#: The benchmark scripts ``fbmm bench`` runs (``benchmarks/<name>.py``), in order.
BENCHMARKS = ("bench_step", "bench_mujoco", "bench_jiminy", "bench_scaling", "bench_sweep", "bench_reproduce",
              "bench_gym", "bench_linearise", "bench_overhead", "bench_rollout")


class _Without(io.TextIOBase):
    """A text stream that passes its lines on to ``target``, except those containing ``hidden``.

    The scripts print ``wrote PATH`` for their own JSON file; ``fbmm bench`` gives them a temporary folder that is
    deleted when they are done, so those lines would name files that no longer exist.
    """

    def __init__(self, target: TextIO, hidden: str) -> None:
        self.target, self.hidden, self.pending = target, hidden, ""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if self.hidden not in line:
                self.target.write(line + "\n")
        self.target.flush()
        return len(text)

    def flush(self) -> None:
        self.target.flush()


def cmd_bench(args: argparse.Namespace) -> int:
    """Run every benchmark script's ``main`` in this process; ``--json``: one file with a key per script."""
    root = Path(__file__).resolve().parents[2] / "benchmarks"
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    if args.json:  # before the benchmarks, which take minutes
        output_file(args.json, "--json")
    merged: dict[str, Any] = {}
    code = 0
    progress = Progress("bench")
    with tempfile.TemporaryDirectory() as tmp:
        for i, name in enumerate(BENCHMARKS):
            progress(f"bench {name} ({i + 1}/{len(BENCHMARKS)})", i / len(BENCHMARKS))
            out = Path(tmp) / f"{name}.json"
            extra = ["--python", args.jiminy_python] if name == "bench_jiminy" and args.jiminy_python else []
            with contextlib.redirect_stdout(_Without(sys.stdout, tmp)):
                code = max(code, int(importlib.import_module(name).main(
                    [*(["--quick"] if args.quick else []), *extra, "--json", str(out)]) or 0))
            if out.is_file():
                merged[name] = json.loads(out.read_text())
        progress("bench", 1.0)
    if args.json:
        path = Path(args.json)
        path.write_text(json.dumps(merged, indent=2) + "\n")
        print(f"wrote {path} ({', '.join(merged)})")
    return code


def register(sub: Any) -> None:
    """Add ``fbmm bench`` to the sub-parsers."""
    s = sub.add_parser("bench", help="step-time benchmarks")
    s.add_argument("--json", help="write the figures as JSON to this file")
    s.add_argument("--quick", action="store_true", help="tiny sizes")
    s.add_argument("--jiminy-python", metavar="PATH",
                   help="an interpreter with jiminy_py (its own venv: it ships its own pinocchio) for bench_jiminy; "
                        "without it that script reports 'not measured'")
    s.set_defaults(func=cmd_bench)
