"""The teachers' building blocks, each vectorised over all pairs at once.

Everything here works on per-trajectory returns (N,) and pairs (P, 2); a label is P(second
trajectory preferred). The B-Pref teachers (Lee et al. 2021) are these blocks in combination.
"""

from __future__ import annotations

import numpy as np

from misreward.data.pairs import oracle_labels


def preference_probability(returns: np.ndarray, pairs: np.ndarray, beta: float) -> np.ndarray:
    """Bradley-Terry P(second preferred) = sigmoid(beta (R_second - R_first)), overflow-free."""
    x = beta * (returns[pairs[:, 1]] - returns[pairs[:, 0]])
    return np.exp(-np.logaddexp(0.0, -x))


def stochastic_labels(returns: np.ndarray, pairs: np.ndarray, beta: float, rng: np.random.Generator) -> np.ndarray:
    """Hard labels sampled from the Bradley-Terry probability with rationality ``beta``.

    beta = inf is the oracle exactly (exact ties keep the soft label 0.5 rather than a coin flip).
    """
    if np.isinf(beta):
        return oracle_labels(returns, pairs)
    p = preference_probability(returns, pairs, beta)
    return (rng.random(len(pairs)) < p).astype(np.float32)


def discounted_returns(rewards: np.ndarray, gamma: float, lengths: np.ndarray | None = None) -> np.ndarray:
    """Myopic returns: step t of a trajectory of length H weighted gamma^(H-1-t) (t from 0), so the
    last real step counts fully and earlier ones less -- the paper's gamma^(H-t) with t from 1."""
    n, t = rewards.shape
    lengths = np.full(n, t) if lengths is None else np.asarray(lengths)
    steps = np.arange(t)[None, :]
    # Exponent per trajectory so padding (t >= H) neither counts nor shifts the real steps' weights.
    exponent = np.maximum(lengths[:, None] - 1 - steps, 0)
    weights = np.where(steps < lengths[:, None], gamma ** exponent.astype(np.float64), 0.0)
    return (rewards * weights).sum(axis=1)


def skip_mask(returns: np.ndarray, pairs: np.ndarray, threshold: float) -> np.ndarray:
    """True for pairs to drop: both returns strictly below ``threshold``."""
    return (returns[pairs[:, 0]] < threshold) & (returns[pairs[:, 1]] < threshold)


def tie_mask(returns: np.ndarray, pairs: np.ndarray, margin: float) -> np.ndarray:
    """True for pairs whose returns differ by strictly less than ``margin``."""
    return np.abs(returns[pairs[:, 1]] - returns[pairs[:, 0]]) < margin


def flip_mask(n: int, eps: float, rng: np.random.Generator) -> np.ndarray:
    """True, independently with probability ``eps``, for labels a careless teacher flips."""
    return rng.random(n) < eps
