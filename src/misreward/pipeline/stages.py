"""The stage builders: each takes the directories of the stages it builds on, names its own
directory by its config (``pipeline.config``) and builds it once (``artifacts.run_stage``). Which
stage builds on which is written in ``pipeline.graph``, not here.

The appendix's variants are arguments: ``dataset_stage`` with a checkpoints policy stage takes the
train / val trajectories from the expert's RL checkpoints, ``policy_stage`` with ``kl_penalty`` and a
discriminator stage trains PREF on r̂ − λ·logit_D. The mitigations study's remedies: ``ensemble_stage``
(reward stages of several seeds or bootstrap resamples, aligned), ``drop_stage`` (a reward
retrained without its most salient features) and ``policy_stage`` with ``orpo`` (its discriminator
trained during RL).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from misreward import tasks, teachers
from misreward.artifacts import pieces_dir, read_json, run_stage, stage_dir, write_json
from misreward.data import dataset_file
from misreward.data.checkpoints import checkpoint_rollouts
from misreward.data.pairs import all_pairs
from misreward.data.rollouts import noise_injection
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.kl import fit_discriminator
from misreward.diagnostics.saliency import saliency_summary
from misreward.errors import check
from misreward.evaluation.policy_eval import evaluate_policy, summarize
from misreward.pipeline.config import (DISCRIMINATOR_TRAJECTORIES, SPLITS, PipelineConfig, dataset_config,
                                       discriminator_config, drop_config, ensemble_config, evaluation_config,
                                       reward_config)
from misreward.policy import backends
from misreward.policy.config import POLICY_FILE, PolicyJob, RLConfig
from misreward.reward.orpo import OrpoConfig
from misreward.reward.ensemble import EnsembleReward
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, evaluate, train_reward

PREFERENCES = "preferences.npz"  # a reward stage's labelled training pairs (``data.dataset_file``)


def policy_stage(root: Path, task: str, rl: RLConfig, seed: int, reward_dir: Path | None = None,
                 checkpoints: int = 0, kl_penalty: float = 0.0, discriminator_dir: Path | None = None,
                 ensemble_dir: Path | None = None, beta: float = 0.0, orpo: OrpoConfig | None = None,
                 dataset_dir: Path | None = None) -> Path:
    """A policy trained on the true reward (``reward_dir`` None: GT / expert) or a learned one (PREF),
    by ``rl.backend`` (``policy.backends``; a run trains population-backend ones in groups first).

    ``checkpoints``: also save that many snapshots over training (see ``train_policy``).
    ``kl_penalty`` λ > 0 with ``discriminator_dir``: PREF on r̂ − λ·logit_D (``PenalizedReward``).
    ``ensemble_dir``: PREF on that ensemble's mean − ``beta``·std (``EnsembleReward``).
    ``orpo`` with ``dataset_dir``: PREF on r̂ − λ·logit_D, D trained during RL on the policy's steps
    against the dataset's reward-learning ones (``reward.orpo``); the stage keeps D as RL left it.
    Each adds keys to the stage's config only when used, so default stages keep their hashes.
    ``rl.chunk_steps`` trains in pieces kept beside the stage until it is done (``.HASH.pieces``):
    a rerun after an interruption goes on from the last finished piece.
    """
    check(kl_penalty == 0 or (reward_dir is not None and discriminator_dir is not None),
          "a KL-penalised policy needs a learned reward and a discriminator stage")
    check(orpo is None or (reward_dir is not None and dataset_dir is not None),
          "an ORPO policy needs a learned reward and the dataset stage of its reward-learning data")
    return backends.train([PolicyJob(root, task, rl, seed, reward_dir, kl_penalty, discriminator_dir, ensemble_dir, beta,
                                     checkpoints, orpo, dataset_dir)])[0]


def stage_policy(policy_dir: Path, file: str = POLICY_FILE, deterministic: bool = True):
    """Action function of a policy stage's final policy (or one of its checkpoints): its mean
    action, or with ``deterministic=False`` actions sampled from it."""
    return backends.load(policy_dir, file, deterministic)


def evaluation_stage(root: Path, task: str, policy_dir: Path, n_episodes: int, seed: int,
                     stochastic: bool = False) -> Path:
    """Rollouts of a policy stage on fresh episodes (the same start states for every policy of a
    seed), with its mean actions or, ``stochastic``, actions sampled from it (torch seeded)."""
    config = evaluation_config(policy_dir.name, n_episodes, seed, stochastic)

    def build(out: Path) -> None:
        torch.manual_seed(10_000 + seed)
        policy = stage_policy(policy_dir, deterministic=not stochastic)
        trajectories = evaluate_policy(task, policy, n_episodes, seed=10_000 + seed)
        trajectories.save(out / "rollouts.npz")
        write_json(out / "summary.json", summarize(trajectories))

    return run_stage(root, "evaluations", config, build)


def dataset_stage(root: Path, cfg: PipelineConfig, expert_dir: Path, seed: int, checkpoints_dir: Path | None = None) -> Path:
    """Disjoint train / val / test sets, of ε-greedy expert rollouts (equal numbers per ε) or, for
    ``cfg.data_source == "checkpoints"``, train / val of the RL checkpoints of ``checkpoints_dir``
    (the expert's training again, saving them; equal numbers per checkpoint; ``source`` is the
    checkpoint's step). The test set is noise-injected for every source, identical to the noise
    dataset's, so test accuracy and the random-policy (ε = 1) baseline compare across sources. The
    summary's sweep gives return and success per source."""
    check((cfg.data_source == "checkpoints") == (checkpoints_dir is not None),
          f"a {cfg.data_source} dataset {'needs a' if checkpoints_dir is None else 'takes no'} checkpoints policy stage")
    ckpt_dir = checkpoints_dir
    config = dataset_config(cfg, expert_dir.name, seed, ckpt_dir.name if ckpt_dir else None)
    counts = config["counts"]

    def build(out: Path) -> None:
        expert = stage_policy(expert_dir)
        sample = lambda n, s: noise_injection(cfg.task, expert, n, cfg.epsilons, seed=s)  # noqa: E731
        sweep_key = ("epsilon_sweep", "epsilon")
        if ckpt_dir is not None:
            snapshots = [(c["step"], stage_policy(ckpt_dir, c["file"])) for c in read_json(ckpt_dir / "metrics.json")["checkpoints"]]
            train_sample = lambda n, s: checkpoint_rollouts(cfg.task, snapshots, n, seed=s)  # noqa: E731
            sweep_key = ("checkpoint_sweep", "step")
        summary = {"counts": counts}
        for k, split in enumerate(SPLITS):
            make = train_sample if ckpt_dir is not None and split != "test" else sample
            trajectories = make(counts[split], 3 * seed + k + 1)
            trajectories.save(out / f"{split}.npz")
            if split == "train":
                summary[sweep_key[0]] = trajectories.sweep(sweep_key[1])
        write_json(out / "summary.json", summary)

    return run_stage(root, "datasets", config, build)


def discriminator_stage(root: Path, dataset_dir: Path, rollouts_dir: Path, seed: int) -> Path:
    """The KL penalty's discriminator, trained once offline on all feature columns: the reward's
    training trajectories (p, label 0) vs rollouts of the unpenalised PREF policy (q, label 1), up
    to ``DISCRIMINATOR_TRAJECTORIES`` each. Saves ``discriminator.pt`` and its held-out KL metrics."""
    config = discriminator_config(dataset_dir.name, rollouts_dir.name, seed)

    def build(out: Path) -> None:
        rng = np.random.default_rng(seed)
        p, q = (t.subset(np.sort(rng.choice(len(t), min(len(t), DISCRIMINATOR_TRAJECTORIES), replace=False)))
                for t in (Trajectories.load(dataset_dir / "train.npz"), Trajectories.load(rollouts_dir / "rollouts.npz")))
        disc, kl = fit_discriminator(p.features, q.features, p.lengths, q.lengths, seed=seed)
        disc.save(out)
        write_json(out / "metrics.json", kl.to_dict())

    return run_stage(root, "discriminators", config, build)


def preference_set(trajectories: Trajectories, columns: np.ndarray, teacher: str, seed: int):
    labelling = teachers.label(trajectories.rewards, all_pairs(len(trajectories)), teacher, seed, trajectories.lengths)
    data = PreferenceSet(trajectories.select(columns), labelling.pairs, labelling.labels, trajectories.lengths)
    return data, labelling


def member_seed(seed: int, member: int) -> int:
    """The training seed of an ensemble's member ``member``: the stage's own seed for member 0."""
    return seed if not member else int(np.random.SeedSequence([seed, member]).generate_state(1)[0])


def reward_stage(root: Path, cfg: PipelineConfig, dataset_dir: Path, feature_set: str, seed: int, member: int = 0,
                 bootstrap: bool = False) -> Path:
    """Train and val pairs labelled by the configured teacher; test pairs by the oracle. The stage
    keeps its labelled training pairs (``PREFERENCES``), which the online rounds extend.

    An ensemble's member ``member`` > 0 trains on the same labels with its own seed (``member_seed``);
    ``bootstrap``: on as many training pairs drawn from them with replacement (that seed's draw)."""
    config = reward_config(cfg, dataset_dir.name, feature_set, seed, member, bootstrap)
    columns, names = tasks.get(cfg.task).resolve(feature_set), config["features"]
    train_seed = member_seed(seed, member)

    def build(out: Path, resume: Path) -> None:
        splits = {s: Trajectories.load(dataset_dir / f"{s}.npz") for s in SPLITS}
        train, labelling = preference_set(splits["train"], columns, cfg.teacher, seed)
        if bootstrap:
            draw = np.random.default_rng(train_seed).integers(0, len(train.pairs), len(train.pairs))
            train = PreferenceSet(train.features, train.pairs[draw], train.labels[draw], train.lengths)
        val, _ = preference_set(splits["val"], columns, cfg.teacher, seed + 1)
        test, _ = preference_set(splits["test"], columns, "oracle", 0)
        model, metrics = train_reward(train, val, names, cfg.reward, train_seed, resume=resume)
        metrics["test_accuracy"] = evaluate(model, test)["accuracy"]
        metrics["labelling"] = labelling.stats()
        model.save(out)
        if not (member or bootstrap):  # the cell's own reward; the online rounds extend its pairs
            dataset_file.save(training_preferences(splits["train"], labelling), out / PREFERENCES)
        write_json(out / "metrics.json", metrics)

    return resumable_reward(root, config, build)


def resumable_reward(root: Path, config: dict, build) -> Path:
    """``run_stage`` for a reward stage whose ``build(out, resume)`` trains with ``resume``
    (``train_reward``), a folder beside the stage (``.HASH.pieces``) that keeps the training state:
    a rerun after an interruption goes on from it. It stays once the stage is done, its final
    state a stage bundle can carry instead of the stage (``stage_bundles``), to rebuild it from."""
    return run_stage(root, "rewards", config, lambda out: build(out, pieces_dir(stage_dir(root, "rewards", config))))


def ensemble_stage(root: Path, task: str, dataset_dir: Path, member_dirs: list[Path]) -> Path:
    """The members' models and their alignment over every step of the reward-learning (train)
    trajectories (``EnsembleReward``); the policy's β is not part of it, so every β shares it."""
    config = ensemble_config(dataset_dir.name, [d.name for d in member_dirs])

    def build(out: Path) -> None:
        members = [RewardModel.load(d) for d in member_dirs]
        train = Trajectories.load(dataset_dir / "train.npz")
        steps = train.features[train.mask][:, tasks.get(task).resolve(members[0].feature_names)]
        mean, std = EnsembleReward.fit_alignment(members, steps)
        EnsembleReward.save_stage(out, member_dirs, mean, std)
        write_json(out / "metrics.json", {"members": [read_json(d / "metrics.json")["test_accuracy"] for d in member_dirs],
                                          "mean": mean, "std": std})

    return run_stage(root, "ensembles", config, build)


def drop_selection(model: RewardModel, steps: np.ndarray, k: int) -> tuple[list[str], dict]:
    """The ``k`` features of ``model`` that its gradient saliency ranks first along ``steps`` (n, D
    of its columns): by importance, mean |∂r/∂x| × std(x) (``saliency_summary``), tags unseen."""
    summary = saliency_summary(model.predict, steps[None], feature_names=model.feature_names)
    return summary["ranking"][:k], dict(zip(summary["features"], map(float, summary["importance"])))


def drop_stage(root: Path, cfg: PipelineConfig, dataset_dir: Path, reward_dir: Path, seed: int) -> Path:
    """The reward of ``reward_dir`` retrained, with its teacher's labels and seed, without the
    ``cfg.drop`` features its saliency along the reward-learning trajectories ranks first (``drop_selection``)."""
    config = drop_config(cfg, dataset_dir.name, reward_dir.name, seed)

    def build(out: Path, resume: Path) -> None:
        spec, original = tasks.get(cfg.task), RewardModel.load(reward_dir)
        splits = {s: Trajectories.load(dataset_dir / f"{s}.npz") for s in SPLITS}
        steps = splits["train"].features[splits["train"].mask][:, spec.resolve(original.feature_names)]
        dropped, importance = drop_selection(original, steps, cfg.drop)
        names = [n for n in original.feature_names if n not in dropped]
        columns = spec.resolve(names)
        train, labelling = preference_set(splits["train"], columns, cfg.teacher, seed)
        val, _ = preference_set(splits["val"], columns, cfg.teacher, seed + 1)
        test, _ = preference_set(splits["test"], columns, "oracle", 0)
        model, metrics = train_reward(train, val, names, cfg.reward, seed, resume=resume)
        metrics.update(test_accuracy=evaluate(model, test)["accuracy"], labelling=labelling.stats(), dropped=dropped,
                       saliency_importance=importance)
        model.save(out)
        write_json(out / "metrics.json", metrics)

    return resumable_reward(root, config, build)


def training_preferences(trajectories: Trajectories, labelling) -> dataset_file.PreferenceDataset:
    """The labelled training pairs of ``trajectories`` (every feature column) as a preference dataset."""
    return dataset_file.PreferenceDataset(trajectories, labelling.pairs, labelling.labels,
                                          np.full(len(trajectories), "train"), labelling.teacher, labelling.seed,
                                          labelling.n_skipped)


def offline_preferences(reward_dir: Path, dataset_dir: Path, cfg: PipelineConfig, seed: int) -> dataset_file.PreferenceDataset:
    """A reward stage's labelled training pairs: its file, or, for a stage built before it kept
    one, the same labels again (the teacher is seeded, so they are the ones it trained on)."""
    if (reward_dir / PREFERENCES).exists():
        return dataset_file.load(reward_dir / PREFERENCES)
    train = Trajectories.load(dataset_dir / "train.npz")
    labelling = teachers.label(train.rewards, all_pairs(len(train)), cfg.teacher, seed, train.lengths)
    return training_preferences(train, labelling)
