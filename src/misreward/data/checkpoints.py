"""T-REX's data source (Brown et al. 2019): rollouts of the RL checkpoints saved while the expert
trained, from the near-random initial policy to the final one, as the preference trajectories.

Each checkpoint acts deterministically; the diversity of returns comes from how far training had
got. ``Trajectories.source`` holds the checkpoint's training step, so a dataset's
``checkpoint_sweep`` (``Trajectories.sweep("step")``) reads as data quality over training.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from misreward.data.rollouts import Policy, even_split, rollout
from misreward.data.trajectories import Trajectories
from misreward.progress import Progress


def checkpoint_rollouts(task: str, checkpoints: Sequence[tuple[int, Policy]], n_trajectories: int,
                        seed: int = 0) -> Trajectories:
    """``n_trajectories`` deterministic rollouts split as evenly as possible over ``checkpoints``
    ((training step, policy) pairs, round robin), in checkpoint order; ``source`` is the step."""
    counts = even_split(n_trajectories, len(checkpoints))
    parts = []
    with Progress(n_trajectories, "checkpoint rollouts", "traj") as bar:
        for k, ((step, policy), c) in enumerate(zip(checkpoints, counts)):
            if c > 0:
                part = rollout(task, policy, c, 0.0, seed=seed * 1000 + k, progress=bar)
                part.source = np.full(c, float(step))
                parts.append(part)
    return Trajectories.concatenate(parts)

