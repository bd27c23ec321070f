"""Population SAC against SB3 on Reacher, in one run: the throughput per policy at K = 1, 3, 9 for
each network width (same settings both ways: 4 envs, one update per vector step, batch 256,
learning_starts 1000), then a learning-curve check: the same seeds trained both ways, each final
policy's deterministic true return and success on the same evaluation episodes.

Throughput per policy is env steps per CPU-second of one core, summed over the K policies that
core trains at once (SB3: one), so the speed-up is SB3's CPU time for K policies over the
population's. Rates are per
CPU-second of this process (one torch thread, envs stepped in-process), so that a machine shared
with other jobs still gives comparable figures; wall-clock rates are printed beside.

    python benchmarks/bench_population.py [--updates 1500] [--widths 100 256] [--ks 1 3 9]
                                          [--curve-steps 60000] [--curve-width 100] [--seeds 0 1 2]
"""

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from common import machine
from misreward.evaluation.policy_eval import evaluate_policy, summarize
from misreward.policy.algorithms import DEFAULT_KWARGS, DEFAULT_N_ENVS, RLConfig, policy_fn, train_policy
from misreward.policy.population.sac import Member, PolicyActor, Population, SACSettings

TASK = "reacher"


def kwargs(width: int) -> dict:
    return {"policy_kwargs": {"net_arch": [width, width]}}


def population(width: int, seeds, steps: int) -> Population:
    settings = SACSettings.from_kwargs({**DEFAULT_KWARGS["sac"], **kwargs(width)})
    return Population(TASK, settings, [Member(s) for s in seeds], DEFAULT_N_ENVS["sac"], steps)


def timed(fn) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of ``fn()``."""
    cpu, wall = time.process_time(), time.time()
    fn()
    return time.process_time() - cpu, time.time() - wall


def sb3_rate(width: int, steps: int) -> tuple[float, float]:
    cpu, wall = timed(lambda: train_policy(TASK, RLConfig("sac", steps, kwargs=kwargs(width)), 0, tempfile.mkdtemp(), desc=f"SB3 [{width}]"))
    return steps / cpu, steps / wall


def population_rate(width: int, k: int, steps: int) -> tuple[float, float]:
    cpu, wall = timed(lambda: population(width, range(k), steps).train(steps))  # construction counts, as in SB3's
    return steps / cpu, steps / wall


def evaluate(fn, seed: int, episodes: int) -> dict:
    return summarize(evaluate_policy(TASK, fn, episodes, seed=10_000 + seed))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--updates", type=int, default=1500, help="gradient updates per throughput run")
    ap.add_argument("--widths", type=int, nargs="*", default=[100, 256], help="none: skip the throughput part")
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 3, 9])
    ap.add_argument("--curve-steps", type=int, default=60_000, help="0 skips the learning-curve check")
    ap.add_argument("--curve-width", type=int, default=100)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args()
    print(f"machine: {machine()}", flush=True)
    steps = DEFAULT_KWARGS["sac"]["learning_starts"] + args.updates * DEFAULT_N_ENVS["sac"]
    if args.widths:
        print(f"throughput: Reacher SAC, {steps} env steps per policy ({args.updates} updates), one torch thread", flush=True)
    sb3 = {}
    if args.widths:  # untimed warm-up: first calls (imports, TensorBoard, allocator) would count against SB3
        sb3_rate(args.widths[0], 300), population_rate(args.widths[0], 1, 300)
    for width in args.widths:  # SB3 first, so every population row compares with every width
        sb3[width], wall = sb3_rate(width, steps)
        print(f"  [{width},{width}] SB3          {sb3[width]:6.0f} env steps per CPU-s per policy (wall: {wall:.0f}/s)", flush=True)
    for width in args.widths:
        for k in args.ks:
            rate, wall = population_rate(width, k, steps)
            vs = ", ".join(f"{k * rate / sb3[w]:.1f}x SB3 [{w},{w}]" for w in sorted(sb3))
            print(f"  [{width},{width}] population K={k} {k * rate:6.0f} env steps per CPU-s per policy "
                  f"({rate:.0f} for each of {k} at once; wall: {k * wall:.0f}/s): {vs}", flush=True)
    if not args.curve_steps:
        return
    w = args.curve_width
    print(f"learning curves: Reacher SAC [{w},{w}], {args.curve_steps} steps, true reward, seeds {args.seeds}; "
          f"final deterministic policy on {args.episodes} episodes; each SB3 seed and the population in its own process", flush=True)
    with ProcessPoolExecutor(len(args.seeds) + 1) as pool:
        jobs = {"SB3": [pool.submit(sb3_curve, w, args.curve_steps, [s], args.episodes) for s in args.seeds],
                "population": [pool.submit(population_curve, w, args.curve_steps, args.seeds, args.episodes)]}
        done = {name: [f.result() for f in futures] for name, futures in jobs.items()}
    for name, parts in done.items():
        rows, cpu = [r for part, _ in parts for r in part], sum(c for _, c in parts)
        returns, success = np.array([r["true_return"] for r in rows]), np.array([r["success"] for r in rows])
        per_seed = ", ".join(f"{r:.2f}/{s:.2f}" for r, s in zip(returns, success))
        print(f"  {name:10s} true return {returns.mean():7.2f} ± {returns.std():.2f}, success {success.mean():.2f} "
              f"(per seed return/success: {per_seed}); training {cpu / 60:.1f} CPU-min", flush=True)


def sb3_curve(width: int, steps: int, seeds, episodes: int) -> tuple[list[dict], float]:
    """Each seed trained by SB3: its final policy's evaluation, and the training's CPU seconds."""
    rows, cpu = [], 0.0
    for seed in seeds:
        models = []
        seconds, _ = timed(lambda: models.append(train_policy(TASK, RLConfig("sac", steps, kwargs=kwargs(width)), seed,
                                                              tempfile.mkdtemp(), desc=f"SB3 seed {seed}")[0]))
        rows.append(evaluate(policy_fn(models[0]), seed, episodes))
        cpu += seconds
    return rows, cpu


def population_curve(width: int, steps: int, seeds, episodes: int) -> tuple[list[dict], float]:
    """The seeds trained as one population: each member's evaluation, and the training's CPU seconds."""
    pop = population(width, seeds, steps)
    seconds, _ = timed(lambda: pop.train(steps))
    actors = [PolicyActor(pop.agent.policy_record(i, pop.low, pop.high)) for i in range(len(seeds))]
    return [evaluate(a.policy_fns()[0], seed, episodes) for a, seed in zip(actors, seeds)], seconds

if __name__ == "__main__":
    main()
