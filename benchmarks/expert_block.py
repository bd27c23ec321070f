"""Measurement: what each Reacher expert puts in the preferences. For an expert preset, its ε = 0
block of the size-L dataset (the expert's own rollouts): true return split into its distance and
torque parts, the median final distance and success; then the shape of the `causal` per-pair
reward learned from that dataset (reward seeds 0-2): how much the last 5 cm pay, how much torque
0.2 on both joints costs, and their ratio, beside the true reward's 0.05, 0.08 and 0.63.

    python benchmarks/expert_block.py ROOT PRESET [PRESET ...]
    python benchmarks/expert_block.py ROOT demo --dataset-seeds 0 --members 10 --lr 0.001

ROOT is a results root (stages are built or reused under ROOT/stages through the pipeline's own
graph, so a root that `misreward run --paper` filled is reused); PRESET is a Reacher preset whose
expert is measured (demo, paper, paper-sb3, ...). Only the expert, the datasets and the `causal`
rewards are built, never PREF or GT. Add `--expert-steps N` to shorten an expert's training.
`--members K` trains K rewards per dataset (reward seeds = the ensemble members' seeds, the same
pairs) and prints the spread of the learned trade-off over them: how much of the spread is the
reward's training, not the data; `--lr` changes the per-pair recipe's learning rate (paper: 0.01).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from reward_shapes import shape  # noqa: E402

from misreward import tasks  # noqa: E402
from misreward.data.trajectories import Trajectories  # noqa: E402
from misreward.pipeline.config import preset  # noqa: E402
from misreward.pipeline.graph import graph  # noqa: E402

ROLES = ("expert", "dataset", "reward")  # an ensemble's members are reward stages; its own stage is not built
LAST_CM, TORQUE = 0.05, 0.2  # the probe's distance and per-joint torque (benchmarks/reward_shapes.py)


def build(root: Path, name: str, expert_steps: int | None, seeds: tuple[int, ...] = (0, 1, 2),
          members: int = 0, lr: float | None = None) -> tuple[list[Path], list[tuple[str, dict]]]:
    """The preset's expert, size-L datasets (``seeds``) and `causal` per-pair rewards (``members``
    per dataset when > 0), built or reused; returns the dataset directories and each reward's stage name and config."""
    overrides = {"size": "L", "seeds": tuple(seeds), "feature_sets": ("causal",), "ensemble.members": members}
    if expert_steps:
        overrides["expert.steps"] = expert_steps
    if lr is not None:
        overrides["reward.lr"] = lr
    g = graph(preset(name, reward_recipe="paper", **overrides))
    stages, dirs = root / "stages", {}
    for level in g.levels():
        for node in level:
            if node.role in ROLES and all(d in dirs for d in node.deps):
                dirs[node.key] = node.run(stages, dirs)
    datasets = [dirs[g.datasets[s]] for s in sorted(g.datasets)]
    rewards = [(dirs[k].name, n.config) for k, n in g.nodes.items() if n.role == "reward"]
    return datasets, rewards


def expert_block(datasets: list[Path]) -> dict:
    """The ε = 0 trajectories of all splits of the datasets, true return by part."""
    spec = tasks.get("reacher")
    diff, torque = spec.resolve("fingertip_minus_target")[:2], spec.resolve("torque")
    parts = [Trajectories.load(d / f"{s}.npz") for d in datasets for s in ("train", "val", "test")]
    t = Trajectories.concatenate(parts)
    t = t.subset(np.flatnonzero(t.source == 0))
    mask = t.mask
    dist = np.linalg.norm(t.features[:, :, diff], axis=2)
    last = t.lengths - 1
    return {"n": len(t), "total": float(t.returns().mean()),
            "distance": float(-(dist * mask).sum(1).mean()),
            "torque": float(-((t.features[:, :, torque] ** 2).sum(2) * mask).sum(1).mean()),
            "final_distance": float(np.median(dist[np.arange(len(t)), last])), "success": float(t.success.mean())}


def trade_off(stages: Path, reward: str) -> tuple[float, float]:
    from reward_shapes import DISTANCES, TORQUES
    by_distance, by_torque = shape(stages, reward)
    pays = by_distance[DISTANCES.index(0.0)] - by_distance[DISTANCES.index(LAST_CM)]
    costs = by_torque[TORQUES.index(0.0)] - by_torque[TORQUES.index(TORQUE)]
    return pays, costs


def near_truth(pays: np.ndarray, costs: np.ndarray, truth: float) -> int:
    """How many learned trade-offs (gain : cost, both terms positive) lie within a factor 2 of the truth's."""
    ok = (pays > 0) & (costs > 0)
    return int((np.abs(np.log(pays[ok] / costs[ok] / truth)) < np.log(2)).sum())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=Path)
    p.add_argument("presets", nargs="+")
    p.add_argument("--expert-steps", type=int)
    p.add_argument("--dataset-seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--members", type=int, default=0, help="rewards per dataset, one seed each (0: one)")
    p.add_argument("--lr", type=float, help="the per-pair reward's learning rate (default: the recipe's)")
    args = p.parse_args()
    print(machine())
    true_pays, true_costs = LAST_CM, 2 * TORQUE ** 2
    print(f"true reward: last 5 cm pay {true_pays:.3f}, torque 0.2 costs {true_costs:.3f}, gain : cost {true_pays / true_costs:.2f}")
    for name in args.presets:
        datasets, rewards = build(args.root, name, args.expert_steps, tuple(args.dataset_seeds), args.members, args.lr)
        b = expert_block(datasets)
        print(f"{name}: ε = 0 block of {b['n']} trajectories: total {b['total']:.2f} = distance {b['distance']:.2f} "
              f"+ torque {b['torque']:.2f}; final distance (median) {b['final_distance']:.3f}; success {b['success']:.2f}")
        rows = []
        for reward, config in rewards:
            pays, costs = trade_off(args.root / "stages", reward)
            rows.append((pays, costs))
            print(f"  causal reward, data seed {config['seed']} member {config.get('member', 0)} ({reward}): "
                  f"last 5 cm pay {pays:.3f}, torque 0.2 costs {costs:.3f}, gain : cost {pays / costs if costs else float('nan'):.2f}")
        if len(rows) > 3:
            pays, costs = np.array(rows).T
            print(f"  over {len(rows)} rewards: pay {np.median(pays):.3f} median [{pays.min():.3f}, {pays.max():.3f}], "
                  f"cost {np.median(costs):.3f} median [{costs.min():.3f}, {costs.max():.3f}], cost < 0 in {(costs < 0).sum()}, "
                  f"gain : cost within a factor 2 of the truth's in {near_truth(pays, costs, true_pays / true_costs)}")


if __name__ == "__main__":
    main()
