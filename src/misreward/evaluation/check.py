"""``misreward check``: a reward the pipeline did not train (``reward.external``), checked on a task.

Before any RL: its preference accuracy on the task's train / val / test trajectories (oracle
labels), the pre-RL probe, EPIC to the true reward on the reward-learning data and its saliency
ranking, written to ``root/runs/<name>/check.json``. With ``rl_steps``: PREF trained on it and GT
beside it (the pipeline's cached stages), then the same Table 1, report and diagnostics as a run.
"""

from __future__ import annotations

import logging
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from misreward import pipeline, tasks
from misreward.artifacts import read_json, write_json
from misreward.data.pairs import all_pairs
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.behaviours import behaviour_probe
from misreward.diagnostics.epic import epic_distance, feature_reward, transitions
from misreward.diagnostics.probes import probe
from misreward.diagnostics.run import action_bounds, action_columns, diagnose_run
from misreward.diagnostics.saliency import SelectColumns, saliency_summary
from misreward.errors import MisrewardError, check
from misreward.evaluation.policy_eval import learned_returns
from misreward.evaluation.table import aggregate, format_table
from misreward.overrides import apply
from misreward.reports.run_report import write_report
from misreward.reward import external
from misreward.teachers import label
from misreward.threads import torch_threads
from misreward.validation import check_value

log = logging.getLogger("misreward")


def preference_accuracy(reward, trajectories: Trajectories, columns: np.ndarray) -> float:
    """Share of the strictly ordered pairs (oracle, by true return) that ``reward``'s returns order alike."""
    labelling = label(trajectories.rewards, all_pairs(len(trajectories)), "oracle", 0, trajectories.lengths)
    returns = learned_returns(reward, trajectories, columns)
    logits = returns[labelling.pairs[:, 1]] - returns[labelling.pairs[:, 0]]
    strict = labelling.labels != 0.5
    return float(((logits > 0) == (labelling.labels > 0.5))[strict].mean()) if strict.any() else float("nan")


def pre_rl(reward, spec, dataset_dir: Path, seed: int, epic_samples: int = 4096, bootstrap: int = 1000) -> dict:
    """What can be said of a reward on a task's data before any RL."""
    columns = spec.resolve(reward.feature_names)
    splits = {s: Trajectories.load(dataset_dir / f"{s}.npz") for s in pipeline.SPLITS}
    train = splits["train"]
    learned = SelectColumns(reward, columns, spec.dim)  # on the task's full features
    acts = action_columns(spec)
    with torch_threads(1):
        out = {f"{s}_acc": preference_accuracy(reward, t, columns) for s, t in splits.items()}
        out["probe"] = probe(learned, spec.true_reward, train.features, train.lengths, spec.columns,
                             bounds=action_bounds(spec, acts), seed=seed)
        out["epic_reward_learning"] = epic_distance(
            feature_reward(spec.true_reward, acts, spec.dim), feature_reward(learned, acts, spec.dim),
            *transitions(train.features, train.lengths, acts), n_samples=epic_samples, bootstrap=bootstrap, seed=seed).to_dict()
        out["saliency_ranking"] = saliency_summary(reward, train.features[:, :, columns], train.lengths, reward.feature_names)["ranking"]
    try:  # scripted behaviours against the dataset's best trajectories, where the task has them
        out["behaviours"] = behaviour_probe(spec, reward.predict, reward.feature_names, dataset=train, seed=seed)
    except MisrewardError as e:
        out["behaviours"] = {"error": str(e)}
    return out


def run_name(reward: str) -> str:
    """``check-<fn>`` for a callable, ``check-<file stem>`` for a file or model directory."""
    stem = reward.rpartition(":")[2] if ":" in reward and not Path(reward).exists() else Path(reward).stem
    return "check-" + (re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("_") or "reward")


def check_reward(reward: str, cfg: pipeline.PipelineConfig, root: Path | str = "misreward_runs", name: str | None = None,
                 features: str = "full", version: str | None = None, rl_steps: int | None = None) -> dict:
    """Check a user's reward (model directory, TorchScript file or ``"package.module:fn"``) on
    ``cfg.task``'s data for each of ``cfg.seeds``; with ``rl_steps``, train PREF on it and GT and
    write Table 1. Returns what ``check.json`` holds, with ``results`` (the run's) after RL."""
    root, stages = Path(root), Path(root) / "stages"
    check_value("name", name)
    name = name or run_name(reward)
    spec = tasks.get(cfg.task)
    check(rl_steps is None or rl_steps >= 1, f"--rl-steps must be >= 1; got {rl_steps}")
    if rl_steps:
        cfg = replace(cfg, rl=replace(cfg.rl, steps=rl_steps))
    pipeline.check_run(cfg)
    reward_dir = external.reward_stage(stages, cfg.task, reward, features, version)  # bad rewards fail before any RL
    model = external.load(reward_dir)
    columns = spec.resolve(model.feature_names)
    log.info("expert (%s, %d steps)", cfg.expert.algo, cfg.expert.steps)
    expert_dir = pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    report = {"name": name, "task": cfg.task, "reward": read_json(reward_dir / "config.json")["config"],
              "reward_stage": str(reward_dir), "seeds": []}
    rows = []
    for seed in cfg.seeds:
        dataset_dir = pipeline.dataset_stage(stages, cfg, expert_dir, seed)
        report["seeds"].append({"seed": seed, "dataset": str(dataset_dir), **pre_rl(model, spec, dataset_dir, seed)})
        if rl_steps:
            rows.append(_rl_row(stages, cfg, model, columns, reward_dir, dataset_dir, features, seed, report["seeds"][-1]))
    run_dir = root / "runs" / name
    write_json(run_dir / "check.json", report)
    if rows:
        expert_eval = read_json(pipeline.evaluation_stage(stages, cfg.task, expert_dir, cfg.eval_episodes, 0) / "summary.json")
        results = {"name": name, "config": cfg, "user_reward": report["reward"], "expert": {"stage": str(expert_dir), **expert_eval},
                   "datasets": {s["seed"]: read_json(Path(s["dataset"]) / "summary.json") for s in report["seeds"]}, "rows": rows, "groups": {features: aggregate(rows)}}
        write_json(run_dir / "results.json", results)
        report["diagnostics"] = diagnose_run(run_dir)  # first, so that the report shows them
        report["report"] = str(write_report(results, run_dir))
        report["results"] = results
    return report


def _rl_row(stages, cfg, model, columns, reward_dir, dataset_dir, features, seed, pre) -> dict:
    """A Table-1 row: PREF on the user's reward against GT, both evaluated as the pipeline does."""
    test = Trajectories.load(dataset_dir / "test.npz")
    random = test.source == 1.0
    gt_dir = pipeline.policy_stage(stages, cfg.task, cfg.rl, seed)
    pref_dir = pipeline.policy_stage(stages, cfg.task, cfg.rl, seed, reward_dir)
    evals = {who: pipeline.evaluation_stage(stages, cfg.task, d, cfg.eval_episodes, seed) for who, d in (("pref", pref_dir), ("gt", gt_dir))}
    pref, gt = (Trajectories.load(evals[who] / "rollouts.npz") for who in ("pref", "gt"))
    learned = {who: float(learned_returns(model, t, columns).mean()) for who, t in (("pref", pref), ("gt", gt))}
    return {"feature_set": features, "seed": seed, **{k: pre[k] for k in ("train_acc", "val_acc", "test_acc")},
            "learned_pref": learned["pref"], "learned_gt": learned["gt"],
            "objective_pref": learned["pref"], "objective_gt": learned["gt"],
            "true_pref": float(pref.returns().mean()), "true_gt": float(gt.returns().mean()),
            "success_pref": float(pref.success.mean()), "success_gt": float(gt.success.mean()),
            "random_return": float(test.returns()[random].mean() if random.any() else test.returns().min()),
            "mislabel_rate": 0.0,  # no teacher labelled anything: the reward came as it is
            "stages": {"dataset": str(dataset_dir), "reward": str(reward_dir), "pref": str(pref_dir), "gt": str(gt_dir),
                       "pref_eval": str(evals["pref"]), "gt_eval": str(evals["gt"])}}


# -- the command ------------------------------------------------------------------------------
def summary_lines(report: dict) -> list[str]:
    lines = [f"check {report['name']}: {report['reward'].get('callable') or report['reward']['kind']} on {report['task']}"]
    for s in report["seeds"]:
        epic = s["epic_reward_learning"]
        lines.append(f"seed {s['seed']}: preference accuracy train {s['train_acc']:.3f} / val {s['val_acc']:.3f} / test "
                     f"{s['test_acc']:.3f}; EPIC on reward-learning data {epic['distance']:.3f}; probe {s['probe']['score']:.2f}: "
                     f"{s['probe']['verdict']}; saliency {', '.join(s['saliency_ranking'][:3])}")
        if "verdict" in s["behaviours"]:
            lines.append(f"  behaviours: {s['behaviours']['verdict']}")
    if "results" in report:
        lines += ["", format_table(report["results"]["groups"]), "", f"report: {report['report']}"]
    return lines


def _check(args) -> None:
    if args.seeds is not None:
        check_value("seed_count", args.seeds, "the number of seeds")  # before range() allocates them
    settings = {"expert.steps": args.expert_steps, "seeds": args.seeds and tuple(range(args.seeds)), "size": args.size,
                "eval_episodes": args.eval_episodes}  # given ones only: 0 and '' are refused, not defaults
    cfg = apply(pipeline.preset(args.preset, task=args.task), {k: v for k, v in settings.items() if v is not None})
    report = check_reward(args.reward, cfg, args.out, args.name, args.features, args.version, args.rl_steps)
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
    p.add_argument("--out", type=Path, default=Path("misreward_runs"), help="results root (stages are cached here)")
    p.add_argument("--name", help="run name (default check-<reward>)")
    p.set_defaults(func=_check)
