"""The ``misreward`` command line: each subcommand calls the same function as the Python API.

The top layer: one module per command here (``cli/<command>.py``), the only place argparse lives;
each offers ``add_commands(subparsers)`` and sets ``func`` on its parsers. The stage packages
below know nothing of it.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from contextlib import contextmanager

from misreward.artifacts import VERIFY_ENV
from misreward.errors import MisrewardError, one_line
from misreward.progress import Terminated, configure_logging, interrupts_kept

COMMAND_MODULES = [  # in the order of ``misreward --help`` (and of docs/guide/cli.md)
    "misreward.cli.tasks",
    "misreward.cli.reward",
    "misreward.cli.run",
    "misreward.cli.study",
    "misreward.cli.diagnose",
    "misreward.cli.probe",
    "misreward.cli.label",
    "misreward.cli.report",
    "misreward.cli.findings",
    "misreward.cli.check",
    "misreward.cli.calibrate",
    "misreward.cli.stages",
]


class OneLineParser(argparse.ArgumentParser):
    """Argparse's errors (a bad choice, ``--lr abc``) as one line like every other error, not usage + error."""

    def error(self, message: str):
        self.exit(2, f"misreward: error: {self.prog}: {message} (see {self.prog} --help)\n")


def directory(text: str):
    """An ``--out`` that is (or will be) a directory: refused at parse time where it, or a folder
    above it, is a file, before any stage starts."""
    from pathlib import Path

    path = Path(text)
    blocker = next((p for p in (path, *path.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        where = "" if blocker == path else f" ({blocker} is a file)"
        raise argparse.ArgumentTypeError(f"{text} is not a directory{where}; give a directory (created if missing)")
    return path


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="misreward", description="Reward misidentification in preference-based reward learning.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging and full tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return parser


STAGE_COMMANDS = ("demo", "run", "study")  # the commands that build cached stages


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(logging.DEBUG if args.verbose else logging.INFO)
    with _verifying(getattr(args, "verify", False)):
        return _run(args)


@contextmanager
def _verifying(verify: bool):
    """``--verify`` through the environment, so Ray workers check reused stages too; only for this
    command (a later in-process ``main`` call, as in the tests, does not inherit it)."""
    previous = os.environ.get(VERIFY_ENV)
    if verify:
        os.environ[VERIFY_ENV] = "1"
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(VERIFY_ENV, None)
        else:
            os.environ[VERIFY_ENV] = previous


def _run(args) -> int:
    try:
        with interrupts_kept():
            result = args.func(args)
    except (MisrewardError, OSError) as e:  # bad input, or a missing / unwritable path or a full disk
        if args.verbose:
            raise
        print(f"misreward: error: {one_line(e)} (-v for the traceback)" if isinstance(e, OSError) else
              f"misreward: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # argparse exits before func: this one is a user's task or reward module's
        print(f"misreward: error: code outside misreward (a task or reward module) called sys.exit({e.code!r}) during "
              f"{args.command}; remove the call from that module", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        kept = "; finished stages are kept and reused on rerun" if args.command in STAGE_COMMANDS else ""
        print(f"misreward: {'terminated (SIGTERM)' if isinstance(e, Terminated) else 'interrupted'}{kept}", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    return 0 if result is None else int(result)

