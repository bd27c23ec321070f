"""Validate the pre-RL probe: does its score rank learned rewards by how badly RL on them goes?

    python benchmarks/probe_validation.py RUN_DIR [RUN_DIR ...]

For every (feature set, seed) row of the given runs (e.g. Reacher ``full`` vs ``causal``, several
seeds), computes the probe score from the reward and its training data only (no RL), and the
realised misidentification: the true-return gap GT − PREF of the policies the run trained. Prints
the Spearman rank correlation of score vs gap (+1: the probe orders rewards exactly as RL would punish
them), next to two other pre-RL predictors: EPIC distance on the reward-learning data, and the test
preference error 1 − test accuracy.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from misreward import tasks
from misreward.artifacts import read_json
from misreward.data.trajectories import Trajectories
from misreward.diagnostics import SelectColumns, epic_distance, feature_reward, probe, transitions
from misreward.diagnostics._util import spearman
from misreward.threads import torch_threads
from misreward.diagnostics.run import action_bounds, action_columns
from misreward.errors import check
from misreward.reward.model import RewardModel


def evaluate_rows(run_dirs: list[Path], seed: int = 0) -> list[dict]:
    out = []
    for run_dir in run_dirs:
        path = Path(run_dir) / "results.json"
        check(path.exists(), f"no results.json in {run_dir}; pass run directories (root/runs/<name>)")
        results = read_json(path)
        spec = tasks.get(results["config"]["task"])
        acts = action_columns(spec)
        bounds = action_bounds(spec, acts)
        for row in results["rows"]:
            model = RewardModel.load(Path(row["stages"]["reward"]))
            learned = SelectColumns(model, spec.resolve(model.feature_names), spec.dim)
            train = Trajectories.load(Path(row["stages"]["dataset"]) / "train.npz")
            with torch_threads(1):
                p = probe(learned, spec.true_reward, train.features, train.lengths, spec.columns, bounds=bounds, seed=seed)
            epic = epic_distance(feature_reward(spec.true_reward, acts, spec.dim), feature_reward(learned, acts, spec.dim),
                                 *transitions(train.features, train.lengths, acts), bootstrap=0, seed=seed).distance
            out.append({"run": Path(run_dir).name, "feature_set": row["feature_set"], "seed": row["seed"],
                        "gap": row["true_gt"] - row["true_pref"], "probe": p["score"], "epic_train": epic,
                        "test_error": 1.0 - row.get("test_acc", np.nan), "verdict": p["verdict"]})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="+", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the rows and correlations here")
    args = ap.parse_args()
    rows = evaluate_rows(args.run_dirs, args.seed)
    print(f"{'run':<14} {'features':<10} {'seed':>4} {'gap GT-PREF':>11} {'probe':>7} {'EPIC':>6} {'test err':>8}  verdict")
    for r in rows:
        print(f"{r['run']:<14} {r['feature_set']:<10} {r['seed']:>4} {r['gap']:>11.2f} {r['probe']:>7.2f} "
              f"{r['epic_train']:>6.3f} {r['test_error']:>8.3f}  {r['verdict']}")
    gap = np.array([r["gap"] for r in rows])
    corr = {k: spearman([r[k] for r in rows], gap) for k in ("probe", "epic_train", "test_error")}
    print(f"Spearman with the gap over {len(rows)} rewards: probe {corr['probe']:+.2f}, "
          f"EPIC(reward learning) {corr['epic_train']:+.2f}, test error {corr['test_error']:+.2f}")
    if len(rows) < 4:
        print("(fewer than 4 rewards: a rank correlation this small is anecdotal)")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "spearman": corr}, indent=2))


if __name__ == "__main__":
    main()
