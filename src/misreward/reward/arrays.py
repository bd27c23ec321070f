"""Bring your own data: train and score reward models on plain NumPy arrays, features (N, T, D)
and per-step true rewards (N, T) -- the layout of the paper's released ``demos.npy`` and
``demo_reward_per_timestep.npy``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from misreward import teachers
from misreward.artifacts import atomic_dir, write_json
from misreward.data.pairs import all_pairs
from misreward.data.trajectories import validate_arrays
from misreward.errors import MisrewardError, check
from misreward.reward.model import META_FILE, RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, evaluate, train_reward
from misreward.validation import check_fields, check_value


def load_array(path: Path, what: str) -> np.ndarray:
    """A real numeric ``.npy`` array (pickled objects are never loaded); one line for anything else."""
    path = Path(path)
    check(not path.is_dir(), f"{what} file {path} is a directory; give a .npy file")
    try:
        array = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MisrewardError(f"{what} file {path} does not exist") from None
    except ValueError as e:  # NumPy says "allow_pickle" both for pickled objects and for text that is no .npy at all
        with open(path, "rb") as f:
            head = f.read(8)
        kind = ("it holds pickled Python objects, which are never loaded" if head[:1] == b"\x80" else
                "it holds an object array (dtype=object), which is never loaded because it unpickles Python objects; "
                "convert it with .astype(float)" if head[:6] == b"\x93NUMPY" else
                f"it is not in NumPy's .npy format (it starts with {head!r})" if "pickle" in str(e) else str(e))
        raise MisrewardError(f"cannot read {what} file {path} as a .npy array: {kind}; save it with numpy.save") from None
    except (OSError, EOFError) as e:
        raise MisrewardError(f"cannot read {what} file {path} as a .npy array ({e})") from None
    check(isinstance(array, np.ndarray), f"{what} file {path} is an .npz archive, not a .npy array; save one array with numpy.save")
    check(array.dtype.kind in "biuf", f"{what} file {path} holds {array.dtype} values; give real numbers "
          f"({'the imaginary part would be dropped' if array.dtype.kind == 'c' else 'convert them with astype(float)'})")
    return array


def read_feature_names(path: Path | None, d: int) -> list[str]:
    if path is None:
        return [f"f{i}" for i in range(d)]
    try:
        names = [line.strip() for line in Path(path).read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as e:
        raise MisrewardError(f"cannot read feature names from {path} ({type(e).__name__}); give a text file, one name per line") from None
    check(len(names) == d, f"{path} names {len(names)} features but the data has {d} columns; give one name per line")
    return names


SMALL_SPLIT = 20  # held-out trajectories below which early stopping on them is noise (docs/reward-learning.md)


def held_out_count(n: int, val_frac: float) -> int:
    """How many of ``n`` trajectories ``train_on_arrays`` holds out for validation."""
    return max(2, int(round(val_frac * n)))


def small_data_selection(config: RewardConfig, n: int, val_frac: float, folds: int = 5) -> RewardConfig:
    """``config`` choosing its epochs by ``folds``-fold cross-validation on held-out accuracy when
    holding out ``val_frac`` of ``n`` trajectories leaves fewer than ``SMALL_SPLIT`` to validate on
    (Reacher S, 4 held out: test accuracy 0.866 ± 0.008 by early stopping, 0.889 ± 0.003 so);
    otherwise ``config`` unchanged. Each fold holds out at least 2 trajectories."""
    n_val = held_out_count(n, val_frac)
    folds = min(folds, (n - n_val) // 2)
    if n_val >= SMALL_SPLIT or folds < 2 or config.folds:
        return config
    return replace(config, folds=folds, cv_metric="accuracy")


def train_on_arrays(features: np.ndarray, rewards: np.ndarray, out: Path, val_frac: float = 0.1, seed: int = 0,
                    config: RewardConfig = RewardConfig(), feature_names: list[str] | None = None,
                    teacher: str = "oracle") -> dict:
    """Hold out ``val_frac`` of the trajectories, train on all pairs of the rest, and write the
    model and its metrics to ``out`` whole (a previous model there is replaced only once the new
    one is complete; a directory holding anything else is refused)."""
    features, rewards = np.asarray(features, np.float32), np.asarray(rewards, np.float32)
    validate_arrays(features, rewards)
    check_value("val_frac", val_frac)
    check_value("seed", seed)
    check_fields(config, "reward")
    teachers.parse(teacher)
    n = len(features)
    n_val = held_out_count(n, val_frac)
    check(n >= 4, f"{n} trajectories are too few to hold out 2 for validation and train on pairs of the rest (2 or more); give at least 4")
    check(n - n_val >= 2, f"--val-frac {val_frac} holds out {n_val} of {n} trajectories, leaving {n - n_val} to train on "
          f"(at least 2 needed); give --val-frac {(n - 2) / n:.2f} or less")
    names = feature_names or [f"f{i}" for i in range(features.shape[2])]
    check(len(names) == features.shape[2], f"{len(names)} feature names for {features.shape[2]} columns")
    order = np.random.default_rng(seed).permutation(n)
    sets = {}
    for split, idx in (("train", order[n_val:]), ("val", order[:n_val])):
        labelling = teachers.label(rewards[idx], all_pairs(len(idx)), teacher, seed)
        sets[split] = PreferenceSet(features[idx], labelling.pairs, labelling.labels)
        check(bool((sets[split].labels != 0.5).any()), f"no {split} pair has a strict preference (every return ties, or "
              f"the teacher made them all equal), so accuracy is undefined; give trajectories whose returns differ")
    with atomic_dir(out, META_FILE, "a reward model") as tmp:
        model, metrics = train_reward(sets["train"], sets["val"], names, config, seed)
        model.save(tmp)
        metrics.update(config=replace(config), seed=seed, val_frac=val_frac, teacher=teacher,
                       n_trajectories=n, val_trajectories=sorted(order[:n_val].tolist()))
        write_json(tmp / "metrics.json", metrics)
    return metrics


def eval_on_arrays(model_dir: Path, features: np.ndarray, rewards: np.ndarray) -> dict:
    """Oracle-label all pairs of a dataset and score the saved model's preference accuracy."""
    features, rewards = np.asarray(features, np.float32), np.asarray(rewards, np.float32)
    validate_arrays(features, rewards)
    model = RewardModel.load(model_dir)
    check(features.shape[2] == model.in_dim,
          f"the data has {features.shape[2]} feature columns but the model in {model_dir} expects {model.in_dim}")
    labelling = teachers.label(rewards, all_pairs(len(features)), "oracle")
    check(bool((labelling.labels != 0.5).any()), "no pair has a strict preference (every return ties), so accuracy is "
                                                 "undefined; give trajectories whose returns differ")
    result = evaluate(model, PreferenceSet(features, labelling.pairs, labelling.labels))
    return {"accuracy": result["accuracy"], "loss": result["loss"], "n_pairs": result["n_pairs"]}
