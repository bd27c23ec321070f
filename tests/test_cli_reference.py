"""The committed CLI reference is what the parsers generate, and every argument says what it does."""

from pathlib import Path

from misreward.cli import build_parser
from misreward.cli_reference import PAGE, missing_help, render

ROOT = Path(__file__).resolve().parents[1]


def test_every_command_and_flag_has_help():
    assert missing_help(build_parser()) == []


def test_missing_help_is_found():
    parser = build_parser()
    train = parser._subparsers._group_actions[0].choices["reward"]._subparsers._group_actions[0].choices["train"]
    train.add_argument("--undocumented", type=int)
    assert missing_help(parser) == ["misreward reward train --undocumented"]


def test_committed_page_is_current():
    page = render()
    assert "| `--val-frac` | VAL_FRAC | `0.1` |" in page  # a flag, its value and its default, read from the parser
    assert (ROOT / PAGE).read_text() == page, "docs/guide/cli.md is stale: run `python -m misreward.cli_reference`"
