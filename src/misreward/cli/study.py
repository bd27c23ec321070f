"""``misreward study``: one of the paper's studies (or a JSON study file) as a sweep of cells."""

from __future__ import annotations

import os
from pathlib import Path

from misreward import pipeline
from misreward.cli import directory
from misreward.cli.run import add_set_option, print_plan
from misreward.errors import MisrewardError, check
from misreward.overrides import parse_assignment
from misreward.validation import check_value


def parse_factor(text: str) -> tuple[str, list]:
    """``size=S,M`` -> ("size", ["S", "M"]); integers stay integers (``distractors_kept=0,8``)."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip() or not values.strip():
        raise MisrewardError(f"--factor must look like NAME=V1,V2 (e.g. size=S,M); got {text!r}")
    parsed = [int(v) if v.strip().lstrip("-").isdigit() else v.strip() for v in values.split(",")]
    return name.strip(), parsed


def _study(args) -> int:
    from misreward.studies.definitions import STUDIES, get_study, select_blocks
    from misreward.studies.runner import run_study

    if args.name == "list":
        for name, study in STUDIES.items():
            labels = [b.label for b in study.blocks if b.label]
            print(f"{name:12s} {study.description}" + (f" Blocks (--block): {', '.join(labels)}." if labels else ""))
        return 0
    overrides = dict(parse_factor(f) for f in args.factor or [])
    if args.seeds is not None:
        check_value("seed_count", args.seeds, "the number of seeds")
    settings = {path: steps for path, steps in (("rl.steps", args.rl_steps), ("expert.steps", args.expert_steps))
                if steps is not None}
    settings.update(parse_assignment(a) for a in args.set or [])
    check(not (args.plan and args.screen), "--plan prices the RL of a study, and --screen trains none beyond the expert: "
                                           "drop one of them")
    study = get_study(args.name)
    study = select_blocks(study, args.block) if args.block else study
    if args.plan:
        from misreward.studies import store
        from misreward.studies.definitions import build_cells

        cells = build_cells(study, args.preset, args.task, args.seeds, overrides=overrides, settings=settings)
        todo = [c.cfg for c in cells if not store.is_finished(args.out, study.name, c.key)]
        print_plan(f"study {study.name}: {len(cells)} cells, {len(cells) - len(todo)} finished before, {len(todo)} to run",
                   Path(args.out) / "stages", todo, workers=args.workers or os.cpu_count() or 1)
        return 0
    result = run_study(study, args.out, preset=args.preset, task=args.task, seeds=args.seeds, overrides=overrides,
                       workers=args.workers, address=args.address, cpus_per_cell=args.cpus_per_cell,
                       diagnostics=not args.no_diagnostics, settings=settings, screen=args.screen)
    if args.screen:
        print((Path(args.out) / "results" / result.study / "screen.md").read_text())  # the table run_study wrote
        print(f"{result.study}: {len(result.screens)} of {len(result.cells)} cells screened, {len(result.failed)} failed; "
              f"screens in {Path(args.out) / 'results' / result.study / 'screen'}")
        for key, error in result.failed.items():
            print(f"  failed: {key}: {error}")
        return 0 if result.ok else 1
    print(f"{result.study}: {len(result.cells)} cells, {len(result.skipped)} finished before, "
          f"{len(result.finished)} run now, {len(result.failed)} failed; results in {Path(args.out) / 'results' / result.study}")
    for key, error in result.failed.items():
        print(f"  failed: {key}: {error}")
    return 0 if result.ok else 1


def add_commands(sub) -> None:
    p = sub.add_parser("study", help="one of the paper's studies (table1, distractors, capacity, noise, partial, "
                                     "complex) or a JSON study file, as cells on Ray; 'list' lists them")
    p.add_argument("name", help="a study name, 'list', or a JSON study file")
    p.add_argument("--task", help="the task (default: the study's; table1: reacher, feeding and itch_scratching)")
    p.add_argument("--seeds", type=int, help="number of seeds (0..K-1; default: the preset's)")
    p.add_argument("--preset", choices=pipeline.preset_names(),
                   help="the settings every cell starts from before the study's factors (default: the study's own "
                        "preset, else quick)")
    p.add_argument("--out", type=directory, default=Path("misreward_runs"), help="results root (stages cached in OUT/stages, rows in OUT/results)")
    p.add_argument("--address", help="Ray cluster address to join (default: start a local one)")
    p.add_argument("--cpus-per-cell", type=float, default=1, help="CPUs Ray reserves per cell")
    p.add_argument("--workers", type=int, help="max cells in flight; 0 runs the cells in this process without Ray")
    p.add_argument("--block", action="append", metavar="LABEL",
                   help="run only the study's blocks of this label (repeatable), e.g. complex --block features")
    p.add_argument("--factor", action="append", metavar="NAME=V1,V2",
                   help="replace a factor's values wherever the study crosses it (repeatable), e.g. size=S,M")
    p.add_argument("--no-diagnostics", action="store_true", help="skip EPIC / KL / saliency per cell")
    p.add_argument("--rl-steps", type=int, help="RL steps for PREF and GT in every cell (each task keeps its algorithm)")
    p.add_argument("--expert-steps", type=int, help="RL steps for the expert in every cell")
    add_set_option(p)
    p.add_argument("--plan", action="store_true", help="print the cells, policies and env steps left to train (and "
                                                       "the core-hours at this cache's measured speed); train nothing")
    p.add_argument("--screen", action="store_true", help="train only each cell's reward (and the expert) and screen it "
                                                         "before RL: accuracy, EPIC on the reward-learning data, probes")
    p.add_argument("--verify", action="store_true", help="check every reused stage's files against its SHA-256 manifest")
    p.set_defaults(func=_study)
