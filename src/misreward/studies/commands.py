"""``misreward demo`` and ``misreward run``: the Table-1 pipeline with presets and overrides;
``misreward study``: one of the paper's studies (or a JSON study file) as a sweep of cells."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from misreward import pipeline, recipes
from misreward.errors import MisrewardError
from misreward.evaluation.table import format_table
from misreward.policy.algorithms import RLConfig
from misreward.reports.run_report import load_diagnostics, summary_sentences, write_report
from misreward.reward.commands import parse_hidden


def config_from_args(args) -> pipeline.PipelineConfig:
    cfg = pipeline.preset(args.preset, task=args.task or None, reward_recipe=args.reward_recipe, rl_recipe=args.rl_recipe)
    if args.features:
        cfg = replace(cfg, feature_sets=tuple(s.strip() for s in args.features.split(",")))
    if args.size:
        cfg = replace(cfg, size=args.size)
    if args.seeds is not None:
        if args.seeds < 1:
            raise MisrewardError(f"--seeds must be >= 1; got {args.seeds}")
        cfg = replace(cfg, seeds=tuple(range(args.seeds)))
    if args.teacher:
        cfg = replace(cfg, teacher=args.teacher)
    if args.eval_episodes is not None:  # 0 is refused by check_run, not replaced by the default
        cfg = replace(cfg, eval_episodes=args.eval_episodes)
    if args.data_source:
        cfg = replace(cfg, data_source=args.data_source)
    if args.kl_penalty is not None:
        cfg = replace(cfg, kl_penalty=args.kl_penalty)
    for key, steps in (("rl", args.rl_steps), ("expert", args.expert_steps)):
        rl = getattr(cfg, key)
        if args.algo and args.algo != rl.algo:  # the preset's envs and kwargs belong to its algorithm
            rl = RLConfig(args.algo, rl.steps, chunk_steps=rl.chunk_steps)
        cfg = replace(cfg, **{key: replace(rl, steps=rl.steps if steps is None else steps)})
    reward = cfg.reward
    if args.hidden is not None:
        reward = replace(reward, hidden=parse_hidden(args.hidden))
    if args.lr is not None:
        reward = replace(reward, lr=args.lr)
    if args.weight_decay is not None:
        reward = replace(reward, weight_decay=args.weight_decay)
    if args.batch_pairs is not None:
        reward = replace(reward, batch_pairs=args.batch_pairs)
    if args.no_normalize:
        reward = replace(reward, normalize=False)
    return replace(cfg, reward=reward)


def run_and_report(cfg: pipeline.PipelineConfig, out: Path, name: str, workers: int = 1, diagnose: bool = False) -> dict:
    """The pipeline, its report (with ``diagnose``, the diagnostics in it) and the table and a few
    sentences of what it found on the terminal."""
    results = pipeline.run(cfg, out, name, workers=workers)
    run_dir = Path(out) / "runs" / name
    html = write_report(results, run_dir, diagnose=diagnose)
    found = load_diagnostics(run_dir, results)
    print(format_table(results["groups"]))
    print("\n" + "\n".join(summary_sentences(results, found[0] if found else None)))
    print(f"\nreport: {html}")
    return results


def print_plan(title: str, stages: Path, configs: list, workers: int) -> None:
    from misreward.studies.plan import plan_configs

    lines = plan_configs(stages, configs).lines(stages, workers)
    print("\n".join([title, *lines]))


def _run(args) -> None:
    cfg = config_from_args(args)
    if args.plan:
        pipeline.check_run(cfg)
        print_plan(f"run {args.name or args.preset}: {cfg.task}, features {','.join(cfg.feature_sets)}, "
                   f"seeds {','.join(map(str, cfg.seeds))}", Path(args.out) / "stages", [cfg], workers=1)
        return
    run_and_report(cfg, args.out, args.name or args.preset, workers=args.workers or os.cpu_count() or 1,
                   diagnose=args.command == "demo")


def add_run_options(p, preset: str) -> None:
    p.add_argument("--preset", default=preset, choices=pipeline.preset_names())
    p.add_argument("--paper", action="store_const", const="paper", dest="preset", help="shorthand for --preset paper")
    p.add_argument("--reward-recipe", choices=sorted(recipes.REWARD_RECIPES),
                   help="how the reward is trained: ours (minibatches, standardised inputs) or paper (one Adam step per pair, lr 0.01, raw inputs)")
    p.add_argument("--rl-recipe", choices=sorted(recipes.RL_RECIPES),
                   help="how PREF and GT train: ours, paper (RLlib 1.x SAC: [100, 100], lr 3e-3, a 4096 batch per env step) or paper-fast")
    p.add_argument("--out", type=Path, default=Path("misreward_runs"), help="results root (stages are cached here)")
    p.add_argument("--name", help="run name (default: the preset's)")
    p.add_argument("--task")
    p.add_argument("--features", help="comma-separated feature sets, e.g. full,causal")
    p.add_argument("--size", help="S, M, L or a number of training trajectories")
    p.add_argument("--seeds", type=int, help="number of seeds (0..K-1)")
    p.add_argument("--teacher")
    p.add_argument("--algo", choices=["ppo", "sac"], help="RL algorithm for the expert, PREF and GT")
    p.add_argument("--rl-steps", type=int, help="RL steps for PREF and GT")
    p.add_argument("--expert-steps", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--hidden")
    p.add_argument("--lr", type=float)
    p.add_argument("--weight-decay", type=float)
    p.add_argument("--batch-pairs", type=int, help="pairs per reward-learning step (1: the paper's per-pair SGD)")
    p.add_argument("--no-normalize", action="store_true", help="do not standardise the reward model's inputs")
    p.add_argument("--data-source", help="preference trajectories: noise (ε-greedy expert, default) or checkpoints "
                                         "(the expert's RL checkpoints, T-REX)")
    p.add_argument("--kl-penalty", type=float, metavar="LAMBDA",
                   help="train PREF on r̂ − λ·logit of a discriminator of RL vs reward-learning data (default 0)")
    p.add_argument("--plan", action="store_true", help="print the policies and env steps left to train (and the "
                                                       "core-hours at this cache's measured speed); train nothing")
    p.add_argument("--verify", action="store_true", help="check every reused stage's files against its SHA-256 manifest")
    p.add_argument("--workers", type=int, help="processes training GT and PREF policies at once (default: one per core)")
    p.set_defaults(func=_run)


def parse_factor(text: str) -> tuple[str, list]:
    """``size=S,M`` -> ("size", ["S", "M"]); integers stay integers (``distractors_kept=0,8``)."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip() or not values.strip():
        raise MisrewardError(f"--factor must look like NAME=V1,V2 (e.g. size=S,M); got {text!r}")
    parsed = [int(v) if v.strip().lstrip("-").isdigit() else v.strip() for v in values.split(",")]
    return name.strip(), parsed


def _study(args) -> int:
    from misreward.studies.definitions import STUDIES
    from misreward.studies.runner import run_study

    if args.name == "list":
        for name, study in STUDIES.items():
            print(f"{name:12s} {study.description}")
        return 0
    overrides = dict(parse_factor(f) for f in args.factor or [])
    if args.seeds is not None and args.seeds < 1:
        raise MisrewardError(f"--seeds must be >= 1; got {args.seeds}")
    settings = {key: {"steps": steps} for key, steps in (("rl", args.rl_steps), ("expert", args.expert_steps))
                if steps is not None}
    if args.plan:
        from misreward.studies import store
        from misreward.studies.definitions import build_cells, get_study

        study = get_study(args.name)
        cells = build_cells(study, args.preset, args.task, args.seeds, overrides=overrides, settings=settings)
        todo = [c.cfg for c in cells if not store.is_finished(args.out, study.name, c.key)]
        print_plan(f"study {study.name}: {len(cells)} cells, {len(cells) - len(todo)} finished before, {len(todo)} to run",
                   Path(args.out) / "stages", todo, workers=args.workers or os.cpu_count() or 1)
        return 0
    result = run_study(args.name, args.out, preset=args.preset, task=args.task, seeds=args.seeds, overrides=overrides,
                       workers=args.workers, address=args.address, cpus_per_cell=args.cpus_per_cell,
                       diagnostics=not args.no_diagnostics, settings=settings)
    print(f"{result.study}: {len(result.cells)} cells, {len(result.skipped)} finished before, "
          f"{len(result.finished)} run now, {len(result.failed)} failed; results in {Path(args.out) / 'results' / result.study}")
    for key, error in result.failed.items():
        print(f"  failed: {key}: {error}")
    return 0 if result.ok else 1


def add_study_command(sub) -> None:
    p = sub.add_parser("study", help="one of the paper's studies (table1, distractors, capacity, noise, partial, "
                                     "complex) or a JSON study file, as cells on Ray; 'list' lists them")
    p.add_argument("name", help="a study name, 'list', or a JSON study file")
    p.add_argument("--task", help="the task (default: the study's; table1: reacher, feeding and itch_scratching)")
    p.add_argument("--seeds", type=int, help="number of seeds (0..K-1; default: the preset's)")
    p.add_argument("--preset", default="quick", choices=pipeline.preset_names())
    p.add_argument("--out", type=Path, default=Path("misreward_runs"), help="results root (stages cached in OUT/stages, rows in OUT/results)")
    p.add_argument("--address", help="Ray cluster address to join (default: start a local one)")
    p.add_argument("--cpus-per-cell", type=float, default=1, help="CPUs Ray reserves per cell")
    p.add_argument("--workers", type=int, help="max cells in flight; 0 runs the cells in this process without Ray")
    p.add_argument("--factor", action="append", metavar="NAME=V1,V2",
                   help="replace a factor's values wherever the study crosses it (repeatable), e.g. size=S,M")
    p.add_argument("--no-diagnostics", action="store_true", help="skip EPIC / KL / saliency per cell")
    p.add_argument("--rl-steps", type=int, help="RL steps for PREF and GT in every cell (each task keeps its algorithm)")
    p.add_argument("--expert-steps", type=int, help="RL steps for the expert in every cell")
    p.add_argument("--plan", action="store_true", help="print the cells, policies and env steps left to train (and "
                                                       "the core-hours at this cache's measured speed); train nothing")
    p.add_argument("--verify", action="store_true", help="check every reused stage's files against its SHA-256 manifest")
    p.set_defaults(func=_study)


def add_commands(sub) -> None:
    add_run_options(sub.add_parser("demo", help="Reacher's misidentification at a small budget (~12 min on 2 cores): "
                                                "the distractor reward vs the causal one, diagnosed, with a report"), "demo")
    add_run_options(sub.add_parser("run", help="the Table-1 pipeline (PREF vs GT) for a task, with presets"), "paper")
    add_study_command(sub)
