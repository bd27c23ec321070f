"""Shared input checks and small helpers for the diagnostics (one-line MisrewardErrors)."""

from __future__ import annotations

import numpy as np
from scipy import stats

from misreward.errors import MisrewardError, check


def as_finite(x, name: str, ndim: int | tuple[int, ...] | None = None, dtype=np.float64) -> np.ndarray:
    """``x`` as a float array, with a one-line error for wrong rank, emptiness or NaN/inf."""
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError):
        raise MisrewardError(f"{name} must be a numeric array; got {type(x).__name__}") from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        check(a.ndim in allowed, f"{name} must have {' or '.join(f'{d}' for d in allowed)} dimensions; got shape {a.shape}")
    check(a.size > 0, f"{name} is empty (shape {a.shape})")
    bad = int((~np.isfinite(a)).sum())
    check(bad == 0, f"{name} contains NaN or inf ({bad} values); clean or drop those samples")
    return a


def valid_steps(features: np.ndarray, lengths=None) -> np.ndarray:
    """Flatten (N, T, D) to (M, D), dropping padding steps at or beyond ``lengths``."""
    if features.ndim == 2:
        return features
    n, t, _ = features.shape
    if lengths is None:
        return features.reshape(n * t, -1)
    lengths = np.asarray(lengths)
    check(lengths.shape == (n,), f"lengths must hold one value per trajectory ({n}); got shape {lengths.shape}")
    mask = np.arange(t)[None, :] < lengths[:, None]
    return features[mask]


def call_reward(reward, x: np.ndarray, name: str = "reward") -> np.ndarray:
    """Evaluate a per-step reward on (B, D) and check it returns (B,) finite values."""
    out = np.asarray(reward(x), dtype=np.float64)
    if out.shape != (x.shape[0],):
        out = out.reshape(-1) if out.size == x.shape[0] else out
    check(out.shape == (x.shape[0],), f"{name} must map a (B, D) batch to (B,) per-step rewards; got {out.shape} for B={x.shape[0]}")
    check(bool(np.isfinite(out).all()), f"{name} returned NaN or inf on {int((~np.isfinite(out)).sum())} of {len(out)} inputs")
    return out


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation; 0 when either side is constant (no linear relation to measure)."""
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else 0.0


def spearman(a, b) -> float:
    """Spearman rank correlation (ties share their mean rank); 0, like ``pearson``, when either
    side is constant, where scipy gives NaN."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return 0.0
    return float(stats.spearmanr(a, b).statistic)
