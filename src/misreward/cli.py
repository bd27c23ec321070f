"""The ``misreward`` command line: each subcommand calls the same function as the Python API.

Subcommands live in the stage packages (``<stage>/commands.py``); each module offers
``add_commands(subparsers)`` and sets ``func`` on its parsers.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys

from misreward.errors import MisrewardError

COMMAND_MODULES = [
    "misreward.tasks.commands",
    "misreward.reward.commands",
    "misreward.studies.commands",
    "misreward.diagnostics.commands",
    "misreward.teachers.commands",
    "misreward.reports.commands",
]


def print_json(data) -> None:
    from misreward.artifacts import to_jsonable

    print(json.dumps(to_jsonable(data), indent=2))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="misreward", description="Reward misidentification in preference-based reward learning.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging and full tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    try:
        result = args.func(args)
    except MisrewardError as e:
        if args.verbose:
            raise
        print(f"misreward: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("misreward: interrupted; finished stages are kept and reused on rerun", file=sys.stderr)
        return 130
    return 0 if result is None else int(result)


if __name__ == "__main__":
    sys.exit(main())
