"""Simulated teachers: label pairs of trajectories from their per-step true rewards.

A label is P(second trajectory of the pair is preferred), in [0, 1]; soft labels are allowed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from misreward.errors import check


@dataclass
class Labelling:
    pairs: np.ndarray  # (P, 2) int64, the pairs that were kept
    labels: np.ndarray  # (P,) float32 in [0, 1]
    teacher: str
    seed: int
    n_skipped: int = 0
    n_ties: int = 0
    mislabel_rate: float = 0.0  # against the oracle, over kept pairs the oracle does not tie

    def stats(self) -> dict:
        return {"teacher": self.teacher, "seed": self.seed, "n_pairs": int(len(self.pairs)),
                "n_skipped": self.n_skipped, "n_ties": self.n_ties, "mislabel_rate": self.mislabel_rate}


def oracle_labels(returns: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """1 where the second trajectory has the higher return, 0 where lower, 0.5 on exact ties."""
    ri, rj = returns[pairs[:, 0]], returns[pairs[:, 1]]
    return ((rj > ri) + 0.5 * (rj == ri)).astype(np.float32)


def label(rewards: np.ndarray, pairs: np.ndarray, teacher: str = "oracle", seed: int = 0) -> Labelling:
    """Label ``pairs`` of trajectories with per-step true ``rewards`` (N, T) by a teacher spec."""
    check(teacher == "oracle", f"unknown teacher {teacher!r}; known: oracle")
    labels = oracle_labels(rewards.sum(axis=1), pairs)
    return Labelling(pairs, labels, teacher, seed, n_ties=int((labels == 0.5).sum()))
