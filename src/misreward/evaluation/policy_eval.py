"""Evaluate a policy: its rollouts' true return, success, and return under a learned reward."""

from __future__ import annotations

import numpy as np

from misreward.data.rollouts import Policy, rollout
from misreward.data.trajectories import Trajectories
from misreward.progress import Progress
from misreward.reward.model import RewardModel


def learned_returns(model: RewardModel, trajectories: Trajectories, columns: np.ndarray) -> np.ndarray:
    per_step = model.predict(trajectories.select(columns))
    return (per_step * trajectories.mask).sum(axis=1)


def evaluate_policy(task: str, policy: Policy, n_episodes: int, seed: int) -> Trajectories:
    """Deterministic rollouts (ε = 0) of a policy on fresh episodes."""
    with Progress(n_episodes, "evaluation", "episode") as bar:
        return rollout(task, policy, n_episodes, epsilon=0.0, seed=seed, progress=bar)


def summarize(trajectories: Trajectories) -> dict:
    r = trajectories.returns()
    return {"true_return": float(r.mean()), "true_return_std": float(r.std()),
            "success": float(trajectories.success.mean()), "n_episodes": len(trajectories)}
