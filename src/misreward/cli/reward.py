"""``misreward reward train`` and ``misreward reward eval`` on plain NumPy files."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from misreward.cli import directory
from misreward.output import print_json
from misreward.overrides import apply
from misreward.reward.arrays import (SMALL_SPLIT, eval_on_arrays, load_array, read_feature_names, small_data_selection,
                                    train_on_arrays)
from misreward.reward.train import CV_METRICS, SAMPLERS, RewardConfig
from misreward.validation import check_fields, check_reward_memory, check_value


# flag -> RewardConfig field; the store_true flags switch a default True off
_REWARD_FLAGS = {"hidden": "hidden", "lr": "lr", "weight_decay": "weight_decay", "batch_pairs": "batch_pairs",
                 "max_epochs": "max_epochs", "patience": "patience", "sampler": "sampler", "folds": "folds",
                 "cv_metric": "cv_metric"}
_REWARD_SWITCHES = {"no_normalize": "normalize", "no_output_bias": "output_bias"}


def add_reward_options(p, flags: tuple[str, ...] | None = None) -> None:
    """The reward-model flags (all, or the named ``flags``) of ``reward train``, ``run`` and ``demo``;
    one left unset keeps the config's own value."""
    d = RewardConfig()
    options = {
        "--hidden": dict(help=f"hidden layer sizes, e.g. 128,64; 'linear' for none (default {','.join(map(str, d.hidden))})"),
        "--lr": dict(type=float, help=f"reward learning rate (default {d.lr:g})"),
        "--weight-decay": dict(type=float, help=f"reward optimiser's weight decay (default {d.weight_decay:g})"),
        "--batch-pairs": dict(type=int, help=f"pairs per reward-learning step (1: the paper's per-pair SGD; default {d.batch_pairs})"),
        "--max-epochs": dict(type=int, help=f"most epochs of reward training (default {d.max_epochs})"),
        "--patience": dict(type=int, help=f"epochs without a better validation loss before early stopping (default {d.patience})"),
        "--no-normalize": dict(action="store_true", help="do not standardise the reward model's inputs"),
        "--sampler": dict(choices=SAMPLERS, help="a step trains on random pairs, or on all pairs among random trajectories "
                                                 "(several times faster)"),
        "--folds": dict(type=_folds, default="auto",
                        help="K >= 2: choose the epochs by K-fold cross-validation; 0: early stopping on the validation "
                             f"split; auto (default): 5 folds by held-out accuracy when the split holds fewer than "
                             f"{SMALL_SPLIT} trajectories, else early stopping"),
        "--cv-metric": dict(choices=CV_METRICS, help="with --folds K: pick the epochs by the folds' lowest held-out loss "
                                                     "(default) or highest held-out accuracy (what --folds auto uses)"),
        "--no-output-bias": dict(action="store_true", help="no bias on the output layer (the paper's network)"),
    }
    for flag, kwargs in options.items():
        if flags is None or flag in flags:
            p.add_argument(flag, **kwargs)


def _folds(text: str):
    try:
        return "auto" if text == "auto" else int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"takes auto, 0 or a number of folds >= 2; got {text!r}") from None


def reward_settings(args) -> dict:
    """The reward flags given, as RewardConfig fields (``misreward.overrides`` paths under ``reward``)."""
    given = {field: getattr(args, flag) for flag, field in _REWARD_FLAGS.items() if getattr(args, flag, None) not in (None, "auto")}
    return {**given, **{field: False for flag, field in _REWARD_SWITCHES.items() if getattr(args, flag, False)}}


def reward_config(args) -> RewardConfig:
    config = apply(RewardConfig(), reward_settings(args))
    check_fields(config, "reward")
    check_reward_memory(config.hidden)  # its weights alone, before the data gives the input width
    return config


def _train(args) -> None:
    config = reward_config(args)  # every setting before reading any data
    check_value("seed", args.seed)
    check_value("val_frac", args.val_frac)
    features, rewards = load_array(args.features, "features"), load_array(args.rewards, "rewards")
    names = read_feature_names(args.feature_names, features.shape[-1]) if features.ndim == 3 else None
    if args.folds == "auto" and features.ndim == 3:
        config = small_data_selection(config, len(features), args.val_frac)
        if args.cv_metric and config.folds:
            config = replace(config, cv_metric=args.cv_metric)
    metrics = train_on_arrays(features, rewards, args.out, args.val_frac, args.seed, config, names, args.teacher)
    print_json({k: v for k, v in metrics.items() if k not in ("history", "val_trajectories")})


def _eval(args) -> None:
    print_json(eval_on_arrays(args.model, load_array(args.features, "features"), load_array(args.rewards, "rewards")))


def add_commands(sub) -> None:
    p = sub.add_parser("reward", help="train or score a reward model on NumPy arrays")
    rsub = p.add_subparsers(dest="reward_command", required=True)
    t = rsub.add_parser("train", help="learn a reward from all pairs of (N, T, D) features and (N, T) true rewards")
    t.add_argument("--features", type=Path, required=True, help="(N, T, D) .npy of per-step features of N trajectories")
    t.add_argument("--rewards", type=Path, required=True, help="(N, T) .npy of per-step true rewards (zeros on padding)")
    t.add_argument("--out", type=directory, required=True, help="model directory to write (model and metrics)")
    t.add_argument("--val-frac", type=float, default=0.1, help="fraction of trajectories held out for validation (default 0.1)")
    t.add_argument("--seed", type=int, default=0, help="seed of the split, the teacher and the training (default 0)")
    t.add_argument("--feature-names", type=Path, help="text file, one feature name per line")
    t.add_argument("--teacher", default="oracle", help="teacher spec labelling the pairs (default oracle)")
    add_reward_options(t)
    t.set_defaults(func=_train)
    e = rsub.add_parser("eval", help="preference accuracy of a saved model on all pairs of another dataset")
    e.add_argument("--model", type=Path, required=True, help="a model directory from 'misreward reward train' (or a rewards stage)")
    e.add_argument("--features", type=Path, required=True, help="(N, T, D) .npy of per-step features, the columns the model was trained on")
    e.add_argument("--rewards", type=Path, required=True, help="(N, T) .npy of per-step true rewards that label the pairs")
    e.set_defaults(func=_eval)
