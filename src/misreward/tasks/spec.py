"""Task specifications: named, causal/distractor-tagged feature vectors, true reward, success.

A task's environment emits, in ``info["features"]`` at every step, the full feature vector of the
state the action was taken in and the action itself; ``true_reward(features)`` recomputes the
environment's reward from those features, which the task's ``reward`` reads by name
(``view.torque``) so that adding a feature cannot shift a reward's columns. Feature *sets* select
columns of the full vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Sequence

import numpy as np

from misreward.errors import MisrewardError, check

CAUSAL, DISTRACTOR = "causal", "distractor"


@dataclass(frozen=True)
class Feature:
    """One named block of the feature vector (e.g. ``fingertip_minus_target`` of width 3)."""

    name: str
    width: int
    tag: str  # CAUSAL or DISTRACTOR

    def column_names(self) -> list[str]:
        if self.width == 1:
            return [self.name]
        return [f"{self.name}_{i}" for i in range(self.width)]


class FeatureView:
    """A ``(..., dim)`` feature array read by block name: ``view.torque`` is ``array[..., 11:13]``,
    a width-1 block ``array[..., i]`` (shape ``(...)``)."""

    __slots__ = ("array", "_index")

    def __init__(self, array: np.ndarray, index: dict[str, int | slice]):
        self.array, self._index = array, index

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.array[..., self._index[name]]
        except KeyError:
            raise AttributeError(f"no feature {name!r}; features: {', '.join(self._index)}") from None

    def astype(self, dtype) -> "FeatureView":
        return FeatureView(np.asarray(self.array, dtype=dtype), self._index)


@dataclass(frozen=True)
class TaskSpec:
    """Everything the pipeline needs to know about a task, independent of any run."""

    name: str
    env_id: str  # registered with gymnasium; its info["features"] holds the full feature vector
    horizon: int
    features: tuple[Feature, ...]
    reward: Callable[[FeatureView], np.ndarray]  # the true reward of view(features): (...)
    success: Callable[[dict], bool]  # final step's info -> success
    description: str = ""
    named_sets: dict[str, tuple[str, ...]] = field(default_factory=dict)  # extra named sets
    # preset name -> RLConfig fields (algo, steps, n_envs, kwargs) for the expert, PREF and GT on
    # this task; a preset the task does not name keeps the pipeline preset's (Reacher's) RL.
    rl_presets: dict[str, dict] = field(default_factory=dict)
    action_features: tuple[str, ...] = ("action",)  # the blocks that hold the step's action
    # What Gymnasium registers under env_id when nothing has registered it yet: "module:factory"
    # or the env class itself (a user's module may instead call gymnasium.register on import).
    entry_point: str | Callable = ""

    # -- columns -------------------------------------------------------------------------------
    @cached_property
    def blocks(self) -> dict[str, slice]:
        """Each feature's columns of the full vector."""
        out, start = {}, 0
        for f in self.features:
            out[f.name] = slice(start, start + f.width)
            start += f.width
        return out

    def view(self, features: np.ndarray) -> FeatureView:
        features = np.asarray(features)
        check(features.shape[-1:] == (self.dim,),
              f"task {self.name!r} has {self.dim} feature columns; got features of shape {features.shape}")
        index = {f.name: self.blocks[f.name].start if f.width == 1 else self.blocks[f.name] for f in self.features}
        return FeatureView(features, index)

    def true_reward(self, features: np.ndarray) -> np.ndarray:
        """``(..., dim)`` full features -> ``(...)`` true rewards."""
        return self.reward(self.view(features))

    @property
    def columns(self) -> list[str]:
        return [c for f in self.features for c in f.column_names()]

    @property
    def column_tags(self) -> list[str]:
        return [f.tag for f in self.features for _ in range(f.width)]

    @property
    def dim(self) -> int:
        return sum(f.width for f in self.features)

    def feature_sets(self) -> dict[str, tuple[str, ...]]:
        """Named feature sets, as tuples of feature (block) or column names."""
        sets = {
            "full": tuple(f.name for f in self.features),
            "causal": tuple(f.name for f in self.features if f.tag == CAUSAL),
        }
        sets.update(self.named_sets)
        return sets

    def resolve(self, selection: str | Sequence[str]) -> np.ndarray:
        """Column indices for a feature-set name, or for a list/comma string of feature names.

        Names may be block names (``vel``) or column names (``vel_0``); ``causal+vel_0`` adds to a
        named set. Order follows the full feature vector.
        """
        if isinstance(selection, str):
            parts = [p.strip() for p in selection.replace(",", "+").split("+") if p.strip()]
        else:
            parts = list(selection)
        if not parts:
            raise MisrewardError(f"empty feature selection for task {self.name!r}; use 'full' or 'causal'")
        sets = self.feature_sets()
        blocks = {name: range(s.start, s.stop) for name, s in self.blocks.items()}
        by_column = {c: i for i, c in enumerate(self.columns)}
        chosen: set[int] = set()
        for part in parts:
            names = sets.get(part, (part,))
            for name in names:
                if name in blocks:
                    chosen.update(blocks[name])
                elif name in by_column:
                    chosen.add(by_column[name])
                else:
                    raise MisrewardError(
                        f"unknown feature or feature set {name!r} for task {self.name!r}; "
                        f"sets: {', '.join(sets)}; features: {', '.join(blocks)}"
                    )
        return np.array(sorted(chosen), dtype=np.int64)

    def selected_columns(self, selection: str | Sequence[str]) -> list[str]:
        cols = self.columns
        return [cols[i] for i in self.resolve(selection)]

    def describe(self) -> dict:
        return {
            "name": self.name,
            "env_id": self.env_id,
            "horizon": self.horizon,
            "dim": self.dim,
            "description": self.description,
            "features": [{"name": f.name, "width": f.width, "tag": f.tag} for f in self.features],
            "feature_sets": {k: len(self.resolve(k)) for k in self.feature_sets()},
        }
