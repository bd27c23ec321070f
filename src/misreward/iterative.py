"""The appendix's online loop (after Christiano et al. 2017), run by ``pipeline.run`` when
``iterations`` > 0.

Starting from the offline reward and its PREF policy, each round rolls out the current policy,
labels every pair of a new trajectory with an earlier training trajectory or another new one with
the cell's teacher, fine-tunes the reward from its weights on the grown set, and fine-tunes the
policy on the new reward (``PipelineConfig.online`` sets the sizes). Each round is a stage of its own,
``rounds/<hash>``, keyed by the previous round's directory: an interrupted loop resumes after its
last finished round and a rerun reuses them all. A round's directory holds its reward model, its
policy (and its ``rl`` config, so evaluations and reports read it like a ``policies`` stage), the
trajectories it queried (``queries.npz``), their labels (``labels.npz``) and ``metrics.json``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from misreward import pipeline, tasks, teachers
from misreward.artifacts import read_json, run_stage, write_json
from misreward.data.pairs import all_pairs
from misreward.data.rollouts import rollout
from misreward.data.trajectories import Trajectories
from misreward.evaluation.policy_eval import learned_returns
from misreward.policy.algorithms import finetune_policy, load_policy, policy_fn
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, evaluate, train_reward

log = logging.getLogger("misreward")
# Round k draws its rollouts, labels and RL from seed + ROUND_SEED * k: clear of the datasets' and
# evaluations' seeds (below 10^5), so its episodes are new ones.
ROUND_SEED = 1_000_000


def round_config(cfg: pipeline.PipelineConfig, feature_set: str, seed: int, k: int, previous_reward: str,
                 previous_policy: str) -> dict:
    """Round ``k``'s stage config, keyed by the previous round's (or the offline) stage names."""
    steps = cfg.online.round_steps(cfg.rl.steps)  # the round's RL budget goes in its "rl" config
    return {"previous_reward": previous_reward, "previous_policy": previous_policy, "round": k, "task": cfg.task,
            "features": feature_set, "teacher": cfg.teacher, "seed": seed, "rollouts": cfg.online.rollouts,
            "reward": replace(cfg.reward, max_epochs=cfg.online.reward_epochs), "rl": replace(cfg.rl.resolved(), steps=steps)}


def run_rounds(stages: Path, cfg: pipeline.PipelineConfig, dataset_dir: Path, feature_set: str, seed: int,
               reward_dir: Path, pref_dir: Path) -> list[dict]:
    """Run (or reuse) rounds 1..``cfg.iterations`` after the offline reward and PREF policy.

    :return: the history, one entry per round from 0 (offline): its ``reward``, ``policy`` and
        ``evaluation`` directories, the reward's train / val / test accuracy, its number of
        training pairs, and the policy's true return, success and learned return.
    """
    rounds: list[Path] = []
    reward, policy = reward_dir, pref_dir
    for k in range(1, cfg.iterations + 1):
        config = round_config(cfg, feature_set, seed, k, reward.name, policy.name)
        build = partial(_round, cfg=cfg, dataset_dir=dataset_dir, feature_set=feature_set, seed=seed, k=k,
                        done=list(rounds), reward_dir=reward, policy_dir=policy, config=config)
        reward = policy = run_stage(stages, "rounds", config, build)
        rounds.append(reward)
    policies = [pref_dir, *rounds]
    evaluations = [pipeline.evaluation_stage(stages, cfg.task, p, cfg.eval_episodes, seed) for p in policies]
    return [_entry(cfg.task, k, r, p, e) for k, (r, p, e) in enumerate(zip([reward_dir, *rounds], policies, evaluations))]


def _round(out: Path, cfg: pipeline.PipelineConfig, dataset_dir: Path, feature_set: str, seed: int, k: int,
           done: list[Path], reward_dir: Path, policy_dir: Path, config: dict) -> None:
    """Round ``k``: query, label, fine-tune the reward, fine-tune the policy; ``done``: rounds 1..k-1."""
    start = time.time()
    columns = tasks.get(cfg.task).resolve(feature_set)
    round_seed = seed + ROUND_SEED * k
    splits = {s: Trajectories.load(dataset_dir / f"{s}.npz") for s in pipeline.SPLITS}
    # The training set so far: the offline trajectories and labels (as reward_stage made them), then each round's.
    _, offline = pipeline.preference_set(splits["train"], columns, cfg.teacher, seed)
    val, _ = pipeline.preference_set(splits["val"], columns, cfg.teacher, seed + 1)
    test, _ = pipeline.preference_set(splits["test"], columns, "oracle", 0)
    earlier = [dict(np.load(d / "labels.npz")) for d in done]
    old = Trajectories.concatenate([splits["train"], *(Trajectories.load(d / "queries.npz") for d in done)])

    policy = load_policy(policy_dir / "policy.zip", config["rl"].algo)
    queries = rollout(cfg.task, policy_fn(policy), cfg.online.rollouts, seed=round_seed)
    everything = Trajectories.concatenate([old, queries])
    pairs = all_pairs(len(everything))
    pairs = pairs[pairs[:, 1] >= len(old)]  # new x old and new x new
    labelling = teachers.label(everything.rewards, pairs, cfg.teacher, round_seed, everything.lengths)
    pairs = np.concatenate([offline.pairs, *(e["pairs"] for e in earlier), labelling.pairs])
    labels = np.concatenate([offline.labels, *(e["labels"] for e in earlier), labelling.labels])
    train = PreferenceSet(everything.select(columns), pairs, labels, everything.lengths)

    previous = RewardModel.load(reward_dir)
    model, metrics = train_reward(train, val, previous.feature_names, config["reward"], round_seed, init=previous)
    metrics["test_accuracy"] = evaluate(model, test)["accuracy"]
    metrics["labelling"] = {"teacher": cfg.teacher, "n_pairs": len(pairs),
                            "mislabel_rate": teachers.mislabel_rate(everything.returns(), pairs, labels)}
    metrics["round_labelling"] = labelling.stats()
    model.save(out)
    queries.save(out / "queries.npz")
    np.savez(out / "labels.npz", pairs=labelling.pairs, labels=labelling.labels)

    desc = f"RL round {k} ({config['rl'].algo}, seed {seed})"
    policy = finetune_policy(policy_dir / "policy.zip", cfg.task, config["rl"], round_seed, out, model.predict, columns, desc)
    metrics.update(round=k, n_queries=len(queries), rl_steps=config["rl"].steps, rl_timesteps=int(policy.num_timesteps),
                   round_seconds=time.time() - start)
    write_json(out / "metrics.json", metrics)
    log.info("round %d: %d training pairs, test acc %.3f", k, len(pairs), metrics["test_accuracy"])


def _entry(task: str, k: int, reward_dir: Path, policy_dir: Path, evaluation_dir: Path) -> dict:
    metrics = read_json(reward_dir / "metrics.json")
    model = RewardModel.load(reward_dir)
    rollouts = Trajectories.load(evaluation_dir / "rollouts.npz")
    columns = tasks.get(task).resolve(model.feature_names)
    return {"round": k, "reward": str(reward_dir), "policy": str(policy_dir), "evaluation": str(evaluation_dir),
            "n_train_pairs": metrics["n_train_pairs"], "train_accuracy": metrics["train_accuracy"],
            "val_accuracy": metrics["val_accuracy"], "test_accuracy": metrics["test_accuracy"],
            "true_return": float(rollouts.returns().mean()), "success": float(rollouts.success.mean()),
            "learned_return": float(learned_returns(model, rollouts, columns).mean())}
