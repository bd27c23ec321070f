"""Gradient saliency: ∂r/∂x for every feature at every step (raw gradients, as in the paper, after
Michaud et al. 2020), a features × time heatmap, and a per-feature summary over many trajectories.

A reward is any callable from (B, D) NumPy per-step inputs to (B,) rewards. Torch modules (and bound
methods of one, such as ``RewardModel.predict``) get exact autograd gradients; any other callable gets
central finite differences.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from misreward.diagnostics._util import as_finite, call_reward, valid_steps
from misreward.errors import MisrewardError, check


class SelectColumns:
    """A per-step reward of some columns of a wider feature vector, e.g. a RewardModel trained on a
    feature set, evaluated on the task's full features. Its saliency is the inner reward's on those
    columns (autograd when the inner reward is a torch module) and exactly 0 elsewhere."""

    def __init__(self, reward, columns, dim: int):
        self.reward, self.columns, self.dim = reward, np.asarray(columns, dtype=np.int64), int(dim)
        check(bool(((self.columns >= 0) & (self.columns < self.dim)).all()), f"columns out of range for {self.dim} features")

    def __call__(self, features):
        f = np.asarray(features)
        check(f.shape[-1] == self.dim, f"expected {self.dim} feature columns; got {f.shape[-1]}")
        fn = self.reward.predict if hasattr(self.reward, "predict") else self.reward
        return np.asarray(fn(f[..., self.columns]), dtype=np.float64)


def _torch_module(reward):
    """The torch module behind ``reward`` (itself, or the owner of a bound method), else None."""
    try:
        from torch import nn
    except ImportError:  # pragma: no cover - torch is a dependency
        return None
    if isinstance(reward, nn.Module):
        return reward
    owner = getattr(reward, "__self__", None)
    # RewardModel.predict is forward() under no_grad; differentiate forward instead.
    return owner if isinstance(owner, nn.Module) else None


def _autograd(module, x: np.ndarray) -> np.ndarray:
    import torch

    param = next(iter(module.parameters()), None)
    dtype = param.dtype if param is not None else torch.float32
    xt = torch.tensor(x, dtype=dtype, requires_grad=True)
    with torch.enable_grad():
        out = module(xt)
        check(tuple(out.shape) == (x.shape[0],), f"the reward module must map (B, D) to (B,); got {tuple(out.shape)}")
        # Steps are independent rows, so the gradient of the sum is each row's own gradient.
        (grad,) = torch.autograd.grad(out.sum(), xt)
    return grad.detach().cpu().numpy().astype(np.float64)


def finite_difference(reward, x: np.ndarray, step: float | np.ndarray | None = None, chunk: int = 1 << 16) -> np.ndarray:
    """Central differences (r(x + h e_j) − r(x − h e_j)) / 2h for every column j of (B, D) ``x``.

    The default step is 1e-3 of each column's scale (its std over ``x``, at least 1e-3 absolute), so
    float32 models are not swamped by rounding and wide features are not probed too locally.
    """
    x = as_finite(x, "inputs", ndim=2)
    b, d = x.shape
    if step is None:
        step = 1e-3 * np.maximum(x.std(axis=0), 1.0)
    h = np.broadcast_to(np.asarray(step, dtype=np.float64), (d,))
    check(bool((h > 0).all()), "finite-difference steps must be positive")
    grads = np.empty((b, d))
    rows = max(1, chunk // (2 * d))  # bound the perturbed batch to ~chunk rows
    for s in range(0, b, rows):
        xs = x[s:s + rows]
        n = len(xs)
        pert = np.repeat(xs[None], 2 * d, axis=0)  # (2D, n, D)
        idx = np.arange(d)
        pert[idx, :, idx] += h[:, None]
        pert[d + idx, :, idx] -= h[:, None]
        r = call_reward(reward, pert.reshape(2 * d * n, d)).reshape(2 * d, n)
        grads[s:s + n] = ((r[:d] - r[d:]) / (2 * h[:, None])).T
    return grads


def saliency(reward, features, method: str = "auto", step=None) -> np.ndarray:
    """∂r/∂x of per-step ``features`` (T, D) or (N, T, D) -> same shape.

    ``method``: "autograd" (torch module / bound method of one), "fd" (finite differences) or "auto".
    """
    x = as_finite(features, "features", ndim=(2, 3))
    shape = x.shape
    flat = x.reshape(-1, shape[-1])
    if isinstance(reward, SelectColumns):
        check(shape[-1] == reward.dim, f"expected {reward.dim} feature columns; got {shape[-1]}")
        grads = np.zeros(flat.shape)
        grads[:, reward.columns] = saliency(reward.reward, flat[:, reward.columns], method, step)
        return grads.reshape(shape)
    module = _torch_module(reward)
    if method == "auto":
        method = "autograd" if module is not None else "fd"
    if method == "autograd":
        check(module is not None, "autograd saliency needs a torch module (or a bound method of one); use method='fd'")
        grads = _autograd(module, flat)
    elif method == "fd":
        grads = finite_difference(reward, flat, step)
    else:
        raise MisrewardError(f"unknown saliency method {method!r}; use 'auto', 'autograd' or 'fd'")
    return grads.reshape(shape)


def saliency_summary(reward, features, lengths=None, feature_names: Sequence[str] | None = None,
                     method: str = "auto") -> dict:
    """Per-feature statistics of ∂r/∂x over all valid steps of a set of trajectories (N, T, D).

    ``importance`` = mean |∂r/∂x_j| × std(x_j): the reward change of a one-std move of feature j, so
    features on different scales compare (raw gradients alone favour small-scale features).
    """
    x = as_finite(features, "features", ndim=(2, 3))
    grads = valid_steps(saliency(reward, x, method), lengths)
    steps = valid_steps(x, lengths)
    names = list(feature_names) if feature_names is not None else [f"x{j}" for j in range(x.shape[-1])]
    check(len(names) == x.shape[-1], f"{len(names)} feature names for {x.shape[-1]} columns")
    importance = np.abs(grads).mean(0) * steps.std(0)
    return {"features": names, "mean": grads.mean(0), "mean_abs": np.abs(grads).mean(0), "std": grads.std(0),
            "positive_frac": (grads > 0).mean(0), "importance": importance,
            "ranking": [names[j] for j in np.argsort(-importance)]}


def saliency_figure(grads: np.ndarray, feature_names: Sequence[str], title: str = "", length: int | None = None):
    """Features × time heatmap of one trajectory's gradients (T, D); diverging colours centred on 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = as_finite(grads, "gradients", ndim=2)
    if length is not None:
        g = g[:length]
    lim = float(np.abs(g).max()) or 1.0
    fig, ax = plt.subplots(figsize=(8, 0.32 * g.shape[1] + 1.4))
    im = ax.imshow(g.T, aspect="auto", cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
    ax.set_yticks(range(g.shape[1]), list(feature_names), fontsize=8)
    ax.set_xlabel("timestep")
    ax.set_title(title or "∂r/∂x", fontsize=10)
    fig.colorbar(im, ax=ax, label="∂r/∂x")
    fig.tight_layout()
    return fig
