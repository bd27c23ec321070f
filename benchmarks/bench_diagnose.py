"""Benchmark: wall time of ``misreward diagnose`` on one run at size L (target: under a minute on 2
cores). Usage:

    python benchmarks/bench_diagnose.py [RUN_DIR] [--keep DIR]

With RUN_DIR (root/runs/<name>), times that run. Without, builds a *synthetic* size-L run directory
with the real pipeline's layout: 324 train / 60 val / 60 test Reacher trajectories (a real size-L
dataset stage when one exists, else random actions with ε labels cycled over the paper's 6 levels), 100 "PREF" rollouts of a spinning policy (constant
torque: what a vel_1-confused reward gives) and 100 random "GT" rollouts, and two (128, 64) reward
models (full and causal features, standardised on the data, untrained weights: diagnosis cost does
not depend on the weights).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from misreward import tasks
from misreward.artifacts import read_json, write_json
from misreward.data.rollouts import rollout
from misreward.data.trajectories import Trajectories
from misreward.diagnostics import diagnose_run
from misreward.reward.model import RewardModel

EPSILONS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)


def find_l_dataset(root: Path = Path("/work/exp/stages/datasets")) -> Path | None:
    """A finished Reacher dataset stage with 324 training trajectories (size L), if one exists."""
    for cfg in sorted(root.glob("*/config.json")):
        try:
            c = read_json(cfg)["config"]
            if c["task"] == "reacher" and c["counts"]["train"] == 324 and (cfg.parent / "DONE").exists():
                return cfg.parent
        except (OSError, ValueError, KeyError):
            continue
    return None


def synthetic_run(root: Path, n_train: int = 324, n_eval: int = 100, dataset: Path | None = None) -> Path:
    spec = tasks.get("reacher")
    if dataset is not None:  # real reward-learning data; only rewards and rollouts are synthetic
        ds = dataset
        train = Trajectories.load(ds / "train.npz")
    else:
        ds = root / "stages" / "datasets" / "synthetic"
        ds.mkdir(parents=True)
        splits = {"train": n_train, "val": 60, "test": 60}
        for k, (split, n) in enumerate(splits.items()):
            t = rollout("reacher", None, n, 1.0, seed=k + 1)
            t.source = np.array([EPSILONS[i % len(EPSILONS)] for i in range(n)])
            t.save(ds / f"{split}.npz")
            if split == "train":
                train = t
    spin = lambda obs: np.tile(np.array([1.0, 1.0], np.float32), (len(obs), 1))
    evals = {}
    for name, policy in (("pref", spin), ("gt", None)):
        d = root / "stages" / "evaluations" / name
        d.mkdir(parents=True)
        rollout("reacher", policy, n_eval, 0.0, seed=100 + len(evals)).save(d / "rollouts.npz")
        evals[name] = d
    rows = []
    steps = train.features[train.mask]
    for fs in ("full", "causal"):
        cols = spec.resolve(fs)
        torch.manual_seed(0)
        model = RewardModel([spec.columns[i] for i in cols], (128, 64), steps[:, cols].mean(0), steps[:, cols].std(0) + 1e-6)
        rd = root / "stages" / "rewards" / fs
        model.save(rd)
        rows.append({"feature_set": fs, "seed": 0, "true_pref": float(Trajectories.load(evals["pref"] / "rollouts.npz").returns().mean()),
                     "true_gt": float(Trajectories.load(evals["gt"] / "rollouts.npz").returns().mean()),
                     "stages": {"dataset": str(ds), "reward": str(rd), "pref_eval": str(evals["pref"]), "gt_eval": str(evals["gt"])}})
    run = root / "runs" / "synthetic_L"
    write_json(run / "results.json", {"name": "synthetic_L", "config": {"task": "reacher", "size": "L"}, "rows": rows})
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?", type=Path)
    ap.add_argument("--keep", type=Path, help="build the synthetic run here (kept) instead of a temp dir")
    ap.add_argument("--dataset", type=Path, help="a size-L dataset stage to use as the reward-learning data "
                    "(default: the first under /work/exp/stages/datasets, else random-action rollouts)")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}, torch {torch.__version__} ({torch.get_num_threads()} threads), "
          f"python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.run_dir
        if run_dir is None:
            t = time.perf_counter()
            dataset = args.dataset or find_l_dataset()
            run_dir = synthetic_run(args.keep or Path(tmp), dataset=dataset)
            data = f"real dataset {dataset}" if dataset else "random-action rollouts"
            print(f"built synthetic size-L run (324 train trajectories: {data}; 100 PREF + 100 GT rollouts) "
                  f"in {time.perf_counter() - t:.1f} s: {run_dir}")
        t = time.perf_counter()
        report = diagnose_run(run_dir)
        total = time.perf_counter() - t
        for r in report["rows"]:
            parts = ", ".join(f"{k} {v:.2f}" for k, v in r["timings_s"].items())
            print(f"  {r['feature_set']} seed {r['seed']}: {sum(r['timings_s'].values()):.1f} s ({parts})")
        n = len(report["rows"])
        print(f"diagnose: {total:.1f} s for {n} rows ({total / n:.1f} s per reward); target < 60 s per run")


if __name__ == "__main__":
    main()
