"""Labelling time for all pairs of 324 trajectories (52,326 pairs, T = 50) per teacher.

    python benchmarks/bench_labelling.py [--repeats 7]

Rewards are synthetic, Reacher-like in scale (returns of a few units); the work does not depend
on the values. Prints the machine and the median / min wall time of ``teachers.label`` per spec,
and of writing + reading the resulting dataset file.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from misreward import teachers
from misreward.data import dataset_file
from misreward.data.pairs import all_pairs
from misreward.data.trajectories import Trajectories
from misreward.teachers.datasets import label_dataset

SPECS = ["oracle", "stochastic:beta=1", "myopic:gamma=0.99", "skip:quantile=0.25", "mistakes:eps=0.1",
         "equal:margin=0.05", "myopic:gamma=0.99+stochastic:beta=1+mistakes:eps=0.1",
         "myopic:gamma=0.99+skip:quantile=0.25+stochastic:beta=1+mistakes:eps=0.1+equal:margin=0.05"]


def timed(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(min(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--n", type=int, default=324)
    parser.add_argument("--horizon", type=int, default=50)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rewards = (-0.1 * np.abs(rng.normal(size=(args.n, args.horizon)))).astype(np.float32)
    pairs = all_pairs(args.n)
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, python {platform.python_version()}, numpy {np.__version__}")
    print(f"load average: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{args.n} trajectories x {args.horizon} steps, {len(pairs):,} pairs, {args.repeats} repeats\n")
    w = max(map(len, SPECS)) + 2
    print(f"{'teacher':{w}s} {'median ms':>10s} {'min ms':>8s}")
    for spec in SPECS:
        med, best = timed(lambda: teachers.label(rewards, pairs, spec, seed=0), args.repeats)
        print(f"{spec:{w}s} {1e3 * med:10.1f} {1e3 * best:8.1f}")
    features = rng.normal(size=(args.n, args.horizon, 26)).astype(np.float32)
    tr = Trajectories(features, rewards, [f"f{i}" for i in range(26)])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "prefs.npz"
        med, best = timed(lambda: dataset_file.save(label_dataset(tr, "stochastic:beta=1", 0)[0], path), 3)
        print(f"\n{'label_dataset + save (26 features, compressed)':{w}s} {1e3 * med:10.1f} {1e3 * best:8.1f}")
        med, best = timed(lambda: dataset_file.load(path), 3)
        print(f"{'load + validate':{w}s} {1e3 * med:10.1f} {1e3 * best:8.1f}")
        print(f"file size: {path.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
