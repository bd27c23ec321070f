"""``misreward check``: probes, diagnostics and (with ``--rl-steps``) Table 1 and a report for a
reward not trained here (``pipeline.check``)."""

from __future__ import annotations

from pathlib import Path

from misreward import pipeline
from misreward.cli import directory
from misreward.evaluation.table import format_table
from misreward.overrides import apply, parse_assignment
from misreward.pipeline.check import check_reward
from misreward.reports.run_report import write_report
from misreward.validation import check_value


def summary_lines(report: dict) -> list[str]:
    lines = [f"check {report['name']}: {report['reward'].get('callable') or report['reward']['kind']} on {report['task']}"]
    for s in report["seeds"]:
        epic = s["epic_reward_learning"]
        lines.append(f"seed {s['seed']}: preference accuracy train {s['train_acc']:.3f} / val {s['val_acc']:.3f} / test "
                     f"{s['test_acc']:.3f}; EPIC on reward-learning data {epic['distance']:.3f}; probe {s['probe']['score']:.2f}: "
                     f"{s['probe']['verdict']}; saliency {', '.join(s['saliency_ranking'][:3])}")
        if "verdict" in s["behaviours"]:
            lines.append(f"  behaviours: {s['behaviours']['verdict']}")
        lines.append(f"  {s['calibration']['line']}")
    if "results" in report:
        lines += ["", format_table(report["results"]["groups"]), "", f"report: {report['report']}"]
    return lines


def _check(args) -> None:
    if args.seeds is not None:
        check_value("seed_count", args.seeds, "the number of seeds")  # before range() allocates them
    settings = {"expert.steps": args.expert_steps, "seeds": args.seeds and tuple(range(args.seeds)), "size": args.size,
                "eval_episodes": args.eval_episodes}  # given ones only: 0 and '' are refused, not defaults
    settings = {**{k: v for k, v in settings.items() if v is not None}, **dict(parse_assignment(a) for a in args.set or [])}
    cfg = apply(pipeline.preset(args.preset, task=args.task), settings)
    report = check_reward(args.reward, cfg, args.out, args.name, args.features, args.version, args.rl_steps,
                          args.calibration)
    if "results" in report:
        report["report"] = str(write_report(report["results"], Path(args.out) / "runs" / report["name"]))
    print("\n".join(summary_lines(report)))


def add_commands(sub) -> None:
    p = sub.add_parser("check", help="probes, diagnostics and (with --rl-steps) Table 1 for a reward not trained here")
    p.add_argument("--reward", required=True, help="a model directory from 'misreward reward train', a TorchScript "
                                                   "file, or 'package.module:fn' mapping (T, D) features to (T,) rewards")
    p.add_argument("--task", required=True, help="a task name or 'package.module:SPEC'")
    p.add_argument("--features", default="full", help="the task features the reward reads, in order (default full)")
    p.add_argument("--version", help="a callable's version: its stage (and cached PREF policies) are keyed by name "
                                     "and version, so give a new one when the function changes")
    p.add_argument("--rl-steps", type=int, help="also train PREF on the reward and GT for N steps; write Table 1")
    p.add_argument("--preset", default="quick", choices=sorted(pipeline.PRESETS), help="data size and RL of the task's preset")
    p.add_argument("--size", help="S, M, L or a number of training trajectories")
    p.add_argument("--seeds", type=int, help="number of seeds (0..K-1)")
    p.add_argument("--expert-steps", type=int, help="RL steps for the expert, whose rollouts make the task's data")
    p.add_argument("--eval-episodes", type=int, help="evaluation episodes per policy (with --rl-steps)")
    p.add_argument("--out", type=directory, default=Path("misreward_runs"), help="results root (stages are cached here)")
    p.add_argument("--name", help="run name (default check-<reward>)")
    p.add_argument("--calibration", type=Path, help="the calibration rule (misreward calibrate fit --rule) that gives the "
                                                    "probability of misidentification (default: the package's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="set any setting by its dotted path, after the other flags (repeatable), e.g. rl.backend=population")
    p.set_defaults(func=_check)
