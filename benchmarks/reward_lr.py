"""Retrain a cached reward stage's model at other learning rates, on the same data, labels, split
and seed as the stage (``pipeline.stages.reward_stage``), and print train / val / test accuracy:

    python benchmarks/reward_lr.py OUT/stages/rewards/HASH --lr 0.01 0.001 [--hidden 256,256,256]
    python benchmarks/reward_lr.py OUT/stages/rewards/HASH --lr 0.01 --denormals 0 1

Used for docs/studies/capacity.md (does a deep per-pair reward underfit because of its step
size?) and docs/reward-learning.md (``--denormals 0 1``: the same training with float32 denormals
kept and flushed, its CPU time, and the largest difference of the two models' outputs on every
train, validation and test trajectory).
"""

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import torch

from misreward import tasks
from misreward.artifacts import read_json
from misreward.data.trajectories import Trajectories
from misreward.pipeline.stages import preference_set
from misreward.reward.train import RewardConfig, evaluate, train_reward

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("reward_stage", type=Path)
    ap.add_argument("--lr", type=float, nargs="+", required=True)
    ap.add_argument("--hidden", help="override the stage's hidden sizes, e.g. 256,256,256")
    ap.add_argument("--denormals", nargs="+", default=[os.environ.get("MISREWARD_FLUSH_DENORMALS", "1")], choices=["0", "1"],
                    help="MISREWARD_FLUSH_DENORMALS for each training: 0 keeps denormals, 1 flushes them")
    args = ap.parse_args()
    cfg = read_json(args.reward_stage / "config.json")["config"]
    dataset = args.reward_stage.parent.parent / "datasets" / cfg["dataset"]
    task = read_json(dataset / "config.json")["config"]["task"]
    columns = tasks.get(task).resolve(cfg["features"])
    splits = {s: Trajectories.load(dataset / f"{s}.npz") for s in ("train", "val", "test")}
    train, _ = preference_set(splits["train"], columns, cfg["teacher"], cfg["seed"])
    val, _ = preference_set(splits["val"], columns, cfg["teacher"], cfg["seed"] + 1)
    test, _ = preference_set(splits["test"], columns, "oracle", 0)
    reward = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg["reward"].items()}
    if args.hidden:
        reward["hidden"] = tuple(int(h) for h in args.hidden.split(","))
    for lr in args.lr:
        outputs = []
        for flush in args.denormals:
            os.environ["MISREWARD_FLUSH_DENORMALS"] = flush
            t = time.process_time()
            model, m = train_reward(train, val, cfg["features"], replace(RewardConfig(**reward), lr=lr), cfg["seed"])
            print(f"hidden {reward['hidden']}, lr {lr:g}, denormals {'flushed' if flush == '1' else 'kept'}: epochs {m['epochs']} "
                  f"(best {m['best_epoch']}), train {m['train_accuracy']:.5f}, val {m['val_accuracy']:.5f}, "
                  f"test {evaluate(model, test)['accuracy']:.5f}, {time.process_time() - t:.1f} CPU s", flush=True)
            with torch.no_grad():
                outputs.append(torch.cat([model(torch.as_tensor(s.features)).flatten() for s in (train, val, test)]))
        if len(outputs) == 2:
            print(f"largest output difference over every trajectory: {(outputs[0] - outputs[1]).abs().max().item():.3g}")
