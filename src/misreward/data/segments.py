"""Fixed-length segments cut from trajectories, so preferences can be over segments (as in
B-Pref and ``imitation``) rather than whole episodes.

A segment is itself a ``Trajectories`` row: ``features`` / ``rewards`` of its ``length`` steps,
its real length (shorter only when the parent is shorter than the segment), and the parent's ε
(``source``) and success. ``windows`` returns which parent and start step each segment came from.
"""

from __future__ import annotations

import numpy as np

from misreward.data.trajectories import Trajectories
from misreward.errors import check

MODES = ("random", "aligned")


def windows(lengths: np.ndarray, length: int, mode: str = "random", per_trajectory: int = 1,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(parent, start) of each segment, both (M,) int64.

    ``random``: ``per_trajectory`` segments per trajectory, start uniform over the positions where
    the segment fits inside the real steps (0 when the trajectory is shorter than ``length``).
    ``aligned``: every non-overlapping window 0, length, 2 length, ... that fits in the real steps
    (one window at 0 when the trajectory is shorter than ``length``); ``per_trajectory`` is ignored.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    check(isinstance(length, (int, np.integer)) and length >= 1, f"segment length must be an integer >= 1; got {length!r}")
    check(mode in MODES, f"unknown segment mode {mode!r}; use one of {', '.join(MODES)}")
    room = np.maximum(lengths - length, 0)  # last start that keeps the whole segment in real steps
    if mode == "random":
        check(isinstance(per_trajectory, (int, np.integer)) and per_trajectory >= 1,
              f"segments per trajectory must be an integer >= 1; got {per_trajectory!r}")
        parent = np.repeat(np.arange(len(lengths)), per_trajectory)
        start = np.random.default_rng(seed).integers(0, room[parent] + 1)
    else:
        count = np.maximum(lengths // length, 1)
        parent = np.repeat(np.arange(len(lengths)), count)
        first = np.cumsum(count) - count  # index of each parent's first window
        start = (np.arange(len(parent)) - first[parent]) * length
    return parent.astype(np.int64), start.astype(np.int64)


def take(trajectories: Trajectories, parent: np.ndarray, start: np.ndarray, length: int) -> Trajectories:
    """The segments [start, start + length) of the given parents, zero-padded past the parent's end."""
    t = trajectories.features.shape[1]
    steps = start[:, None] + np.arange(length)[None, :]  # (M, length) absolute step indices
    real = steps < trajectories.lengths[parent][:, None]
    idx = np.minimum(steps, t - 1)  # clamp so indexing never runs off; clamped steps are masked out
    features = trajectories.features[parent[:, None], idx] * real[:, :, None]
    rewards = trajectories.rewards[parent[:, None], idx] * real
    seg_lengths = real.sum(axis=1)
    return Trajectories(features, rewards, list(trajectories.columns), list(trajectories.tags),
                        trajectories.source[parent], trajectories.success[parent], seg_lengths)


def cut_segments(trajectories: Trajectories, length: int, mode: str = "random", per_trajectory: int = 1,
                 seed: int = 0) -> Trajectories:
    """Segments of ``length`` steps cut from every trajectory (see ``windows`` for the modes)."""
    parent, start = windows(trajectories.lengths, length, mode, per_trajectory, seed)
    return take(trajectories, parent, start, length)
