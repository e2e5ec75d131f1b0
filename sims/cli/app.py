"""The ``fbmm`` command: its parser and entry point; each sub-command is a module of :mod:`sims.cli`.

Every library error (:class:`fbmm.FbmmError`), every usage error (:class:`Parser`) and every error of the operating
system (an ``OSError``: a file that cannot be written, a full disk) becomes one line on stderr and exit code 2;
``--debug`` shows the traceback. A run that diverges saves what it computed before exiting.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from collections.abc import Sequence
from typing import NoReturn

from fbmm.errors import FbmmError
from sims.cli import bench, compare, damping, identify, info, modes, replay, reproduce, run, sweep

__all__ = ["main", "build_parser", "COMMANDS", "Parser"]

#: The sub-command modules, in the order ``fbmm --help`` lists them; each has ``register(subparsers)``.
COMMANDS = (info, run, compare, damping, reproduce, replay, bench, modes, sweep, identify)


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line, ``fbmm: error: ...`` with a hint to ``--help``, exit 2.

    argparse prints the whole usage before its error; a library error is one line, and so is this (the sub-command
    parsers argparse creates are of this class too).
    """

    def error(self, message: str) -> NoReturn:
        """Print ``fbmm: error: <message> (see '<prog> --help')`` on stderr and exit with code 2."""
        self.exit(2, f"fbmm: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``fbmm``."""
    p = Parser(prog="fbmm", description="Flexible-base mobile manipulators: SMIC, AVCB, AVEE "
               "on Pinocchio. Errors print one line and exit 2 (--debug for a traceback).")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fbmm`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (one line printed by Parser.error) or --help
        return 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 2
    if not args.debug:  # warnings as one line, like errors
        warnings.formatwarning = lambda message, category, *_, **__: f"fbmm: warning: {message}\n"
    try:
        return int(args.func(args) or 0)
    except (FbmmError, OSError) as exc:
        if isinstance(exc, BrokenPipeError):  # stdout closed early (`fbmm info | head`): as Python does
            raise
        if args.debug:
            traceback.print_exc()
        print(f"fbmm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fbmm: interrupted", file=sys.stderr)
        return 130
