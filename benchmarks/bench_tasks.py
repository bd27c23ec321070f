"""Benchmark: stepping speed (env steps/s, one process, uniformly random actions) of every task,
through ``gymnasium.make`` with its TimeLimit, resets included, and the cost of a reset.
Usage:

    python benchmarks/bench_tasks.py [--steps N] [--tasks a,b] [--scripted EPISODES]

``--scripted`` also runs the assistive tasks' scripted experts (feasibility, not RL experts).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco

from common import machine
from misreward import tasks


def bench(name: str, steps: int, seed: int = 0) -> dict:
    env = tasks.make(name)
    env.action_space.seed(seed)
    start = time.perf_counter()
    env.reset(seed=seed)
    resets, reset_time = 1, time.perf_counter() - start
    actions = [env.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            t = time.perf_counter()
            env.reset()
            reset_time += time.perf_counter() - t
            resets += 1
    total = time.perf_counter() - start
    env.close()
    return {"steps_per_s": steps / total, "reset_ms": 1000 * reset_time / resets, "resets": resets}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--tasks", default=",".join(tasks.names()))
    p.add_argument("--scripted", type=int, default=0, metavar="EPISODES")
    args = p.parse_args()
    print(f"machine: {machine()}, MuJoCo {mujoco.__version__}, Gymnasium {gym.__version__}")
    print(f"{'task':16s} {'steps/s':>9s} {'reset ms':>9s}  (random actions, {args.steps} steps, one process)")
    for name in args.tasks.split(","):
        r = bench(name.strip(), args.steps)
        print(f"{name:16s} {r['steps_per_s']:9.0f} {r['reset_ms']:9.2f}")
    if args.scripted:
        from misreward.tasks.assistive import scripted

        for name in scripted.EXPERTS:
            start = time.perf_counter()
            r = scripted.evaluate(name, args.scripted)
            print(f"scripted expert {name}: success {r['success']:.2f}, mean true return "
                  f"{r['mean_return']:.1f} over {r['episodes']} episodes ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
