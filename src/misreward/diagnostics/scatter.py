"""Correlation scatter: one feature against the true per-step reward over the training data,
coloured by source (ε level), with the Pearson correlation printed — how a spurious feature such as
``vel_1`` can look predictive of reward in the reward-learning data."""

from __future__ import annotations

import numpy as np

from misreward.diagnostics._util import as_finite, pearson
from misreward.errors import check


def feature_correlations(features, rewards, lengths=None) -> np.ndarray:
    """Pearson correlation of every feature column with the true per-step reward, over valid steps."""
    x, r, _ = _steps(features, rewards, lengths, None)
    return np.array([pearson(x[:, j], r) for j in range(x.shape[1])])


def _steps(features, rewards, lengths, source):
    x = as_finite(features, "features", ndim=(2, 3))
    r = as_finite(rewards, "rewards", ndim=(1, 2))
    check(r.shape == x.shape[:-1], f"rewards {r.shape} must match features {x.shape} without the last axis")
    src = None if source is None else np.asarray(source, dtype=float)
    if x.ndim == 3:
        n, t, _ = x.shape
        lens = np.full(n, t) if lengths is None else np.asarray(lengths)
        mask = np.arange(t)[None, :] < lens[:, None]
        if src is not None:
            check(src.shape == (n,), f"source must hold one ε per trajectory ({n}); got shape {src.shape}")
            src = np.broadcast_to(src[:, None], (n, t))[mask]
        return x[mask], r[mask], src
    check(src is None or src.shape == (len(x),), "source must hold one value per step")
    return x, r, src


def scatter_figure(features, rewards, column: int, feature_name: str, source=None, lengths=None, ax=None,
                   max_points: int = 4000, seed: int = 0):
    """Scatter of ``features[..., column]`` vs the true per-step reward; returns (figure, correlation).

    Draws at most ``max_points`` (a seeded subsample) so plots of large datasets stay light; the
    correlation uses every valid step.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, r, src = _steps(features, rewards, lengths, source)
    check(0 <= column < x.shape[1], f"column {column} out of range for {x.shape[1]} features")
    rho = pearson(x[:, column], r)
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(4.2, 3.4))
    keep = np.random.default_rng(seed).permutation(len(x))[:max_points]
    if src is not None and np.isfinite(src).any():
        sc = ax.scatter(x[keep, column], r[keep], c=src[keep], cmap="plasma", s=4, alpha=0.6, vmin=0, vmax=1)
        (fig or ax.figure).colorbar(sc, ax=ax, label="ε (source)")
    else:
        ax.scatter(x[keep, column], r[keep], s=4, alpha=0.6)
    ax.set_xlabel(feature_name)
    ax.set_ylabel("true per-step reward")
    ax.set_title(f"{feature_name}: ρ = {rho:+.2f}", fontsize=10)
    if fig is not None:
        fig.tight_layout()
    return (fig or ax.figure), rho
