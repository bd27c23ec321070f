"""Pairs of trajectories and the S/M/L dataset sizes (all pairs of N training trajectories)."""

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
