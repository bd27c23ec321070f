"""Pairs of trajectories, the S/M/L dataset sizes (all pairs of N training trajectories), and the
oracle's labels of pairs, against which a teacher's labels are measured (``mislabel_rate``)."""

from __future__ import annotations

import numpy as np

from misreward.errors import MisrewardError

SIZES = {"S": 40, "M": 120, "L": 324}  # 780 / 7,140 / 52,326 pairs


def all_pairs(n: int) -> np.ndarray:
    """All unordered pairs (i, j), i < j, of n trajectories: shape (n(n-1)/2, 2)."""
    i, j = np.triu_indices(n, k=1)
    return np.stack([i, j], axis=1).astype(np.int64)


def size_to_count(size: str | int) -> int:
    """Number of training trajectories for a size name (S/M/L) or an explicit count."""
    if isinstance(size, str) and size.upper() in SIZES:
        return SIZES[size.upper()]
    try:
        n = int(size)
    except (TypeError, ValueError):
        raise MisrewardError(f"unknown dataset size {size!r}; use S, M, L or a number of trajectories") from None
    if n < 2:
        raise MisrewardError(f"dataset size {n} is too small; pairs need at least 2 trajectories")
    return n


def oracle_labels(returns: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """1 where the second trajectory has the higher return, 0 where lower, 0.5 on exact ties."""
    ri, rj = returns[pairs[:, 0]], returns[pairs[:, 1]]
    return ((rj > ri) + 0.5 * (rj == ri)).astype(np.float32)


def mislabel_rate(true_returns: np.ndarray, pairs: np.ndarray, labels: np.ndarray) -> float:
    """Mean |label - oracle label| over pairs with a strict oracle preference: the chance that a
    label drawn from the (possibly soft) label disagrees with the oracle; a 0.5 tie counts half.
    0.0 when no pair has a strict preference."""
    oracle = oracle_labels(true_returns, pairs)
    strict = oracle != 0.5
    if not strict.any():
        return 0.0
    return float(np.abs(labels[strict].astype(np.float64) - oracle[strict]).mean())
