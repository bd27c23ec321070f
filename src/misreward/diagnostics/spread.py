"""Feature spread maps: per-feature standard deviation, variance and range over a trajectory or a
set, and a heatmap comparing distributions (reward-learning data, PREF rollouts, GT rollouts);
and ``off_support``: which steps of a policy's rollouts leave the range each feature took in the
reward-learning data, the per-feature reading of "RL drives the policy off the training
distribution" (the symmetric KL names no feature and saturates once a discriminator separates the two)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from misreward.diagnostics._util import as_finite, valid_steps
from misreward.errors import MisrewardError, check

STATS = ("std", "var", "range")


def _stats(x: np.ndarray) -> dict[str, np.ndarray]:
    return {"std": x.std(0), "var": x.var(0), "range": x.max(0) - x.min(0)}


def feature_spread(features, lengths=None, per: str = "trajectory") -> dict[str, np.ndarray]:
    """Per-feature spread of (T, D) or (N, T, D) ``features`` -> {"std", "var", "range"}: (D,) each.

    ``per="trajectory"``: each trajectory's within-episode spread, averaged over trajectories (how much
    a feature moves during an episode, the paper's spread map). ``per="pooled"``: over all valid steps.
    """
    x = as_finite(features, "features", ndim=(2, 3))
    if x.ndim == 2:
        return _stats(x)
    if per == "pooled":
        return _stats(valid_steps(x, lengths))
    if per != "trajectory":
        raise MisrewardError(f"unknown spread mode {per!r}; use 'trajectory' or 'pooled'")
    n, t, _ = x.shape
    lens = np.full(n, t) if lengths is None else np.asarray(lengths)
    check(lens.shape == (n,) and bool((lens >= 1).all()), "lengths must hold one positive value per trajectory")
    per_traj = [_stats(x[i, :lens[i]]) for i in range(n)]
    return {k: np.mean([s[k] for s in per_traj], axis=0) for k in STATS}


def spread_table(sources: Mapping[str, tuple], per: str = "trajectory") -> dict[str, dict[str, np.ndarray]]:
    """``{name: (features, lengths)}`` -> ``{name: feature_spread(...)}``."""
    return {name: feature_spread(f, lens, per) for name, (f, lens) in sources.items()}


def off_support(reference, reference_lengths, features, lengths=None) -> np.ndarray:
    """(M, D) bools: which of ``features``' M valid steps (of (N, T, D)) lie outside, feature by
    feature, the [min, max] that feature took over ``reference``'s valid steps (the reward-learning
    data). ``.mean(0)``: each feature's fraction of steps off the data's support."""
    ref = valid_steps(as_finite(reference, "reference features", ndim=(2, 3)), reference_lengths)
    x = valid_steps(as_finite(features, "features", ndim=(2, 3)), lengths)
    check(x.shape[1] == ref.shape[1], f"features have {x.shape[1]} columns but the reference has {ref.shape[1]}")
    return (x < ref.min(0)) | (x > ref.max(0))


def spread_figure(table: Mapping[str, Mapping[str, np.ndarray]], feature_names: Sequence[str], stat: str = "std",
                  title: str = ""):
    """Heatmap: features (rows) × sources (columns) of one statistic, annotated with the values.

    Colours are normalised per feature (by the row's maximum), because features live on different
    scales; the question is which *source* moves a feature most (e.g. PREF spinning: ``vel_1``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    check(stat in STATS, f"unknown spread statistic {stat!r}; use one of {', '.join(STATS)}")
    names = list(table)
    values = np.stack([np.asarray(table[n][stat], dtype=float) for n in names], axis=1)  # (D, S)
    check(values.shape[0] == len(feature_names), f"{len(feature_names)} feature names for {values.shape[0]} features")
    rel = values / np.where(values.max(1, keepdims=True) > 0, values.max(1, keepdims=True), 1.0)
    fig, ax = plt.subplots(figsize=(1.5 * len(names) + 2.5, 0.32 * len(feature_names) + 1.4))
    ax.imshow(rel, aspect="auto", cmap="viridis", vmin=0, vmax=1)
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(j, i, f"{values[i, j]:.3g}", ha="center", va="center", fontsize=7,
                    color="white" if rel[i, j] < 0.6 else "black")
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(feature_names)), list(feature_names), fontsize=8)
    ax.set_title(title or f"feature {stat} per trajectory (colour: relative to the row's max)", fontsize=10)
    fig.tight_layout()
    return fig
