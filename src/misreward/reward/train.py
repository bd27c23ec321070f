"""Bradley-Terry reward learning, vectorised over pairs.

Each step computes the returns of every trajectory in the minibatch with one batched forward
pass; the pairs index into those returns. The loss is the cross-entropy between the label
P(second preferred) and sigmoid(R_second - R_first).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from misreward.errors import check
from misreward.progress import Progress
from misreward.reward.model import RewardModel
from misreward.threads import torch_threads


@dataclass
class RewardConfig:
    hidden: tuple[int, ...] = (128, 64)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_pairs: int = 512
    max_epochs: int = 100
    patience: int = 10
    normalize: bool = True  # standardise inputs with the training features' mean and std


@dataclass
class PreferenceSet:
    """Trajectory features (N, T, D), their lengths, and labelled pairs into them."""

    features: np.ndarray
    pairs: np.ndarray  # (P, 2)
    labels: np.ndarray  # (P,) P(second preferred)
    lengths: np.ndarray | None = None
    _tensors: tuple = field(default=None, repr=False)

    def __post_init__(self):
        n, t, _ = self.features.shape
        self.lengths = np.full(n, t) if self.lengths is None else np.asarray(self.lengths)
        self.pairs = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)
        self.labels = np.asarray(self.labels, dtype=np.float32).reshape(-1)
        check(len(self.pairs) == len(self.labels), f"{len(self.pairs)} pairs but {len(self.labels)} labels")
        check(len(self.pairs) > 0, "no labelled pairs to learn from (did the teacher skip them all?)")
        check(self.pairs.min() >= 0 and self.pairs.max() < n, f"pair indices must lie in [0, {n}); got [{self.pairs.min()}, {self.pairs.max()}]")
        check(bool(((self.labels >= 0) & (self.labels <= 1)).all()), "labels must be probabilities in [0, 1]")

    def tensors(self):
        if self._tensors is None:
            t = self.features.shape[1]
            mask = np.arange(t)[None, :] < self.lengths[:, None]
            self._tensors = (torch.as_tensor(self.features, dtype=torch.float32), torch.as_tensor(mask, dtype=torch.float32),
                             torch.as_tensor(self.pairs), torch.as_tensor(self.labels))
        return self._tensors


def pair_logits(model: RewardModel, data: PreferenceSet, pair_index: torch.Tensor | None = None) -> torch.Tensor:
    """R(second) - R(first) for the chosen pairs, from returns computed once per trajectory."""
    features, mask, pairs, _ = data.tensors()
    if pair_index is not None:
        pairs = pairs[pair_index]
    used, inverse = torch.unique(pairs, return_inverse=True)
    returns = model.returns(features[used], mask[used])
    return returns[inverse[:, 1]] - returns[inverse[:, 0]]


@torch.no_grad()
def evaluate(model: RewardModel, data: PreferenceSet) -> dict:
    """Cross-entropy and accuracy (over pairs with a strict preference) of a model on a set."""
    model.eval()
    logits = pair_logits(model, data)
    labels = data.tensors()[3]
    loss = F.binary_cross_entropy_with_logits(logits, labels).item()
    strict = labels != 0.5
    correct = ((logits > 0) == (labels > 0.5))[strict]
    return {"loss": loss, "accuracy": correct.float().mean().item() if strict.any() else float("nan"),
            "n_pairs": int(len(labels))}


def train_reward(train: PreferenceSet, val: PreferenceSet, feature_names: list[str],
                 config: RewardConfig = RewardConfig(), seed: int = 0,
                 init: RewardModel | None = None) -> tuple[RewardModel, dict]:
    """Fit a reward model by Bradley-Terry with Adam + weight decay and early stopping on the
    validation loss; returns the best-validation model and its metrics.

    :param init: fine-tune a copy of this model (its architecture, weights and input
        standardisation; ``config.hidden`` and ``config.normalize`` are then unused) instead of
        a freshly initialised one. ``init`` itself is left unchanged.
    """
    with torch_threads():
        return _train_reward(train, val, feature_names, config, seed, init)


def _train_reward(train, val, feature_names, config, seed, init):
    check(train.features.shape[2] == len(feature_names), f"{len(feature_names)} feature names for {train.features.shape[2]} feature columns")
    check(val.features.shape[2] == train.features.shape[2], "validation and training features have different widths")
    if init is not None:
        check(init.feature_names == list(feature_names),
              f"the initial reward model reads features {init.feature_names} but the data has {list(feature_names)}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = copy.deepcopy(init) if init is not None else _fresh_model(train, feature_names, config)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    labels = train.tensors()[3]
    n_pairs = len(labels)
    best, best_state, best_epoch, stale, history = float("inf"), copy.deepcopy(model.state_dict()), 0, 0, []
    start = time.time()
    with Progress(config.max_epochs, "reward model", "epoch") as bar:
        for epoch in range(1, config.max_epochs + 1):
            model.train()
            order = torch.as_tensor(rng.permutation(n_pairs))
            for lo in range(0, n_pairs, config.batch_pairs):
                idx = order[lo:lo + config.batch_pairs]
                loss = F.binary_cross_entropy_with_logits(pair_logits(model, train, idx), labels[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
            val_metrics = evaluate(model, val)
            history.append({"epoch": epoch, "val_loss": val_metrics["loss"], "val_accuracy": val_metrics["accuracy"]})
            bar.update()
            if val_metrics["loss"] < best - 1e-6:
                best, best_state, best_epoch, stale = val_metrics["loss"], copy.deepcopy(model.state_dict()), epoch, 0
            else:
                stale += 1
                if stale >= config.patience:
                    break
    model.load_state_dict(best_state)
    model.eval()
    train_metrics, val_metrics = evaluate(model, train), evaluate(model, val)
    metrics = {"train_accuracy": train_metrics["accuracy"], "val_accuracy": val_metrics["accuracy"],
               "train_loss": train_metrics["loss"], "val_loss": val_metrics["loss"],
               "epochs": epoch, "best_epoch": best_epoch, "seconds": time.time() - start,
               "n_train_pairs": n_pairs, "n_val_pairs": val_metrics["n_pairs"], "history": history}
    return model, metrics


def _fresh_model(train: PreferenceSet, feature_names: list[str], config: RewardConfig) -> RewardModel:
    mean = std = None
    if config.normalize:
        mask = np.arange(train.features.shape[1])[None, :] < train.lengths[:, None]
        steps = train.features[mask]
        mean, std = steps.mean(0), steps.std(0)
        std = np.where(std > 1e-6, std, 1.0)  # constant features (e.g. Reacher's z offset) pass through
    return RewardModel(feature_names, config.hidden, mean, std)
