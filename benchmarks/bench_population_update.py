"""Three costs inside a population SAC step, each measured side by side in one run:

    python benchmarks/bench_population_update.py

- replay sampling (``ReplayBuffer.sample``, batch 256 per member, Reacher's 13-dim observations)
  from a 10k-transition buffer and from a full 1M one, at K = 3 and 9;
- ``PopulationSAC.update`` ([100, 100], batch 256) with torch's default Adam and with
  ``fused=True`` for its three optimisers (best of 6 rounds of 100 updates, rounds interleaved);
- with ``--pieces``: ``PopulationSAC.update`` resumed from trained Reacher members (three
  ``piece_NNN.pt`` of population SAC stages, e.g. ``misreward run --paper``'s
  ``stages/policies/*/pieces/piece_003.pt``), with and without ``flushed_denormals``: CPU ms per
  update (median of 10 interleaved rounds of 50), the share of denormal Adam moments, and whether
  the weights stay bit for bit the same.

    python benchmarks/bench_population_update.py              # sampling and fused Adam
    python benchmarks/bench_population_update.py --pieces P1 P2 P3   # denormals only
"""

import argparse
import copy
import time

import numpy as np
import torch

from common import machine
from misreward import tasks
from misreward.policy.population.common import generator
from misreward.policy.population.sac import PopulationSAC, ReplayBuffer, SACSettings
from misreward.threads import flushed_denormals


def sampling_ms(k: int, size: int, n: int = 300) -> float:
    buffer = ReplayBuffer(k, size, 13, 2)
    buffer.size = size
    for value in buffer.data.values():
        value[:] = np.random.default_rng(0).random(value.shape, np.float32)
    rngs = [np.random.default_rng(i) for i in range(k)]
    buffer.sample(rngs, 256)
    t = time.perf_counter()
    for _ in range(n):
        buffer.sample(rngs, 256)
    return (time.perf_counter() - t) / n * 1e3


def agent(k: int, fused: bool) -> PopulationSAC:
    a = PopulationSAC(list(range(k)), 13, 2, SACSettings(learning_rate=3e-3, net_arch=(100, 100)))
    if fused:
        a.optimizers = {name: torch.optim.Adam(opt.param_groups[0]["params"], lr=3e-3, fused=True)
                        for name, opt in a.optimizers.items()}
    return a


def update_ms(k: int) -> dict[bool, float]:
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.rand(k, 256, 13, generator=g), "next_obs": torch.rand(k, 256, 13, generator=g),
             "action": torch.rand(k, 256, 2, generator=g) * 2 - 1, "reward": torch.rand(k, 256, generator=g),
             "done": torch.zeros(k, 256)}
    gens = [generator(i, 0, 1) for i in range(k)]
    agents, best = {f: agent(k, f) for f in (False, True)}, {False: float("inf"), True: float("inf")}
    for _ in range(6):
        for fused, a in agents.items():
            for _ in range(20):
                a.update(batch, gens)
            t = time.perf_counter()
            for _ in range(100):
                a.update(batch, gens)
            best[fused] = min(best[fused], (time.perf_counter() - t) / 100 * 1e3)
    return best


def reacher_batches(k: int, obs_dim: int, n: int) -> list[dict[str, torch.Tensor]]:
    """Batches of Reacher states from random actions, so dead units stay dead as in training."""
    env, obs = tasks.make("reacher"), []
    o, _ = env.reset(seed=0)
    for _ in range(4000):
        o2, _, term, trunc, _ = env.step(env.action_space.sample())
        obs.append(o)
        o = env.reset()[0] if term or trunc else o2
    obs, g = torch.tensor(np.array(obs), dtype=torch.float32)[:, :obs_dim], torch.Generator().manual_seed(0)
    batches = []
    for _ in range(n):
        idx = torch.randint(0, len(obs) - 1, (k, 256), generator=g)
        batches.append({"obs": obs[idx], "next_obs": obs[idx + 1], "action": torch.rand(k, 256, 2, generator=g) * 2 - 1,
                        "reward": -torch.rand(k, 256, generator=g), "done": torch.zeros(k, 256)})
    return batches


def denormals(pieces: list[str]) -> None:
    states = [torch.load(p, weights_only=True)["agent"] for p in pieces]
    obs_dim, width = states[0]["actor.weights.0"].shape[1:]
    moments = [v for s in states for name, v in s.items() if name.endswith(("exp_avg", "exp_avg_sq"))]
    tiny = sum(((m != 0) & (m.abs() < torch.finfo(torch.float32).tiny)).sum().item() for m in moments)
    agents = {}
    for flush in (False, True):
        agents[flush] = PopulationSAC(list(range(len(states))), obs_dim, 2, SACSettings(learning_rate=3e-3, net_arch=(width, width)))
        agents[flush].load_members(copy.deepcopy(states))
    batches, gens = reacher_batches(len(states), obs_dim, 50), {f: [generator(i, 0, 1) for i in range(len(states))] for f in agents}
    cpu = {False: [], True: []}
    for _ in range(10):
        for flush, a in agents.items():
            t = time.process_time()
            for b in batches:
                if flush:
                    with flushed_denormals():
                        a.update(b, gens[flush])
                else:
                    a.update(b, gens[flush])
            cpu[flush].append((time.process_time() - t) / len(batches) * 1e3)
    same = all(torch.equal(x, y) for x, y in zip(agents[False].parameters(), agents[True].parameters()))
    plain, flushed = np.median(cpu[False]), np.median(cpu[True])
    print(f"\nresumed from {len(states)} trained members ({pieces[0]} ...): {tiny / sum(m.numel() for m in moments):.1%} of "
          f"Adam moments denormal")
    print("| update | CPU ms (median of 10 x 50) |\n|---|---|")
    print(f"| plain | {plain:.2f} |\n| flushed_denormals | {flushed:.2f} ({plain / flushed:.2f}x) |")
    print(f"weights bit for bit the same after {10 * len(batches)} updates: {same}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--pieces", nargs="+", help="piece_NNN.pt files of trained population SAC members (same task and width)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {machine()}; one torch thread")
    if args.pieces:  # only this measurement
        denormals(args.pieces)
        raise SystemExit
    print("| K | sample, 10k buffer (ms) | sample, 1M buffer (ms) | update, Adam (ms) | update, fused Adam (ms) |")
    print("|---|---|---|---|---|")
    for k in (3, 9):
        u = update_ms(k)
        print(f"| {k} | {sampling_ms(k, 10_000):.3f} | {sampling_ms(k, 1_000_000):.3f} | {u[False]:.2f} | {u[True]:.2f} |")
