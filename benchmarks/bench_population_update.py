"""Two costs inside a population SAC step, each measured side by side in one run:

    python benchmarks/bench_population_update.py

- replay sampling (``ReplayBuffer.sample``, batch 256 per member, Reacher's 13-dim observations)
  from a 10k-transition buffer and from a full 1M one, at K = 3 and 9;
- ``PopulationSAC.update`` ([100, 100], batch 256) with torch's default Adam and with
  ``fused=True`` for its three optimisers (best of 6 rounds of 100 updates, rounds interleaved).
"""

import time

import numpy as np
import torch

from common import machine
from misreward.policy.population.common import generator
from misreward.policy.population.sac import PopulationSAC, ReplayBuffer, SACSettings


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


if __name__ == "__main__":
    torch.set_num_threads(1)
    print(f"machine: {machine()}; one torch thread")
    print("| K | sample, 10k buffer (ms) | sample, 1M buffer (ms) | update, Adam (ms) | update, fused Adam (ms) |")
    print("|---|---|---|---|---|")
    for k in (3, 9):
        u = update_ms(k)
        print(f"| {k} | {sampling_ms(k, 10_000):.3f} | {sampling_ms(k, 1_000_000):.3f} | {u[False]:.2f} | {u[True]:.2f} |")
