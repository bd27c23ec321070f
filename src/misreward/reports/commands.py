"""``misreward report DIR``: static HTML pages (with PNG figures and rollout GIFs) for the studies
and runs under a results root, or for one run directory."""

from __future__ import annotations

from pathlib import Path


def _report(args) -> None:
    from misreward.reports.html import render

    index = render(args.dir, args.out, gifs=not args.no_gifs, diagnose=args.diagnose)
    print(f"report: {index}")


def add_commands(sub) -> None:
    p = sub.add_parser("report", help="HTML report (tables, figures, rollout GIFs) of the studies and runs under DIR")
    p.add_argument("dir", type=Path, help="a results root (e.g. misreward_runs) or one run directory (root/runs/<name>)")
    p.add_argument("--out", type=Path, help="report directory (default: DIR/report)")
    p.add_argument("--no-gifs", action="store_true", help="skip the offscreen rollout GIFs")
    p.add_argument("--diagnose", action="store_true", help="run the diagnostics for runs that have none yet")
    p.set_defaults(func=_report)
    add_findings_command(sub)


def _findings(args) -> None:
    from misreward.errors import check
    from misreward.reports import findings

    check(not args.export or args.study, "--export needs --study NAME (the study whose cells to export)")
    if args.export:
        print(f"exported: {findings.export_study(args.export, args.study, args.root / findings.DATA)}")
    changed = findings.write(args.root, dry_run=args.check)
    if args.check and changed:
        raise SystemExit(f"misreward findings: out of date: {', '.join(map(str, changed))} (run `misreward findings`)")
    print(("changed: " + ", ".join(map(str, changed))) if changed else "findings: up to date")


def add_findings_command(sub) -> None:
    p = sub.add_parser("findings", help="regenerate docs/studies' summary table and count from docs/studies/data "
                                        "(optionally after exporting a study store's cells there)")
    p.add_argument("--root", type=Path, default=Path("."), help="the repository root (default: .)")
    p.add_argument("--export", type=Path, metavar="RESULTS_ROOT", help="a results root whose --study store to export first")
    p.add_argument("--study", help="the study to export (with --export)")
    p.add_argument("--check", action="store_true", help="change nothing; fail if a generated file is out of date")
    p.set_defaults(func=_findings)
