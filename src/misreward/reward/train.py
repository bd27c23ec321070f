"""Bradley-Terry reward learning.

The loss is the cross-entropy between the label P(second preferred) and
sigmoid(R_second - R_first), minimised by Adam with (coupled) weight decay. After every epoch the
validation loss decides early stopping (``patience``) and the best-validation weights are kept.
How a step picks its pairs:

- ``sampler="pairs"`` (the default): minibatches of ``batch_pairs`` random pairs, each step one
  batched forward pass over the trajectories its pairs touch. At 512 pairs of ~300 trajectories
  that is nearly all of them, so an epoch costs ~80 full passes.
- ``batch_pairs=1`` with that sampler is the paper's Alg. 1, one Adam step per pair. It runs as a
  TorchScript loop with hand-written backprop doing the floating-point operations autograd and
  ``torch.optim.Adam`` do, in the same order, so it gives the plain loop's weights (tested).
- ``sampler="trajectories"``: each step takes every labelled pair among k random trajectories,
  k chosen so that a step holds about ``batch_pairs`` pairs (33 trajectories for 512). An epoch
  has as many steps as with "pairs", but each step's forward pass covers k trajectories instead
  of nearly all. Every pair is in a step's subset with the same probability, so the step's mean
  loss estimates the mean over all pairs without bias.

``folds=K`` (K >= 2) replaces early stopping on ``val``, which is noise when ``val`` has a few
trajectories: K-fold cross-validation over the training trajectories (each fold trained for
``max_epochs``) finds the epoch where the held-out loss pooled over all folds is lowest (or, with
``cv_metric="accuracy"``, the pooled accuracy highest: the loss keeps rising once the logits grow
overconfident while the ranking still improves), and the model then trains on all training pairs
for that many epochs; ``val`` is only reported.

``resume=DIR`` saves the training state (weights, optimiser, random generators, early-stopping
bookkeeping, each finished fold) to ``DIR/training.pt`` at most every ``save_every`` seconds and
after each fit, and a rerun with the same data, config and seed goes on from it: the per-pair L
rewards train for an hour, and a stop then loses the epoch under way and at most ``save_every``
seconds more. A resumed training
ends with the weights of an unbroken one (tested).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import logging
import math
import re
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable, List, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from misreward.artifacts import atomic_file, write_json
from misreward.errors import MisrewardError, check
from misreward.progress import Progress
from misreward.reward.model import RewardModel
from misreward.threads import flushed_denormals, torch_threads
from misreward.validation import RULES, check_fields, check_reward_memory, check_value

log = logging.getLogger("misreward")
SAMPLERS, CV_METRICS = RULES["reward.sampler"].choices, RULES["reward.cv_metric"].choices
TRAINING_FILE, EPOCHS_FILE = "training.pt", "training.json"  # a resumable training's state and its epochs, one record each
SAVE_SECONDS = 60.0
ADDED_FIELDS = ("sampler", "folds", "cv_metric", "output_bias")  # recorded (and hashed) only when not at their defaults


def parse_hidden(value) -> tuple[int, ...]:
    """Hidden layer sizes from ``128,64``, ``128x64``, a list, or ``linear`` / ``none`` (a linear reward)."""
    if isinstance(value, (list, tuple)):
        return tuple(int(v) for v in value)
    text = str(value).strip().lower()
    if text in ("linear", "none"):
        return ()
    try:
        sizes = tuple(int(v) for v in re.split(r"[x,]", text))
    except ValueError:
        raise MisrewardError(f"hidden sizes must look like 128,64 or 128x64 (or 'linear'); got {value!r}") from None
    check(all(s > 0 for s in sizes), f"hidden layer sizes must be positive; got {value!r}")
    return sizes


@dataclass
class RewardConfig:
    hidden: tuple[int, ...] = field(default=(128, 64), metadata={"parse": parse_hidden})
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_pairs: int = 512
    max_epochs: int = 100
    patience: int = 10
    normalize: bool = True  # standardise inputs with the training features' mean and std
    sampler: str = "pairs"  # what a step trains on: random pairs, or all pairs among random trajectories
    folds: int = 0  # >= 2: choose the number of epochs by K-fold cross-validation instead of early stopping
    cv_metric: str = "loss"  # what the folds' pooled held-out curve picks the epochs by: lowest loss or highest accuracy
    output_bias: bool = True  # False: no bias on the output layer (the paper's reward network)

    def record(self) -> dict:
        """The fields as stages record (and hash) them: fields added later only where they differ
        from their defaults, so existing reward stages keep their hashes."""
        defaults = {f.name: f.default for f in fields(self)}
        return {k: v for k, v in asdict(self).items() if k not in ADDED_FIELDS or v != defaults[k]}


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
        check(bool((self.pairs[:, 0] != self.pairs[:, 1]).all()), "a pair joins a trajectory with itself; pairs need two different trajectories")
        check(bool(((self.labels >= 0) & (self.labels <= 1)).all()), "labels must be probabilities in [0, 1]")

    def tensors(self):
        if self._tensors is None:
            t = self.features.shape[1]
            mask = np.arange(t)[None, :] < self.lengths[:, None]
            self._tensors = (torch.as_tensor(self.features, dtype=torch.float32), torch.as_tensor(mask, dtype=torch.float32),
                             torch.as_tensor(self.pairs), torch.as_tensor(self.labels))
        return self._tensors

    def subset(self, index: np.ndarray) -> "PreferenceSet":
        """The trajectories ``index`` and the labelled pairs among them."""
        index = np.asarray(index)
        local = np.full(len(self.features), -1)
        local[index] = np.arange(len(index))
        pairs = local[self.pairs]
        keep = (pairs >= 0).all(1)
        return PreferenceSet(self.features[index], pairs[keep], self.labels[keep], self.lengths[index])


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
    # an exact ratio: a float32 mean puts an accuracy of exactly 0.9 a hair below the verdict's 0.9
    return {"loss": loss, "accuracy": int(correct.sum()) / int(strict.sum()) if strict.any() else float("nan"),
            "n_pairs": int(len(labels))}


def train_reward(train: PreferenceSet, val: PreferenceSet, feature_names: list[str],
                 config: RewardConfig = RewardConfig(), seed: int = 0,
                 init: RewardModel | None = None, resume: Path | None = None,
                 save_every: float = SAVE_SECONDS) -> tuple[RewardModel, dict]:
    """Fit a reward model by Bradley-Terry with Adam + weight decay and early stopping on the
    validation loss (or a cross-validated number of epochs, ``config.folds``); returns the model
    and its metrics.

    :param init: fine-tune a copy of this model (its architecture, weights and input
        standardisation; ``config.hidden``, ``config.normalize`` and ``config.output_bias`` are then
        unused) instead of a freshly initialised one. ``init`` itself is left unchanged.
    :param resume: a folder to save the training state in (every ``save_every`` seconds and after
        each fit) and to go on from, where it holds one of the same data, config, seed and ``init``.
    """
    check_fields(config, "reward")  # lr, weight decay, batch, epochs, patience, sampler, folds: one line before any epoch
    check_value("seed", seed)
    check_folds(config.folds, len(train.features))
    if init is None:
        check_reward_memory(config.hidden, train.features.shape[2], int(train.lengths.sum()))
    saver = TrainingState(resume, _training_key(train, val, config, seed, init), save_every) if resume else None
    with torch_threads(), flushed_denormals():
        model, metrics = _train_reward(train, val, feature_names, config, seed, init, saver)
    diverged = [what for what, bad in (
        (f"train loss {metrics['train_loss']:.3g}", not math.isfinite(metrics["train_loss"])),
        ("non-finite weights", not all(bool(torch.isfinite(p).all()) for p in model.parameters())),
        ("a non-finite validation loss after every epoch", not any(math.isfinite(h["val_loss"]) for h in metrics["history"])))
        if bad]
    check(not diverged, f"reward training diverged ({', '.join(diverged)}) at lr={config.lr:g}; lower --lr (reward.lr); "
                        f"nothing was saved")
    return model, metrics


def check_folds(folds: int, n: int) -> None:
    """Cross-validation needs at least 2 training trajectories per fold's complement: at most ``n`` folds."""
    check(folds <= n, f"reward.folds must be 0 (early stopping on the validation set) or 2..{n} (the training "
                      f"trajectories) to choose the epochs by cross-validation; got {folds} (set by --folds)")


def _train_reward(train, val, feature_names, config, seed, init, saver):
    check(train.features.shape[2] == len(feature_names), f"{len(feature_names)} feature names for {train.features.shape[2]} feature columns")
    check(val.features.shape[2] == train.features.shape[2], "validation and training features have different widths")
    if init is not None:
        check(init.feature_names == list(feature_names),
              f"the initial reward model reads features {init.feature_names} but the data has {list(feature_names)}")
    start = time.time() - (saver.seconds if saver else 0.0)  # a resumed training's seconds include those before the stop
    cv = _cross_validate(train, feature_names, config, seed, init, saver) if config.folds else None
    model, history, best_epoch = _fit(train, val, feature_names, config, seed, init, cv["epochs"] if cv else None,
                                      saver, config.folds)
    train_metrics, val_metrics = evaluate(model, train), evaluate(model, val)
    metrics = {"train_accuracy": train_metrics["accuracy"], "val_accuracy": val_metrics["accuracy"],
               "train_loss": train_metrics["loss"], "val_loss": val_metrics["loss"],
               "epochs": len(history), "best_epoch": best_epoch, "seconds": time.time() - start,
               "n_train_pairs": train_metrics["n_pairs"], "n_val_pairs": val_metrics["n_pairs"], "history": history}
    if cv:
        metrics["cross_validation"] = cv
    return model, metrics


def _fit(train, val, feature_names, config, seed, init, epochs=None, saver=None, fit=0):
    """Train a seeded model; with ``epochs``, exactly that many (the last weights), else up to
    ``max_epochs`` with early stopping (the best-validation weights). ``saver`` keeps its state as
    fit number ``fit`` (a fold's, or the final one) and puts back a saved one.
    -> (model, history, best epoch)"""
    saved = saver.state(fit) if saver else None
    start = None
    if saved:
        try:
            start = _fit_start(train, feature_names, config, seed, init, saved)
        except (KeyError, TypeError, ValueError, IndexError, RuntimeError, AttributeError) as e:  # a state that loaded but does not fit
            log.warning("reward training state %s of fit %d is unusable (%s); training from the start", saver.path, fit,
                        type(e).__name__)
    model, runner, rng, (best, best_state, best_epoch, stale, history, stopped) = (
        start or _fit_start(train, feature_names, config, seed, init, None))  # bad data fails here, in its own words
    n_epochs = epochs or config.max_epochs
    with Progress(n_epochs - len(history), "reward model", "epoch") as bar:
        for epoch in range(len(history) + 1, n_epochs + 1):
            if stopped:
                break
            model.train()
            runner.run(rng)
            val_metrics = evaluate(model, val)
            history.append({"epoch": epoch, "val_loss": val_metrics["loss"], "val_accuracy": val_metrics["accuracy"]})
            bar.update()
            if val_metrics["loss"] < best - 1e-6:
                best, best_state, best_epoch, stale = val_metrics["loss"], copy.deepcopy(model.state_dict()), epoch, 0
            else:
                stale += 1
                stopped = stale >= config.patience and not epochs
            if saver:
                saver.save(fit, {"model": model.state_dict(), "optimizer": runner.state(), "rng": rng.bit_generator.state,
                                 "torch_rng": torch.get_rng_state(), "best": best, "best_state": best_state,
                                 "best_epoch": best_epoch, "stale": stale, "history": history, "stopped": stopped},
                           final=stopped or epoch == n_epochs)
    if epochs:
        best_epoch = epochs
    else:
        model.load_state_dict(best_state)
    model.eval()
    return model, history, best_epoch


def _fit_start(train, feature_names, config, seed, init, saved):
    """A fit's model, epoch runner, generator and early-stopping bookkeeping, fresh or as ``saved``."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = copy.deepcopy(init) if init is not None else _fresh_model(train, feature_names, config)
    if saved:
        model.load_state_dict(saved["model"])
    runner = _epoch_runner(model, train, config)
    state = float("inf"), copy.deepcopy(model.state_dict()), 0, 0, [], False
    if saved:
        runner.load(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(saved["torch_rng"])
        best_state, history = saved["best_state"], saved["history"]
        if not (isinstance(history, list) and all(isinstance(h, dict) and "epoch" in h for h in history)
                and {k: v.shape for k, v in best_state.items()} == {k: v.shape for k, v in model.state_dict().items()}):
            raise ValueError("a saved state of another shape")
        state = (float(saved["best"]), best_state, int(saved["best_epoch"]), int(saved["stale"]), history, bool(saved["stopped"]))
    return model, runner, rng, state


def _cross_validate(train, feature_names, config, seed, init, saver=None) -> dict:
    """K-fold over the training trajectories: each fold trains for ``max_epochs`` on the others and
    records its held-out loss and accuracy after every epoch; the budget is the epoch where the
    curve of ``config.cv_metric``, pooled over the folds' pairs, is best (the earliest such epoch)."""
    n = len(train.features)
    folds = np.array_split(np.random.default_rng(seed).permutation(n), config.folds)
    losses, accuracies, weights = [], [], []
    for k, held in enumerate(folds):
        fold_train, fold_val = train.subset(np.setdiff1d(np.arange(n), held)), train.subset(held)
        check(len(fold_train.pairs) > 0 and len(fold_val.pairs) > 0,
              f"fold {k + 1} of {config.folds} has no labelled pairs to train on or to validate with; use fewer folds")
        _, history, _ = _fit(fold_train, fold_val, feature_names, config, seed, init, config.max_epochs, saver, k)
        losses.append([h["val_loss"] for h in history])
        accuracies.append([h["val_accuracy"] for h in history])
        weights.append(len(fold_val.pairs))
    pooled_loss = np.average(losses, axis=0, weights=weights)
    pooled_accuracy = np.average(np.nan_to_num(accuracies, nan=0.0), axis=0, weights=weights)  # nan: a fold of ties only
    best = np.argmax(pooled_accuracy) if config.cv_metric == "accuracy" else np.argmin(pooled_loss)
    return {"folds": config.folds, "metric": config.cv_metric, "epochs": int(best) + 1,
            "val_loss": pooled_loss.round(6).tolist(), "val_accuracy": pooled_accuracy.round(6).tolist()}


def _fresh_model(train: PreferenceSet, feature_names: list[str], config: RewardConfig) -> RewardModel:
    mean = std = None
    if config.normalize:
        mask = np.arange(train.features.shape[1])[None, :] < train.lengths[:, None]
        steps = train.features[mask]
        mean, std = steps.mean(0), steps.std(0)
        std = np.where(std > 1e-6, std, 1.0)  # constant features (e.g. Reacher's z offset) pass through
    return RewardModel(feature_names, config.hidden, mean, std, output_bias=config.output_bias)


# -- the saved state of a resumable training --------------------------------------------------
def _training_key(train: PreferenceSet, val: PreferenceSet, config: RewardConfig, seed: int, init) -> str:
    """What a saved state must have been trained on to be resumed: a digest of the data, config, seed and start."""
    digest = hashlib.sha256(json.dumps([config.record(), seed], sort_keys=True, default=str).encode())
    for data in (train, val):
        for array in (data.features, data.lengths, data.pairs, data.labels):
            digest.update(np.ascontiguousarray(array).tobytes())
    for tensor in (init.state_dict().values() if init is not None else ()):
        digest.update(tensor.detach().numpy().tobytes())
    return digest.hexdigest()


_STATE_KEYS = {"model", "optimizer", "rng", "torch_rng", "best", "best_state", "best_epoch", "stale", "history", "stopped"}


class TrainingState:
    """A training's state in ``directory/training.pt`` (``torch.load(weights_only=True)``: tensors
    and numbers, never code), one entry per fit, and ``training.json`` beside it, one record per
    saved epoch (what ``stage_bundles`` compares). A state of other data, an older format or a
    damaged file is ignored with a warning (and overwritten): the training starts over."""

    def __init__(self, directory: Path, key: str, every: float = SAVE_SECONDS):
        self.path, self.key, self.every, self._last = Path(directory) / TRAINING_FILE, key, every, time.time()
        self.fits, self.seconds, self._began = {}, 0.0, time.time()
        if self.path.exists():
            self._read()

    def _read(self) -> None:
        try:
            saved = torch.load(self.path, weights_only=True)
            keyed = isinstance(saved, dict) and saved.get("key") == self.key
            ok = (keyed and isinstance(saved.get("fits"), dict)
                  and all(isinstance(k, int) and isinstance(f, dict) and _STATE_KEYS <= f.keys()
                          and isinstance(f["history"], list) for k, f in saved["fits"].items()))
            why = "no training state" if keyed else "of other data, config or seed"
            seconds = float(saved.get("seconds", 0.0)) if ok else 0.0
        except Exception as e:  # noqa: BLE001 - a truncated or crafted file: every failure means start over
            ok, why = False, f"unreadable ({type(e).__name__})"
        if not ok:
            log.warning("reward training state %s is %s; training from the start", self.path, why)
            return
        self.fits, self.seconds = saved["fits"], seconds
        log.info("reward training goes on from %s (%d epochs saved)", self.path, self.n_epochs())

    def n_epochs(self) -> int:
        return sum(len(f["history"]) for f in self.fits.values())

    def state(self, fit: int) -> dict | None:
        return self.fits.get(fit)

    def save(self, fit: int, state: dict, final: bool = False) -> None:
        """Keep fit ``fit``'s state; on disk when ``final`` (its last epoch) or ``every`` seconds have passed."""
        self.fits[fit] = state
        if not (final or time.time() - self._last >= self.every):
            return
        with atomic_file(self.path) as tmp:
            torch.save({"key": self.key, "fits": self.fits, "seconds": self.seconds + time.time() - self._began}, tmp)
        write_json(self.path.parent / EPOCHS_FILE, [{"fit": k, "epoch": h["epoch"]} for k, f in sorted(self.fits.items())
                                                    for h in f["history"]])
        self._last = time.time()


# -- one epoch of updates, per sampler ---------------------------------------------------------
class _Runner(NamedTuple):
    run: Callable[[np.random.Generator], None]  # one epoch
    state: Callable[[], dict]  # the optimiser's state, to go on from
    load: Callable[[dict], None]


def _epoch_runner(model: RewardModel, data: PreferenceSet, config: RewardConfig) -> _Runner:
    if config.sampler == "trajectories":
        return _trajectory_epochs(model, data, config)
    if config.batch_pairs == 1:
        return _per_pair_epochs(model, data, config)
    return _pair_epochs(model, data, config)


def _pair_epochs(model, data, config):
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    labels = data.tensors()[3]

    def run(rng):
        order = torch.as_tensor(rng.permutation(len(labels)))
        for lo in range(0, len(labels), config.batch_pairs):
            idx = order[lo:lo + config.batch_pairs]
            loss = F.binary_cross_entropy_with_logits(pair_logits(model, data, idx), labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return _adam_runner(run, opt)


def _adam_runner(run, opt: torch.optim.Optimizer) -> _Runner:
    return _Runner(run, lambda: {"adam": opt.state_dict()}, lambda state: opt.load_state_dict(state["adam"]))


def _trajectory_epochs(model, data, config):
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True)
    features, mask, _, labels = data.tensors()
    n = len(features)
    density = len(labels) / (n * (n - 1) / 2)  # labelled share of all pairs (teachers may skip some)
    k = min(n, math.ceil((1 + math.sqrt(1 + 8 * config.batch_pairs / density)) / 2))  # k(k-1)/2 * density ~ batch
    steps = math.ceil(len(labels) / config.batch_pairs)  # as many steps an epoch as the "pairs" sampler
    table = _pair_table(data.pairs, n)

    def run(rng):
        for _ in range(steps):
            chosen = torch.as_tensor(rng.choice(n, k, replace=False))
            ids = table[:, chosen[:, None], chosen[None, :]]  # the labelled pairs among them: (copy, first, second)
            _, first, second = (ids >= 0).nonzero(as_tuple=True)
            if not len(first):
                continue
            returns = model.returns(features[chosen], mask[chosen])
            loss = F.binary_cross_entropy_with_logits(returns[second] - returns[first], labels[ids[ids >= 0]])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return _adam_runner(run, opt)


def _pair_table(pairs: np.ndarray, n: int) -> torch.Tensor:
    """(copies, n, n) pair indices, -1 where no pair: entry [c, i, j] is the c-th labelled (i, j)."""
    key = pairs[:, 0] * n + pairs[:, 1]
    order = np.argsort(key, kind="stable")
    _, start, count = np.unique(key[order], return_index=True, return_counts=True)
    copy_of = np.empty(len(key), np.int64)
    copy_of[order] = np.arange(len(key)) - np.repeat(start, count)  # 0 for a pair's first label, 1 for a repeat, ...
    table = np.full((count.max(), n, n), -1, np.int32 if len(key) < 2**31 else np.int64)
    table[copy_of, pairs[:, 0], pairs[:, 1]] = np.arange(len(key))
    return torch.from_numpy(table)


def _per_pair_epochs(model, data, config):
    """Alg. 1's epochs in TorchScript. Parameters and Adam moments live in flat vectors (Adam is
    elementwise, so one update of the concatenation equals one per parameter); the model's
    parameters are refreshed from them after each epoch."""
    params = list(model.parameters())
    flat = nn.utils.parameters_to_vector(params).detach().clone()
    views, at = [], 0
    for p in params:
        views.append(flat[at:at + p.numel()].view_as(p))
        at += p.numel()
    view_of = {id(p): v for p, v in zip(params, views)}
    linears = [m for m in model.net if isinstance(m, nn.Linear)]
    weights = [view_of[id(m.weight)] for m in linears]
    biases = [view_of[id(m.bias)] for m in linears if m.bias is not None]
    slopes = {m.negative_slope for m in model.net if isinstance(m, nn.LeakyReLU)}
    check(len(slopes) <= 1 and len(params) == len(weights) + len(biases), "the per-pair trainer needs an MLP of Linear and LeakyReLU layers")
    slope = slopes.pop() if slopes else 0.0  # unused by a linear model
    features, mask, pairs, labels = data.tensors()
    with torch.no_grad():
        x = ((features - model.mean) / model.std).contiguous()  # the model's own standardisation, once
    # Autograd's batch holds the pair's two trajectories in ascending order (torch.unique).
    ordered, signs = pairs.sort(1).values, torch.where(pairs[:, :1] < pairs[:, 1:], torch.tensor([[-1.0, 1.0]]), torch.tensor([[1.0, -1.0]]))
    exp_avg, exp_avg_sq, state = torch.zeros_like(flat), torch.zeros_like(flat), {"step": 0}

    def run(rng):
        order = torch.as_tensor(rng.permutation(len(labels)))
        state["step"] = _per_pair_script()(x, mask, ordered, signs, labels, order, flat, weights, biases, exp_avg, exp_avg_sq,
                                           state["step"], config.lr, config.weight_decay, slope)
        with torch.no_grad():
            for p, v in zip(params, views):
                p.copy_(v)

    def load(saved):  # the parameters came back with the model's state, before ``flat`` was taken from them
        exp_avg.copy_(saved["exp_avg"])
        exp_avg_sq.copy_(saved["exp_avg_sq"])
        state["step"] = int(saved["step"])
    return _Runner(run, lambda: {"exp_avg": exp_avg.clone(), "exp_avg_sq": exp_avg_sq.clone(), "step": state["step"]}, load)


def _per_pair_epoch(x: Tensor, mask: Tensor, pairs: Tensor, signs: Tensor, labels: Tensor, order: Tensor,
                    flat: Tensor, weights: List[Tensor], biases: List[Tensor], exp_avg: Tensor, exp_avg_sq: Tensor,
                    step: int, lr: float, weight_decay: float, slope: float) -> int:
    """One Adam step per pair in ``order``, updating ``flat`` (which ``weights`` and ``biases`` view)
    in place; returns the step count. Mirrors autograd and torch.optim.Adam op for op."""
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    t, d = x.shape[1], x.shape[2]
    n_layers = len(weights)
    output_bias = len(biases) == n_layers
    for k in range(order.shape[0]):
        p = int(order[k])
        h = x.index_select(0, pairs[p]).reshape(2 * t, d)
        m = mask.index_select(0, pairs[p])
        inputs: List[Tensor] = [h]
        pre: List[Tensor] = []
        for layer in range(n_layers - 1):
            z = torch.addmm(biases[layer], h, weights[layer].t())
            h = F.leaky_relu(z, slope)
            pre.append(z)
            inputs.append(h)
        r = torch.addmm(biases[n_layers - 1], h, weights[n_layers - 1].t()) if output_bias else torch.mm(h, weights[n_layers - 1].t())
        sign = signs[p].unsqueeze(1)
        logit = ((r.reshape(2, t) * m).sum(1) * sign.squeeze(1)).sum()
        g = (m * sign * (torch.sigmoid(logit) - labels[p])).reshape(2 * t, 1)  # dloss / dr
        grads: List[Tensor] = []  # built from the last layer back, bias before weight
        for layer in range(n_layers - 1, -1, -1):
            if layer < n_layers - 1 or output_bias:
                grads.append(g.sum(0))
            grads.append(torch.mm(g.t(), inputs[layer]))
            if layer > 0:
                g = torch.ops.aten.leaky_relu_backward(torch.mm(g, weights[layer]), pre[layer - 1], slope, False)
        grads.reverse()
        grad = torch.cat([gr.reshape(-1) for gr in grads]).add(flat, alpha=weight_decay)
        step += 1
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1 ** float(step)
        bias_correction2 = 1 - beta2 ** float(step)
        denom = (exp_avg_sq.sqrt() / (bias_correction2 ** 0.5)).add_(eps)
        flat.addcdiv_(exp_avg, denom, value=-lr / bias_correction1)
    return step


@functools.cache
def _per_pair_script():
    return torch.jit.script(_per_pair_epoch)  # compiled on first use, not at import
