"""Reward training end to end, today's trainer beside the fast ones, on the same data and seed.

    python benchmarks/bench_reward_training.py [--tasks reacher,feeding] [--size L] [--seed 0]
        [--per-pair-epochs 25] [--loop-pairs 1000]

Data: ``reward_data`` (noise-injected scripted controllers; Feeding's is cached after its first
build, ~6 min). Each row is ``train_on_arrays`` (oracle labels of all pairs, 10 % of the
trajectories held out for validation, training, saving), the path of ``misreward reward train``,
then the test accuracy on all pairs of 60 other trajectories. Wall and CPU seconds are both
shown: on a machine shared with other jobs the CPU time is what the same run costs alone.

- ``pairs`` is today's default: 512-pair minibatches, early stopping on validation loss.
- ``trajectories`` is the same recipe with each step on all pairs among 33 random trajectories.
- ``per-pair`` is the paper's recipe (batch_pairs=1, lr 0.01, raw inputs): the compiled loop for
  ``--per-pair-epochs`` epochs (0 skips it), and the plain autograd loop (one nn.Module forward,
  ``backward`` and ``Adam.step`` per pair: the trainer before the compiled loop) timed on
  ``--loop-pairs`` pairs and scaled to an epoch.
"""

import argparse
import os
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F

import reward_data
from common import machine
from misreward.data.pairs import all_pairs, size_to_count
from misreward.reward.arrays import eval_on_arrays, train_on_arrays
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, pair_logits
from misreward.teachers import label
from misreward.threads import torch_threads

PER_PAIR = RewardConfig(batch_pairs=1, lr=0.01, normalize=False)
FAST = RewardConfig(sampler="trajectories", batch_pairs=2048, lr=4e-3)  # 65 trajectories (2,080 pairs) a step


def run(features, rewards, test, config, seed):
    with tempfile.TemporaryDirectory() as out:
        wall, cpu = time.perf_counter(), time.process_time()
        m = train_on_arrays(features, rewards, out, 0.1, seed, config)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        acc = eval_on_arrays(out, test.features, test.rewards)["accuracy"]
    return {"wall": wall, "cpu": cpu, "epochs": m["epochs"], "best": m["best_epoch"], "val": m["val_accuracy"],
            "test": acc, "pairs": m["n_train_pairs"]}


def plain_loop_epoch(features, rewards, seed, n_pairs):
    """Seconds (wall, CPU) of one per-pair epoch of the plain autograd loop, scaled from ``n_pairs``."""
    lab = label(rewards, all_pairs(len(rewards)))
    data = PreferenceSet(features, lab.pairs, lab.labels)
    torch.manual_seed(seed)
    model = RewardModel([f"f{i}" for i in range(features.shape[2])], PER_PAIR.hidden)
    opt = torch.optim.Adam(model.parameters(), lr=PER_PAIR.lr, weight_decay=PER_PAIR.weight_decay)
    labels = data.tensors()[3]
    order = torch.as_tensor(np.random.default_rng(seed).permutation(len(labels))[:n_pairs])
    wall, cpu = time.perf_counter(), time.process_time()
    for k in order:
        loss = F.binary_cross_entropy_with_logits(pair_logits(model, data, k[None]), labels[k[None]])
        opt.zero_grad()
        loss.backward()
        opt.step()
    scale = len(labels) / len(order)
    return (time.perf_counter() - wall) * scale, (time.process_time() - cpu) * scale


def per_pair_floor(t, d, hidden, n_pairs):
    """(GFLOP an epoch of the per-pair recipe, the GFLOP/s of MKL on its largest matmul here): every
    step multiplies the 2T rows of a pair through each layer forward, for the weight gradients,
    and (but the first layer) for the input gradients."""
    dims = [d, *hidden, 1]
    macs = 2 * t * sum(a * b * (3 if i else 2) for i, (a, b) in enumerate(zip(dims, dims[1:])))
    x, w, out = torch.randn(2 * t, max(hidden)), torch.randn(max(hidden), min(hidden)), torch.empty(2 * t, min(hidden))
    reps = 20_000
    cpu = time.process_time()
    for _ in range(reps):
        torch.mm(x, w, out=out)
    rate = 2 * x.numel() * w.shape[1] * reps / (time.process_time() - cpu) / 1e9
    return 2 * macs * n_pairs / 1e9, rate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reacher,feeding")
    ap.add_argument("--size", default="L")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-pair-epochs", type=int, default=25)
    ap.add_argument("--loop-pairs", type=int, default=1000)
    args = ap.parse_args()
    n = size_to_count(args.size)
    print(f"machine: {machine()}; torch threads: {os.environ.get('MISREWARD_TORCH_THREADS', 1)} (MISREWARD_TORCH_THREADS)")
    print("| task | size | trainer | train pairs | wall s | CPU s | epochs (best) | val acc | test acc |")
    print("|---|---|---|---|---|---|---|---|---|")
    for task in args.tasks.split(","):
        pool, test = reward_data.dataset(task, n, args.seed), reward_data.dataset(task, 60, 1)
        rows = {"pairs (today's default)": RewardConfig(), "trajectories, 512 pairs a step": RewardConfig(sampler="trajectories"),
                "trajectories, 2048 pairs a step, lr 4e-3": FAST}
        if args.per_pair_epochs:
            rows[f"per-pair, compiled, {args.per_pair_epochs} epochs max"] = replace(PER_PAIR, max_epochs=args.per_pair_epochs)
        for name, config in rows.items():
            r = run(pool.features, pool.rewards, test, config, args.seed)
            print(f"| {task} | {args.size} | {name} | {r['pairs']:,} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['epochs']} ({r['best']}) "
                  f"| {r['val']:.3f} | {r['test']:.3f} |", flush=True)
            if name.startswith("per-pair"):
                per_epoch = r["cpu"] / r["epochs"]
        if args.per_pair_epochs and args.loop_pairs:
            train_idx = np.random.default_rng(args.seed).permutation(len(pool))[max(2, round(0.1 * len(pool))):]
            with torch_threads():  # the trainers' threads (MISREWARD_TORCH_THREADS, default 1)
                wall, cpu = plain_loop_epoch(pool.features[train_idx], pool.rewards[train_idx], args.seed, args.loop_pairs)
                gflop, rate = per_pair_floor(pool.features.shape[1], pool.features.shape[2], PER_PAIR.hidden,
                                             len(train_idx) * (len(train_idx) - 1) // 2)
            print(f"| {task} | {args.size} | per-pair, plain autograd loop, one epoch (scaled from {args.loop_pairs:,} pairs) | | {wall:.1f} | {cpu:.1f} "
                  f"| | | |", flush=True)
            print(f"\n{task} per-pair: compiled {per_epoch:.1f} CPU s an epoch, plain loop {cpu:.1f} ({cpu / per_epoch:.1f}x); "
                  f"{gflop:.0f} GFLOP an epoch, {gflop / rate:.2f} s at the {rate:.0f} GFLOP/s of one core's MKL matmul here "
                  f"(the floor without Python or TorchScript overhead)\n", flush=True)


if __name__ == "__main__":
    main()
