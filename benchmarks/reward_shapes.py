"""Measurement: the per-step shape of learned Reacher rewards in the two causal quantities, next to
the true reward (−d − |a|²). Real near-target training steps (d < 3 cm) are moved to a distance d
(torque 0), and, at the distance found, given torque a on both joints. Usage:

    python benchmarks/reward_shapes.py STAGES_ROOT REWARD_HASH [REWARD_HASH ...]

STAGES_ROOT is a results root's ``stages`` directory; each reward stage's own training set is used.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from misreward import tasks
from misreward.artifacts import read_json
from misreward.data.trajectories import Trajectories
from misreward.reward.model import RewardModel

DISTANCES = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2)
TORQUES = (0.0, 0.2, 0.5, 1.0)


def shape(stages: Path, reward: str) -> tuple[list[float], list[float]]:
    spec = tasks.get("reacher")
    diff, torque = spec.resolve("fingertip_minus_target")[:2], spec.resolve("torque")
    dataset = read_json(stages / "rewards" / reward / "config.json")["config"]["dataset"]
    data = Trajectories.load(stages / "datasets" / dataset / "train.npz")
    steps = data.features[data.mask.astype(bool)]
    base = steps[np.linalg.norm(steps[:, diff], axis=1) < 0.03][:200].copy()
    base[:, torque] = 0
    unit = base[:, diff] / np.linalg.norm(base[:, diff], axis=1, keepdims=True)
    model = RewardModel.load(stages / "rewards" / reward)
    cols = spec.resolve(model.feature_names)
    by_distance, by_torque = [], []
    for d in DISTANCES:
        x = base.copy()
        x[:, diff] = unit * d
        by_distance.append(float(model.predict(x[:, cols]).mean()))
    for a in TORQUES:
        x = base.copy()
        x[:, torque] = a
        by_torque.append(float(model.predict(x[:, cols]).mean()))
    return by_distance, by_torque


def main() -> None:
    stages = Path(sys.argv[1])
    print("distance (m):", " ".join(f"{d:6.2f}" for d in DISTANCES), "| torque:", " ".join(f"{a:6.1f}" for a in TORQUES))
    print(f"{'true':12s}", " ".join(f"{-d:6.3f}" for d in DISTANCES), "|", " ".join(f"{-2 * a * a:6.2f}" for a in TORQUES))
    for reward in sys.argv[2:]:
        by_distance, by_torque = shape(stages, reward)
        print(f"{reward:12s}", " ".join(f"{r:6.3f}" for r in by_distance), "|", " ".join(f"{r:6.2f}" for r in by_torque))


if __name__ == "__main__":
    main()
