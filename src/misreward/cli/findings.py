"""``misreward findings``: docs/studies' summary table and count, regenerated from docs/studies/data."""

from __future__ import annotations

import sys
from pathlib import Path


def _findings(args) -> int:
    from misreward.errors import check
    from misreward.reports import findings

    check(not args.export or args.study, "--export needs --study NAME (the study whose cells to export)")
    if args.export:
        print(f"exported: {findings.export_study(args.export, args.study, args.root / findings.DATA, args.name, args.fill_knn, args.merge)}")
    changed = findings.write(args.root, dry_run=args.check)
    if args.check and changed:  # a failed check, not bad input: exit 1 with the files to regenerate
        print(f"misreward findings: out of date: {', '.join(map(str, changed))} (run `misreward findings`)", file=sys.stderr)
        return 1
    print(("changed: " + ", ".join(map(str, changed))) if changed else "findings: up to date")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("findings", help="regenerate docs/studies' summary table and count from docs/studies/data "
                                        "(optionally after exporting a study store's cells there)")
    p.add_argument("--root", type=Path, default=Path("."), help="the repository root (default: .)")
    p.add_argument("--export", type=Path, metavar="RESULTS_ROOT", help="a results root whose --study store to export first")
    p.add_argument("--study", help="the study to export (with --export)")
    p.add_argument("--name", help="the export's file name under docs/studies/data (default: the study's name)")
    p.add_argument("--fill-knn", action="store_true", help="with --export: measure the kNN KL of cells diagnosed "
                                                            "before it existed, from their stored rollouts")
    p.add_argument("--merge", action="store_true", help="with --export: keep the file's rows of cells and seeds the "
                                                         "store lacks (seeds run on several machines)")
    p.add_argument("--check", action="store_true", help="change nothing; fail if a generated file is out of date")
    p.set_defaults(func=_findings)
