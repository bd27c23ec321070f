"""Expert-free reward-learning data for the benchmarks: ε-greedy noise injection at the paper's
ε levels around scripted controllers instead of the pipeline's RL experts, so a fresh machine
makes the same datasets without training anything.

- Reacher: a Jacobian-transpose PD controller on the observation (success ~0.6 at ε = 0), through
  the project's own ``noise_injection``; seconds.
- Feeding and Itch Scratching: the task's scripted IK expert (``tasks.assistive.scripted.EXPERTS``:
  the feeder, the scratcher; they read the simulator state) as a behaviour with ε-greedy noise,
  rolled out like the behaviour probes' (``diagnostics.behaviours.rollout_behaviour``); minutes
  at size L, so the result is cached.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from misreward import tasks
from misreward.data.rollouts import even_split, noise_injection
from misreward.data.trajectories import Trajectories
from misreward.pipeline import PipelineConfig
from misreward.diagnostics.behaviours import rollout_behaviour
from misreward.tasks.assistive.scripted import EXPERTS
from misreward.tasks.behaviours import Behaviour

TASKS = ("reacher", "feeding", "itch_scratching")
EPSILONS = PipelineConfig().epsilons  # 0, 0.2, ..., 1
CACHE = Path(__file__).resolve().parent.parent / "misreward_runs" / "bench_data"  # ignored by git
L1, L2 = 0.1, 0.11  # Reacher's link lengths (fingertip 0.11 past the elbow)


def reacher_controller(obs: np.ndarray, kp: float = 20.0, kd: float = 0.1) -> np.ndarray:
    """Torques -kp J^T (fingertip - target) - kd q', from Reacher-v5's observation batch."""
    c, s, qd, e = obs[:, 0:2], obs[:, 2:4], obs[:, 6:8], obs[:, 8:10]
    c12, s12 = c[:, 0] * c[:, 1] - s[:, 0] * s[:, 1], s[:, 0] * c[:, 1] + c[:, 0] * s[:, 1]
    jx = np.stack([-L1 * s[:, 0] - L2 * s12, -L2 * s12], 1)  # d fingertip_x / dq
    jy = np.stack([L1 * c[:, 0] + L2 * c12, L2 * c12], 1)
    return np.clip(-kp * (jx * e[:, :1] + jy * e[:, 1:2]) - kd * qd, -1, 1).astype(np.float32)


def scripted_rollouts(task: str, n: int, seed: int) -> Trajectories:
    """``n`` episodes of ``task``'s scripted expert split over the ε levels; each step's action is
    uniform random with probability ε."""
    spec = tasks.get(task)

    def noisy_expert(eps):
        def make(rng):
            expert = EXPERTS[task]()
            return lambda env, obs, t: (rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
                                       if rng.random() < eps else expert(env, t))
        return Behaviour(f"{task} expert, eps {eps}", make)

    parts = [rollout_behaviour(spec, noisy_expert(eps), count, seed * 1000 + k, k)
             for k, (eps, count) in enumerate(zip(EPSILONS, even_split(n, len(EPSILONS)))) if count]
    data = Trajectories.concatenate(parts)
    data.source = np.repeat(EPSILONS, even_split(n, len(EPSILONS)))
    return data


def dataset(task: str, n: int, seed: int) -> Trajectories:
    """``n`` noise-injected trajectories of ``task`` (one of ``TASKS``), cached on disk. Each ε
    level's episodes are a seeded sequence, so a smaller set of a scripted task is the first
    episodes of each level of a larger cached one: S and M come out of L's rollouts for free."""
    path = CACHE / f"{task}_{n}_seed{seed}.npz"
    if path.exists():
        return Trajectories.load(path)
    if task == "reacher":
        data = noise_injection("reacher", reacher_controller, n, EPSILONS, seed)
    else:
        larger = sorted((int(p.stem.split("_")[-2]), p) for p in CACHE.glob(f"{task}_*_seed{seed}.npz")
                        if int(p.stem.split("_")[-2]) > n)
        data = (_prefixes(Trajectories.load(larger[0][1]), n) if larger else scripted_rollouts(task, n, seed))
    path.parent.mkdir(parents=True, exist_ok=True)
    data.save(path)
    return data


def _prefixes(data: Trajectories, n: int) -> Trajectories:
    """The first ``even_split(n)`` episodes of each ε level of ``data``, which holds more."""
    starts = np.cumsum([0, *even_split(len(data), len(EPSILONS))])[:-1]
    index = np.concatenate([start + np.arange(count) for start, count in zip(starts, even_split(n, len(EPSILONS)))])
    return data.subset(index)
