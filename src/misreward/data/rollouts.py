"""Rollouts: run a policy with ε-greedy noise injection and record feature trajectories.

With probability ε each step's action is replaced by one drawn uniformly from the action space,
so ε = 0 is the policy itself and ε = 1 a uniformly random policy (Brown et al. 2020).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from misreward import tasks
from misreward.data.trajectories import Trajectories
from misreward.progress import Progress

Policy = Callable[[np.ndarray], np.ndarray]  # batch of observations -> batch of actions


def rollout(task: str, policy: Policy | None, n_episodes: int, epsilon: float = 0.0, seed: int = 0,
            n_envs: int = 8, progress: Progress | None = None) -> Trajectories:
    """``n_episodes`` episodes of ``policy`` (None: random) with ε-greedy noise."""
    spec = tasks.get(task)
    rng = np.random.default_rng(seed)
    envs = [tasks.make(task) for _ in range(min(n_envs, n_episodes))]
    space = envs[0].action_space
    T = spec.horizon
    feats = np.zeros((n_episodes, T, spec.dim), np.float32)
    rewards = np.zeros((n_episodes, T), np.float32)
    lengths = np.zeros(n_episodes, np.int64)
    success = np.zeros(n_episodes, bool)
    for lo in range(0, n_episodes, len(envs)):
        batch = list(range(lo, min(lo + len(envs), n_episodes)))
        obs = np.stack([envs[k].reset(seed=seed * 100_003 + i)[0] for k, i in enumerate(batch)])
        alive = np.ones(len(batch), bool)
        for t in range(T):
            actions = tasks.random_actions(space, len(batch), rng) if policy is None else np.asarray(policy(obs))
            if policy is not None and epsilon > 0:
                noisy = rng.random(len(batch)) < epsilon
                actions[noisy] = tasks.random_actions(space, int(noisy.sum()), rng)
            for k, i in enumerate(batch):
                if not alive[k]:
                    continue
                o, r, terminated, truncated, info = envs[k].step(actions[k])
                obs[k], feats[i, t], rewards[i, t] = o, info["features"], r
                lengths[i] = t + 1
                if terminated or truncated or t == T - 1:
                    alive[k] = False
                    success[i] = spec.success(info)
            if not alive.any():
                break
        if progress is not None:
            progress.update(len(batch))
    for env in envs:
        env.close()
    return Trajectories(feats, rewards, spec.columns, spec.column_tags, np.full(n_episodes, float(epsilon)), success, lengths)


def even_split(n: int, k: int) -> list[int]:
    """``n`` items over ``k`` groups as evenly as possible (round robin: the first groups get the rest)."""
    return [n // k + (i < n % k) for i in range(k)]


def noise_injection(task: str, policy: Policy, n_trajectories: int, epsilons: Sequence[float], seed: int = 0) -> Trajectories:
    """``n_trajectories`` split as evenly as possible over the ε levels (round robin), ε-ordered."""
    counts = even_split(n_trajectories, len(epsilons))
    with Progress(n_trajectories, "rollouts", "traj") as bar:
        parts = [rollout(task, policy, c, eps, seed=seed * 1000 + k, progress=bar)
                 for k, (eps, c) in enumerate(zip(epsilons, counts)) if c > 0]
    return Trajectories.concatenate(parts)
