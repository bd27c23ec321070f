"""Measurement: every finished piece of chunked Reacher policy stages (``RLConfig.chunk_steps``),
evaluated on the evaluation stages' start states with mean and with sampled actions: true return,
success, and the return under the stage's own learned reward. Usage:

    python benchmarks/eval_pieces.py STAGES_ROOT POLICY_HASH [POLICY_HASH ...] [--episodes 50]
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import torch

from misreward import tasks
from misreward.evaluation.policy_eval import evaluate_policy, learned_returns
from misreward.policy.algorithms import load_policy, policy_fn
from misreward.reward.model import RewardModel


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("stages", type=Path)
    p.add_argument("policies", nargs="+")
    p.add_argument("--episodes", type=int, default=50)
    args = p.parse_args()
    spec = tasks.get("reacher")
    for h in args.policies:
        found = glob.glob(f"{args.stages}/policies/{h}/config.json") + glob.glob(f"{args.stages}/policies/.{h}.tmp-*/config.json")
        reward = json.load(open(found[0]))["config"]["reward"]
        model = RewardModel.load(args.stages / "rewards" / reward) if reward else None
        pieces = sorted(glob.glob(f"{args.stages}/policies/{h}/pieces/piece_*.pt") +
                        glob.glob(f"{args.stages}/policies/.{h}.pieces/piece_*.pt"))
        for piece in pieces:
            policy, cells = load_policy(piece), []
            for deterministic in (True, False):
                torch.manual_seed(10_000)  # as evaluation stages of seed 0 do
                t = evaluate_policy("reacher", policy_fn(policy, deterministic), args.episodes, seed=10_000)
                learned = learned_returns(model, t, spec.resolve(model.feature_names)).mean() if model else float("nan")
                cells.append(f"{'mean' if deterministic else 'sampled'}: true {t.returns().mean():7.2f} "
                             f"success {t.success.mean():.2f} learned {learned:7.2f}")
            print(h, Path(piece).name, " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
