"""Model selection at small data: early stopping on the held-out validation trajectories (today)
against longer budgets and a number of epochs chosen by K-fold cross-validation over the training
trajectories (by the folds' pooled held-out loss or accuracy).

    python benchmarks/small_data.py [--task reacher] [--sizes S,M,L] [--seeds 0,1,2]
                                    [--selections today,long,cv-loss,cv-accuracy,cv-accuracy-long]

Each run is ``train_on_arrays`` as ``misreward reward train`` does it (10 % of the trajectories held
out, so 4 at size S), scored on all pairs of 60 other trajectories; the split differs per seed.
Data: ``reward_data`` (noise-injected scripted controllers).
"""

import argparse
import tempfile
import time

import numpy as np

import reward_data
from common import machine
from misreward.data.pairs import size_to_count
from misreward.reward.arrays import eval_on_arrays, train_on_arrays
from misreward.reward.train import RewardConfig

SELECTIONS = {
    "today": ("early stopping on val (≤ 100 epochs, patience 10)", {}),
    "long": ("early stopping on val, ≤ 500 epochs, patience 50", {"max_epochs": 500, "patience": 50}),
    "cv-loss": ("5-fold budget by pooled held-out loss", {"folds": 5}),
    "cv-accuracy": ("5-fold budget by pooled held-out accuracy", {"folds": 5, "cv_metric": "accuracy"}),
    "cv-accuracy-long": ("5-fold budget by pooled held-out accuracy, ≤ 300 epochs",
                         {"folds": 5, "cv_metric": "accuracy", "max_epochs": 300}),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="reacher", choices=reward_data.TASKS)
    ap.add_argument("--sizes", default="S,M,L")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--selections", default="today,cv-loss")
    ap.add_argument("--sampler", default="pairs")
    args = ap.parse_args()
    test = reward_data.dataset(args.task, 60, 1)
    print(f"machine: {machine()}; task {args.task}, sampler {args.sampler}")
    print("| size | selection | test acc (mean ± sd) | per seed | epochs | CPU s per model |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes.split(","):
        pool = reward_data.dataset(args.task, size_to_count(size), 0)
        for key in args.selections.split(","):
            name, settings = SELECTIONS[key]
            config = RewardConfig(sampler=args.sampler, **settings)
            acc, epochs, cpu = [], [], time.process_time()
            for seed in map(int, args.seeds.split(",")):
                with tempfile.TemporaryDirectory() as out:
                    m = train_on_arrays(pool.features, pool.rewards, out, 0.1, seed, config)
                    acc.append(eval_on_arrays(out, test.features, test.rewards)["accuracy"])
                    epochs.append(m["best_epoch"])
            print(f"| {size} | {name} | {np.mean(acc):.3f} ± {np.std(acc):.3f} | {' '.join(f'{a:.3f}' for a in acc)} "
                  f"| {' '.join(map(str, epochs))} | {(time.process_time() - cpu) / len(acc):.1f} |", flush=True)


if __name__ == "__main__":
    main()
