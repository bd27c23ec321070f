"""Reward training at size L (324 trajectories x 50 steps, 52,326 pairs): the batched
Bradley-Terry pass against a per-pair Python loop, measured side by side in one run.

    python benchmarks/bench_reward_training.py [--loop-pairs 2000]

The loop is timed over ``--loop-pairs`` pairs and scaled to a full epoch (it is linear in pairs).
"""

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from common import machine
from misreward import teachers
from misreward.data.pairs import all_pairs
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, pair_logits, train_reward


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--loop-pairs", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, t, d = 324, 50, 13
    features = rng.normal(size=(n, t, d)).astype(np.float32)
    rewards = -np.abs(features[..., 8]) - features[..., 11] ** 2
    lab = teachers.label(rewards, all_pairs(n))
    data = PreferenceSet(features, lab.pairs, lab.labels)
    model = RewardModel([f"f{i}" for i in range(d)], (128, 64))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    labels = data.tensors()[3]

    # Per-pair loop (the paper's Algorithm 1): two forward passes and one step per pair.
    feats = torch.as_tensor(features)
    k = min(args.loop_pairs, len(lab.pairs))
    start = time.perf_counter()
    for (i, j), y in zip(lab.pairs[:k], labels[:k]):
        logit = model(feats[j]).sum() - model(feats[i]).sum()
        loss = F.binary_cross_entropy_with_logits(logit, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    loop_epoch = (time.perf_counter() - start) / k * len(lab.pairs)

    # One batched pass (forward + backward) over all pairs.
    start = time.perf_counter()
    reps = 5
    for _ in range(reps):
        loss = F.binary_cross_entropy_with_logits(pair_logits(model, data), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    full_pass = (time.perf_counter() - start) / reps

    # A default-config epoch (minibatches of RewardConfig.batch_pairs pairs).
    cfg = RewardConfig(max_epochs=3, patience=100)
    start = time.perf_counter()
    train_reward(data, data, [f"f{i}" for i in range(d)], cfg, seed=0)
    epoch = (time.perf_counter() - start) / 3  # includes the validation pass

    print(f"machine: {machine()}")
    print(f"pairs: {len(lab.pairs)} (size L), torch threads: {torch.get_num_threads()}")
    print(f"per-pair loop, one epoch (scaled from {k} pairs): {loop_epoch:8.2f} s")
    print(f"batched, one pass over all pairs:                 {full_pass * 1000:8.1f} ms")
    print(f"batched, one epoch at batch_pairs={cfg.batch_pairs} (+ val pass): {epoch:8.2f} s")
    print(f"ratio per-pair loop / batched full pass: {loop_epoch / full_pass:,.0f}x; / batched epoch: {loop_epoch / epoch:,.0f}x")


if __name__ == "__main__":
    main()
