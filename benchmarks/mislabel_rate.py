"""Mislabel rate of the stochastic teacher (beta = 1) over all training pairs of a dataset stage:
the number behind the paper's Table "Percentage of Mislabeled Data Provided by a Stochastic User"
(Reacher: 2.726 % for M, 2.870 % for L).

    python benchmarks/mislabel_rate.py STAGE_DIR [STAGE_DIR ...] [--seeds 0 1 2] [--beta 1]
    python benchmarks/mislabel_rate.py /work/exp/stages/datasets/*/

A stage dir holds ``train.npz`` (a saved ``misreward.data.trajectories.Trajectories``) and
``config.json``. Prints, per dir, the sampled rate for each seed (the pipeline labels the train
split with its own seed) and the expected rate mean over pairs of sigmoid(-beta |R_A - R_B|)
over pairs with a strict preference, which does not depend on the seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from misreward import teachers
from misreward.data.pairs import SIZES, all_pairs
from misreward.data.trajectories import Trajectories


def expected_rate(returns: np.ndarray, pairs: np.ndarray, beta: float) -> float:
    gap = np.abs(returns[pairs[:, 1]] - returns[pairs[:, 0]])
    gap = gap[gap > 0]  # the oracle ties the rest; the mislabel rate excludes them
    return float(np.mean(np.exp(-np.logaddexp(0.0, beta * gap))))


def report(stage: Path, seeds: list[int], beta: float) -> dict:
    train = Trajectories.load(stage / "train.npz")
    config = {}
    if (stage / "config.json").exists():
        config = json.loads((stage / "config.json").read_text()).get("config", {})
    n = len(train)
    size = next((k for k, v in SIZES.items() if v == n), str(n))
    pairs = all_pairs(n)
    spec = f"stochastic:beta={beta:g}"
    rates = [teachers.label(train.rewards, pairs, spec, seed, train.lengths).mislabel_rate for seed in seeds]
    return {"stage": str(stage), "task": config.get("task"), "dataset_seed": config.get("seed"), "size": size,
            "n_trajectories": n, "n_pairs": len(pairs), "teacher": spec,
            "mislabel_rate_by_seed": dict(zip(seeds, rates)), "mislabel_rate_mean": float(np.mean(rates)),
            "expected_rate": expected_rate(train.returns().astype(np.float64), pairs, beta)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stages", nargs="+", type=Path, help="dataset stage directories (each with train.npz)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--beta", type=float, default=1.0)
    args = parser.parse_args()
    for stage in args.stages:
        if not (stage / "train.npz").exists():
            print(f"{stage}: no train.npz (unfinished stage?), skipped")
            continue
        r = report(stage, args.seeds, args.beta)
        by_seed = ", ".join(f"seed {s}: {100 * v:.3f}%" for s, v in r["mislabel_rate_by_seed"].items())
        print(f"{r['stage']}: task {r['task']}, size {r['size']} ({r['n_trajectories']} trajectories, "
              f"{r['n_pairs']:,} pairs), dataset seed {r['dataset_seed']}")
        print(f"  {r['teacher']} mislabel rate {100 * r['mislabel_rate_mean']:.3f}% ({by_seed}); "
              f"expected {100 * r['expected_rate']:.3f}%")


if __name__ == "__main__":
    main()
