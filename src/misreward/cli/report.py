"""``misreward report DIR``: static HTML pages (with PNG figures and rollout GIFs) for the studies
and runs under a results root, or for one run directory."""

from __future__ import annotations

from pathlib import Path

from misreward.cli import directory


def _report(args) -> None:
    from misreward.reports.html import render

    index = render(args.dir, args.out, gifs=not args.no_gifs, diagnose=args.diagnose)
    print(f"report: {index}")


def add_commands(sub) -> None:
    p = sub.add_parser("report", help="HTML report (tables, figures, rollout GIFs) of the studies and runs under DIR")
    p.add_argument("dir", type=Path, help="a results root (e.g. misreward_runs) or one run directory (root/runs/<name>)")
    p.add_argument("--out", type=directory, help="report directory (default: DIR/report)")
    p.add_argument("--no-gifs", action="store_true", help="skip the offscreen rollout GIFs")
    p.add_argument("--diagnose", action="store_true", help="run the diagnostics for runs that have none yet")
    p.set_defaults(func=_report)
