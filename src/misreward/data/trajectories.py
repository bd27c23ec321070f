"""Trajectories: per-step feature vectors and true rewards of N episodes, padded to length T."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from misreward.artifacts import LOAD_ERRORS, StageLoadError, atomic_file, stage_file
from misreward.errors import MisrewardError, check


@dataclass
class Trajectories:
    """``features`` (N, T, D) and ``rewards`` (N, T); steps at or beyond ``lengths[i]`` are padding
    (zeros) and never count. ``source`` is each trajectory's ε (NaN when unknown)."""

    features: np.ndarray
    rewards: np.ndarray
    columns: list[str]
    tags: list[str] = field(default_factory=list)
    source: np.ndarray | None = None
    success: np.ndarray | None = None
    lengths: np.ndarray | None = None

    def __post_init__(self):
        self.features = np.asarray(self.features, dtype=np.float32)
        self.rewards = np.asarray(self.rewards, dtype=np.float32)
        validate_arrays(self.features, self.rewards, min_trajectories=1)
        n, t, d = self.features.shape
        check(len(self.columns) == d, f"{len(self.columns)} feature names for {d} feature columns; give one name per column")
        if not self.tags:
            self.tags = ["unknown"] * d
        self.source = np.full(n, np.nan) if self.source is None else np.asarray(self.source, dtype=np.float64)
        self.success = np.zeros(n, bool) if self.success is None else np.asarray(self.success, dtype=bool)
        self.lengths = np.full(n, t, np.int64) if self.lengths is None else np.asarray(self.lengths, dtype=np.int64)
        check(self.source.shape == (n,) and self.success.shape == (n,) and self.lengths.shape == (n,),
              "source, success and lengths must hold one value per trajectory")

    def __len__(self) -> int:
        return self.features.shape[0]

    @property
    def mask(self) -> np.ndarray:
        return np.arange(self.features.shape[1])[None, :] < self.lengths[:, None]

    def returns(self) -> np.ndarray:
        return (self.rewards * self.mask).sum(axis=1)

    def subset(self, index: np.ndarray) -> "Trajectories":
        index = np.asarray(index)
        return Trajectories(self.features[index], self.rewards[index], list(self.columns), list(self.tags),
                            self.source[index], self.success[index], self.lengths[index])

    def select(self, columns: np.ndarray) -> np.ndarray:
        """Features restricted to some column indices, (N, T, len(columns))."""
        return self.features[:, :, columns]

    def sweep(self, key: str) -> list[dict]:
        """Mean true return and success per ``source`` value (ε, or a checkpoint's training step),
        each row named ``key``: the data quality a dataset's summary shows."""
        returns = self.returns()
        return [{key: float(s), "n": int((self.source == s).sum()), "true_return": float(returns[self.source == s].mean()),
                 "success": float(self.success[self.source == s].mean())} for s in np.unique(self.source)]

    @staticmethod
    def concatenate(parts: list["Trajectories"]) -> "Trajectories":
        t = max(p.features.shape[1] for p in parts)
        pad = lambda a: np.pad(a, [(0, 0), (0, t - a.shape[1])] + [(0, 0)] * (a.ndim - 2))
        return Trajectories(np.concatenate([pad(p.features) for p in parts]),
                            np.concatenate([pad(p.rewards) for p in parts]),
                            list(parts[0].columns), list(parts[0].tags),
                            np.concatenate([p.source for p in parts]),
                            np.concatenate([p.success for p in parts]),
                            np.concatenate([p.lengths for p in parts]))

    def save(self, path: Path) -> None:
        with atomic_file(path, suffix=".tmp.npz") as tmp:  # np.savez appends .npz to other names
            np.savez_compressed(tmp, features=self.features, rewards=self.rewards, columns=np.array(self.columns),
                                tags=np.array(self.tags), source=self.source, success=self.success, lengths=self.lengths)

    @staticmethod
    def load(path: Path) -> "Trajectories":
        try:
            with stage_file(path, f"trajectories {Path(path).name}"), np.load(path, allow_pickle=False) as z:
                return Trajectories(z["features"], z["rewards"], [str(c) for c in z["columns"]],
                                    [str(c) for c in z["tags"]], z["source"], z["success"], z["lengths"])
        except StageLoadError:
            raise
        except LOAD_ERRORS as e:
            raise MisrewardError(f"cannot read trajectories from {path}: {type(e).__name__}: {e}") from None


def validate_arrays(features: np.ndarray, rewards: np.ndarray, min_trajectories: int = 2) -> None:
    """One-line errors for the usual mistakes with (N, T, D) features and (N, T) rewards."""
    check(features.ndim == 3, f"features must have shape (N, T, D) (trajectories, steps, features); got shape {features.shape}")
    check(rewards.ndim == 2, f"rewards must have shape (N, T) (trajectories, steps); got shape {rewards.shape}")
    check(features.shape[:2] == rewards.shape,
          f"features {features.shape} and rewards {rewards.shape} disagree on (N, T); they must describe the same steps")
    check(features.shape[0] >= min_trajectories and features.shape[1] >= 1 and features.shape[2] >= 1,
          f"need at least {min_trajectories} trajectories of at least 1 step and 1 feature; got shape {features.shape}")
    check(bool(np.isfinite(features).all()), f"features contain NaN or inf ({int((~np.isfinite(features)).sum())} values); clean or drop those trajectories")
    check(bool(np.isfinite(rewards).all()), f"rewards contain NaN or inf ({int((~np.isfinite(rewards)).sum())} values); clean or drop those trajectories")
