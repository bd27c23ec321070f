"""Three costs inside a population SAC step, and population PPO's Adam, each measured side by side
in one run:

    python benchmarks/bench_population_update.py

- replay sampling (``ReplayBuffer.sample``, batch 256 per member, Reacher's 13-dim observations)
  from a 10k-transition buffer and from a full 1M one, at K = 3 and 9;
- ``PopulationSAC.update`` ([100, 100], batch 256) with torch's default Adam and with
  ``fused=True`` for its three optimisers (best of 6 rounds of 100 updates, rounds interleaved);
- ``PopulationPPO.update`` (Feeding's sizes: 25-dim observations, 7 actions, [100, 100], batch
  128) with ``fused=True`` Adam against ``foreach=True`` (ours), at K = 1 and 3, and whether member
  0 of a short Feeding run (two rollouts of 64 x 4 steps, 3 epochs) ends bit for bit the same at
  K = 1, 2 and 3 with each (fused Adam's rounding depends on the tensor's length, so on K);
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
from misreward.policy.population.common import Member, generator
from misreward.policy.population.ppo import Population as PPOPopulation
from misreward.policy.population.ppo import PopulationPPO, PPOSettings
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
    return best_ms({f: agent(k, f) for f in (False, True)}, lambda a: a.update(batch, gens))


def best_ms(agents: dict, step) -> dict:
    """ms per ``step(agent)`` for each agent: the best of 6 rounds of 100 (after 20 warm-up steps),
    rounds interleaved so that load changes hit every agent alike."""
    best = {key: float("inf") for key in agents}
    for _ in range(6):
        for key, a in agents.items():
            for _ in range(20):
                step(a)
            t = time.perf_counter()
            for _ in range(100):
                step(a)
            best[key] = min(best[key], (time.perf_counter() - t) / 100 * 1e3)
    return best


def ppo_adam(agent: PopulationPPO, fused: bool) -> PopulationPPO:
    kind = {"fused": True} if fused else {"foreach": True}
    agent.optimizers = {"policy": torch.optim.Adam(agent.parameters(), lr=5e-5, eps=1e-5, **kind)}
    return agent


def ppo_update_ms(k: int) -> dict[bool, float]:
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(k, 128, 25, generator=g), "action": torch.randn(k, 128, 7, generator=g),
             "log_prob": torch.randn(k, 128, generator=g) - 9, "advantage": torch.randn(k, 128, generator=g),
             "return": torch.randn(k, 128, generator=g)}
    settings = PPOSettings.from_kwargs({"policy_kwargs": {"net_arch": [100, 100]}})
    agents = {f: ppo_adam(PopulationPPO(list(range(k)), 25, 7, settings), f) for f in (False, True)}
    return best_ms(agents, lambda a: a.update(batch))


def ppo_member_zero(k: int, fused: bool) -> dict[str, torch.Tensor]:
    settings = PPOSettings.from_kwargs({"n_steps": 64, "batch_size": 128, "n_epochs": 3,
                                        "policy_kwargs": {"net_arch": [100, 100]}})
    population = PPOPopulation("feeding", settings, [Member(i) for i in range(k)], 4)
    ppo_adam(population.agent, fused)
    population.train(512)
    return population.agent.member_state(0)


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
    print("\n| PPO, K | update, foreach Adam (ms) | update, fused Adam (ms) | fused / foreach |\n|---|---|---|---|")
    for k in (1, 3):
        u = ppo_update_ms(k)
        print(f"| {k} | {u[False]:.2f} | {u[True]:.2f} | {u[True] / u[False]:.2f} |")
    for fused in (False, True):
        states = [ppo_member_zero(k, fused) for k in (1, 2, 3)]
        gaps = [max((states[0][n] - s[n]).abs().max().item() for n in s) for s in states[1:]]
        print(f"{'fused' if fused else 'foreach'} Adam: member 0 after 512 Feeding steps, largest |difference| "
              f"from K = 1 at K = 2, 3: {gaps[0]:.3g}, {gaps[1]:.3g}")
