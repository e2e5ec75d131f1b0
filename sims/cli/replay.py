"""``fbmm replay``: a standalone HTML replay of a saved result."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fbmm.files import output_file
from fbmm.result import load_result
from fbmm.viz.result_replay import replay_from_result
from sims.cli.common import Progress

__all__ = ["register", "cmd_replay"]


def cmd_replay(args: argparse.Namespace) -> int:
    """Make a standalone HTML replay from a saved result."""
    output_file(args.html, "--html", create=False)  # the library creates it
    path = replay_from_result(load_result(args.result), Path(args.html), fps=args.fps,
                              progress=Progress(f"replay {Path(args.html).name}"), mesh_dirs=args.mesh_dir)
    print(f"wrote {path}")
    return 0


def register(sub: Any) -> None:
    """Add ``fbmm replay`` to the sub-parsers."""
    s = sub.add_parser("replay", help="standalone HTML replay of a saved result")
    s.add_argument("result", help="a run.npz written by fbmm run")
    s.add_argument("--html", required=True, help="output HTML file")
    s.add_argument("--fps", type=float, default=30.0, help="frames per second of simulated time")
    s.add_argument("--mesh-dir", action="append", default=[], metavar="DIR",
                   help="a further folder the robot's meshes may be read from (repeatable); by default only fbmm's "
                        "robots, example-robot-data and the result's own folder")
    s.set_defaults(func=cmd_replay)
