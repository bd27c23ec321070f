"""Bring your own data: train and score reward models on plain NumPy arrays, features (N, T, D)
and per-step true rewards (N, T) -- the layout of the paper's released ``demos.npy`` and
``demo_reward_per_timestep.npy``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from misreward import teachers
from misreward.artifacts import write_json
from misreward.data.pairs import all_pairs
from misreward.data.trajectories import validate_arrays
from misreward.errors import MisrewardError, check
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, evaluate, train_reward


def load_array(path: Path, what: str) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MisrewardError(f"{what} file {path} does not exist") from None
    except (ValueError, OSError) as e:
        raise MisrewardError(f"cannot read {what} file {path} as a .npy array ({e})") from None


def read_feature_names(path: Path | None, d: int) -> list[str]:
    if path is None:
        return [f"f{i}" for i in range(d)]
    names = [line.strip() for line in Path(path).read_text().splitlines() if line.strip()]
    check(len(names) == d, f"{path} names {len(names)} features but the data has {d} columns; give one name per line")
    return names


def train_on_arrays(features: np.ndarray, rewards: np.ndarray, out: Path, val_frac: float = 0.1, seed: int = 0,
                    config: RewardConfig = RewardConfig(), feature_names: list[str] | None = None,
                    teacher: str = "oracle") -> dict:
    """Hold out ``val_frac`` of the trajectories, train on all pairs of the rest, save to ``out``."""
    features, rewards = np.asarray(features, np.float32), np.asarray(rewards, np.float32)
    validate_arrays(features, rewards)
    check(0 < val_frac < 1, f"--val-frac must lie in (0, 1); got {val_frac}")
    n = len(features)
    n_val = max(2, int(round(val_frac * n)))
    check(n - n_val >= 2, f"{n} trajectories are too few to hold out {n_val} for validation and train on pairs of the rest; give at least {n_val + 2}")
    names = feature_names or [f"f{i}" for i in range(features.shape[2])]
    check(len(names) == features.shape[2], f"{len(names)} feature names for {features.shape[2]} columns")
    order = np.random.default_rng(seed).permutation(n)
    sets = {}
    for split, idx in (("train", order[n_val:]), ("val", order[:n_val])):
        labelling = teachers.label(rewards[idx], all_pairs(len(idx)), teacher, seed)
        sets[split] = PreferenceSet(features[idx], labelling.pairs, labelling.labels)
    model, metrics = train_reward(sets["train"], sets["val"], names, config, seed)
    out = Path(out)
    model.save(out)
    metrics.update(config=replace(config), seed=seed, val_frac=val_frac, teacher=teacher,
                   n_trajectories=n, val_trajectories=sorted(order[:n_val].tolist()))
    write_json(out / "metrics.json", metrics)
    return metrics


def eval_on_arrays(model_dir: Path, features: np.ndarray, rewards: np.ndarray) -> dict:
    """Oracle-label all pairs of a dataset and score the saved model's preference accuracy."""
    features, rewards = np.asarray(features, np.float32), np.asarray(rewards, np.float32)
    validate_arrays(features, rewards)
    model = RewardModel.load(model_dir)
    check(features.shape[2] == model.in_dim,
          f"the data has {features.shape[2]} feature columns but the model in {model_dir} expects {model.in_dim}")
    labelling = teachers.label(rewards, all_pairs(len(features)), "oracle")
    result = evaluate(model, PreferenceSet(features, labelling.pairs, labelling.labels))
    return {"accuracy": result["accuracy"], "loss": result["loss"], "n_pairs": result["n_pairs"]}
