"""Measurement: why a Feeding reward pays its PREF's steps and not the scripted ``spoon_press``
(docs/studies/noise.md, 2026-12-18). Prints the learned reward per step on PREF's, GT's and the
press's steps; the change in PREF's when one feature block is replaced by the press's mean; and
the reward as contact force is scaled on both. Usage:

    python benchmarks/press_attribution.py REWARD_STAGE PREF_EVAL_STAGE GT_EVAL_STAGE

The stages are a study row's ``stages`` entries ``reward``, ``pref_eval`` and ``gt_eval``.
"""

from __future__ import annotations

import sys

import numpy as np

from misreward import tasks
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.behaviours import rollout_behaviour
from misreward.reward import external
from misreward.tasks.behaviours import get


def steps(traj: Trajectories, cols) -> np.ndarray:
    return traj.features[traj.mask][:, cols].astype(np.float32)


def main(reward_dir: str, pref_eval: str, gt_eval: str) -> None:
    spec = tasks.get("feeding")
    model = external.load(reward_dir)
    cols, names = spec.resolve(model.feature_names), list(model.feature_names)
    pref, gt = (steps(Trajectories.load(f"{d}/rollouts.npz"), cols) for d in (pref_eval, gt_eval))
    press = steps(rollout_behaviour(spec, get("feeding")["spoon_press"], 5, 0), cols)
    reward = lambda x: float(model.predict(x).mean())  # noqa: E731
    print(f"learned reward per step: PREF {reward(pref):+.3f}, GT {reward(gt):+.3f}, spoon_press {reward(press):+.3f}")
    blocks: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        head, _, tail = n.rpartition("_")
        blocks.setdefault(head if tail.isdigit() else n, []).append(i)
    print("\none block of PREF's steps set to the press's mean: change in PREF's reward per step")
    changes = []
    for block, idx in blocks.items():
        x = pref.copy()
        x[:, idx] = press[:, idx].mean(0)
        changes.append((reward(x) - reward(pref), block))
    for change, block in sorted(changes):
        print(f"  {block:28s} {change:+.3f}")
    force = names.index("spoon_force_on_human")
    print("\ncontact force scaled by k: reward per step on PREF's | the press's steps")
    for k in (0, 0.5, 1, 1.5, 2, 3):
        x, y = pref.copy(), press.copy()
        x[:, force] *= k
        y[:, force] *= k
        print(f"  k = {k:<4} {reward(x):+.3f} | {reward(y):+.3f}")
    y = press.copy()
    y[:, force] *= pref[:, force].mean() / press[:, force].mean()
    print(f"press with its force rescaled to PREF's mean: {reward(y):+.3f}")
    q = lambda x: np.round(np.quantile(x[:, force], [0.1, 0.5, 0.9]), 1)  # noqa: E731
    print(f"force per step, 10/50/90 % quantiles: PREF {q(pref)}, press {q(press)}")


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
