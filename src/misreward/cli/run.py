"""``misreward demo`` and ``misreward run``: the Table-1 pipeline with presets and overrides."""

from __future__ import annotations

import os
from pathlib import Path

from misreward import pipeline, recipes
from misreward.cli import directory
from misreward.cli.reward import add_reward_options, reward_settings
from misreward.evaluation.table import format_table
from misreward.overrides import apply, parse_assignment
from misreward.reports.run_report import load_diagnostics, summary_sentences, write_report
from misreward.validation import check_value


# convenience flag -> the dotted path it sets (``misreward.overrides``)
RUN_FLAGS = {"size": "size", "teacher": "teacher", "eval_episodes": "eval_episodes", "data_source": "data_source",
             "kl_penalty": "kl_penalty", "rl_steps": "rl.steps", "expert_steps": "expert.steps"}


def config_from_args(args) -> pipeline.PipelineConfig:
    """The preset, then the convenience flags, then ``--set KEY=VALUE`` (each a dotted path)."""
    check_value("name", args.name)
    cfg = pipeline.preset(args.preset, task=args.task, reward_recipe=args.reward_recipe, rl_recipe=args.rl_recipe,
                          algo=args.algo)
    settings = {path: getattr(args, flag) for flag, path in RUN_FLAGS.items() if getattr(args, flag) is not None}
    if args.features is not None:
        settings["feature_sets"] = args.features
    if args.seeds is not None:
        check_value("seed_count", args.seeds, "the number of seeds")  # before range() allocates them
        settings["seeds"] = tuple(range(args.seeds))
    settings.update({f"reward.{k}": v for k, v in reward_settings(args).items()})
    return apply(cfg, {**settings, **dict(parse_assignment(a) for a in args.set or [])})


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
    from misreward.pipeline.plan import plan_configs

    lines = plan_configs(stages, configs).lines(stages, workers)
    print("\n".join([title, *lines]))


def _run(args) -> None:
    cfg = config_from_args(args)
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers  # 0 is refused, not a default
    check_value("run.workers", workers)
    if args.plan:
        pipeline.check_run(cfg)
        print_plan(f"run {args.name or args.preset}: {cfg.task}, features {','.join(cfg.feature_sets)}, "
                   f"seeds {','.join(map(str, cfg.seeds))}", Path(args.out) / "stages", [cfg], workers=1)
        return
    run_and_report(cfg, args.out, args.name or args.preset, workers=workers, diagnose=args.command == "demo")


def add_run_options(p, preset: str) -> None:
    p.add_argument("--preset", default=preset, choices=pipeline.preset_names(),
                   help=f"the settings to start from (default {preset}); the flags below override them")
    p.add_argument("--paper", action="store_const", const="paper", dest="preset", help="shorthand for --preset paper")
    p.add_argument("--reward-recipe", choices=sorted(recipes.REWARD_RECIPES),
                   help="how the reward is trained: ours (minibatches, standardised inputs) or paper (one Adam step per pair, "
                        "raw inputs, the appendix's lr and weight decay per task)")
    p.add_argument("--rl-recipe", choices=sorted(recipes.RL_RECIPES),
                   help="how PREF and GT train: ours (SB3), paper (RLlib 1.x SAC: [100, 100], lr 3e-3, a 4096 batch per env step), "
                        "paper-fast, population (SAC [100, 100] lr 3e-3 and PPO as batched populations) or fast "
                        "(population where its fidelity check holds: SAC)")
    p.add_argument("--out", type=directory, default=Path("misreward_runs"), help="results root (stages are cached here)")
    p.add_argument("--name", help="run name (default: the preset's)")
    p.add_argument("--task", help="a task name (misreward tasks) or 'package.module:SPEC' (default reacher)")
    p.add_argument("--features", help="comma-separated feature sets, e.g. full,causal")
    p.add_argument("--size", help="S, M, L or a number of training trajectories")
    p.add_argument("--seeds", type=int, help="number of seeds (0..K-1)")
    p.add_argument("--teacher", help="teacher spec labelling the pairs, e.g. stochastic:beta=1 or myopic:gamma=0.99 "
                                     "(default oracle)")
    p.add_argument("--algo", choices=["ppo", "sac"], help="RL algorithm for the expert, PREF and GT")
    p.add_argument("--rl-steps", type=int, help="RL steps for PREF and GT")
    p.add_argument("--expert-steps", type=int, help="RL steps for the expert, whose rollouts make the preference data")
    p.add_argument("--eval-episodes", type=int, help="evaluation episodes per policy")
    add_reward_options(p, ("--hidden", "--lr", "--weight-decay", "--batch-pairs", "--no-normalize"))  # more: --set reward.NAME=V
    p.add_argument("--data-source", help="preference trajectories: noise (ε-greedy expert, default) or checkpoints "
                                         "(the expert's RL checkpoints, T-REX)")
    p.add_argument("--kl-penalty", type=float, metavar="LAMBDA",
                   help="train PREF on r̂ − λ·logit of a discriminator of RL vs reward-learning data (default 0)")
    add_set_option(p)
    p.add_argument("--plan", action="store_true", help="print the policies and env steps left to train (and the "
                                                       "core-hours at this cache's measured speed); train nothing")
    p.add_argument("--verify", action="store_true", help="check every reused stage's files against its SHA-256 manifest")
    p.add_argument("--workers", type=int, help="processes training GT and PREF policies at once (default: one per core)")
    p.set_defaults(func=_run)


def add_set_option(p) -> None:
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="set any setting by its dotted path, after the other flags (repeatable), e.g. rl.steps=120000, "
                        "reward.hidden=256,256,256, online.rollouts=5")


def add_commands(sub) -> None:
    add_run_options(sub.add_parser("demo", help="Reacher's misidentification at a small budget (~12 min on 2 cores): "
                                                "the distractor reward vs the causal one, diagnosed, with a report"), "demo")
    add_run_options(sub.add_parser("run", help="the Table-1 pipeline (PREF vs GT) for a task, with presets"), "paper")
