"""``fbmm reproduce``: both studies of the paper, all cases: ``index.html``, figures, replays, the reports."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fbmm.files import output_folder
from sims.cli.common import Progress
from sims.reproduce import reproduce

__all__ = ["register", "cmd_reproduce"]


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Both studies of the paper, all cases: index.html, figures, replays, comparison.json and report.md in --out."""
    output_folder(args.out, "--out", create=False)  # before any run
    report = reproduce(Path(args.out), quick=args.quick, progress=Progress("reproduce"), replays=not args.no_replays,
                       workers=args.workers)
    print(f"wrote {report}; open {report.parent / 'index.html'} first")
    return 0


def register(sub: Any) -> None:
    """Add ``fbmm reproduce`` to the sub-parsers."""
    s = sub.add_parser("reproduce", help="both studies of the paper: index.html, figures, replays, report.md")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--quick", action="store_true", help="short runs (for checks)")
    s.add_argument("--no-replays", action="store_true", help="no replays (planar/avee/replay.html, "
                   "spatial/avee/replay.html) and no links to them in index.html")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes making the figures and replays beside the runs, this one helping once its runs "
                   "are done (default: one fewer than the CPUs, at most 4; 0: none, all in this process; forked, "
                   "Linux only)")
    s.set_defaults(func=cmd_reproduce)
