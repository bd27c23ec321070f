"""Population PPO against SB3's PPO on Itch Scratching, at the task's preset, without a long run.

Three measurements (docs/population.md, "Itch Scratching PPO: what was measured"):

1. ``--part training``: end to end, ``Population.train`` against ``PPO.learn`` from the same
   initial weights and given SB3's random streams (its global torch noise, env seeds and
   minibatch orders, injected as in ``tests/test_population_ppo.py``): rollouts with the 200-step
   time limit inside, then in two pieces the way each backend continues a piece (SB3: save, load,
   reseed, learn on; the population: in memory). Max differences of the policy mean, value and
   log std on 50 probe observations.
2. ``--part update``: the preset's whole update (50 epochs x 150 minibatches of 128) on one real
   Itch rollout of 2400 x 8 steps, both ways with the same minibatch orders, beside a control:
   SB3 against SB3 whose initial weights are moved by float32 rounding (x (1 + 1e-7 u)).
3. ``--part streams``: the random draws the checks above inject, the population's own against
   SB3's: initial-weight singular values, action-noise statistics, distinct episode starts.

    python benchmarks/itch_ppo_parity.py            # all three, ~6 CPU-min
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure

import misreward.policy.population.ppo as ppo_module
from misreward.policy.algorithms import make_env
from misreward.policy.population.common import Member, MemberEnvs, generator, noise
from misreward.policy.population.ppo import PPOSettings, Population
from misreward.tasks.assistive.itch_scratching import ITCH_PPO

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_population_ppo import _copy_into_sb3  # noqa: E402

TASK, N_ENVS = "itch_scratching", ITCH_PPO.get("n_envs", 8)
PRESET = ITCH_PPO["kwargs"]
RNG = np.random.default_rng  # kept: part 1 replaces numpy's with the injected orders


def settings(**changes) -> dict:
    return {**PRESET, **changes}


def outputs(policy, probe: torch.Tensor) -> tuple[np.ndarray, ...]:
    """(action mean, value, log std) of an SB3 policy or a population (member 0) on ``probe``."""
    with torch.no_grad():
        if isinstance(policy, Population):
            agent = policy.agent
            return (agent.actor(probe[None])[0].numpy(), agent.value(probe[None])[0].numpy(),
                    agent.log_std[0].detach().clone().numpy())
        return (policy.policy.get_distribution(probe).distribution.mean.numpy(),
                policy.policy.predict_values(probe)[:, 0].numpy(), policy.policy.log_std.detach().clone().numpy())


def gaps(a, b) -> str:
    return "mean {:.1e}, value {:.1e}, log std {:.1e}".format(*(float(np.abs(x - y).max()) for x, y in zip(a, b)))


def env_seeds(piece: int) -> list[int]:
    return [int(s) for s in np.random.SeedSequence([0, piece, 3]).generate_state(N_ENVS)]  # MemberEnvs' for seed 0


def part_training(n_steps: int, epochs: int) -> None:
    kwargs = settings(n_steps=n_steps, n_epochs=epochs)
    size = n_steps * N_ENVS
    pop = Population(TASK, PPOSettings.from_kwargs(kwargs), [Member(0)], N_ENVS)
    model = PPO("MlpPolicy", make_env(TASK, N_ENVS, 0), seed=0, device="cpu", **kwargs)
    _copy_into_sb3(pop.agent, model.policy)
    model.env._seeds = env_seeds(0)
    orders = [RNG(i).permutation(size) for i in range(3 * epochs)]  # 3 rollouts
    sb3_orders, our_orders = iter(orders), iter([(o % n_steps) * N_ENVS + o // n_steps for o in orders])

    class Orders:
        def permutation(self, n):
            return next(our_orders)

    np.random.permutation = lambda n: next(sb3_orders)
    ppo_module.np.random.default_rng = lambda *a: Orders()
    ppo_module.noise = lambda gens, shape: torch.randn(shape)[None]  # SB3's global stream
    probe = torch.from_numpy(RNG(1).normal(size=(50, pop.obs_dim)).astype(np.float32))
    begun = time.process_time()
    torch.manual_seed(7)
    model.learn(2 * size)
    torch.manual_seed(7)
    pop.train(2 * size)
    rb = model.rollout_buffer
    print(f"training, 2 rollouts of {n_steps} x {N_ENVS}, {epochs} epochs ({int(rb.episode_starts.sum())} timeouts in the "
          f"second): {gaps(outputs(pop, probe), outputs(model, probe))}; bootstrapped rewards "
          f"{np.abs(pop.buffer.data['reward'][:, 0] - rb.rewards).max():.1e}, observations of the second rollout "
          f"{np.abs(pop.buffer.data['obs'][:, 0] - rb.observations.reshape(N_ENVS, n_steps, -1).swapaxes(0, 1)).max():.1e}")
    path = Path("/tmp") / f"itch_ppo_parity_{id(model)}.zip"
    model.save(path)  # SB3's next piece (policy.algorithms.finetune_policy): load, reseed with the seed, learn on
    model = PPO.load(path, env=make_env(TASK, N_ENVS, 0), device="cpu")
    path.unlink()
    model.set_random_seed(0)
    model.env._seeds = env_seeds(1)
    model.learn(size, reset_num_timesteps=False)
    torch.manual_seed(0)
    pop.train(size, piece=1)
    print(f"  + a second piece of one rollout: {gaps(outputs(pop, probe), outputs(model, probe))} "
          f"({time.process_time() - begun:.0f} CPU-s)")
    np.random.permutation, ppo_module.np.random.default_rng = RNG(0).permutation, RNG  # undo the injection
    ppo_module.noise = noise


def part_update(epochs: int) -> None:
    n_steps, size = PRESET["n_steps"], PRESET["n_steps"] * N_ENVS
    kwargs = settings(n_epochs=1)  # SB3: one epoch per train() call, so it can be probed between epochs
    pop = Population(TASK, PPOSettings.from_kwargs(kwargs), [Member(0)], N_ENVS)
    init = {k: v.clone() for k, v in pop.agent.state_dict().items()}
    captured = {}
    real = ppo_module.minibatches
    ppo_module.minibatches = lambda flat, rngs, batch_size: captured.update(flat) or iter(())
    begun = time.process_time()
    pop.train(size)  # one real rollout of the population's own draws; no update
    ppo_module.minibatches = real
    pop.agent.load_state_dict(init)
    data, flat = pop.buffer.data, captured

    def sb3(perturb: bool) -> PPO:
        model = PPO("MlpPolicy", make_env(TASK, N_ENVS, 0), seed=0, device="cpu", **kwargs)
        model.set_logger(configure(None, []))
        _copy_into_sb3(pop.agent, model.policy)
        if perturb:
            g = torch.Generator().manual_seed(1)
            with torch.no_grad():
                for p in model.policy.parameters():
                    p.mul_(1 + 1e-7 * (torch.rand(p.shape, generator=g) * 2 - 1))
        rb = model.rollout_buffer
        for ours, theirs in (("obs", "observations"), ("action", "actions"), ("reward", "rewards"),
                             ("episode_start", "episode_starts"), ("value", "values"), ("log_prob", "log_probs")):
            getattr(rb, theirs)[:] = data[ours][:, 0]
        rb.advantages[:] = flat["advantage"][0].numpy().reshape(n_steps, N_ENVS)
        rb.returns[:] = flat["return"][0].numpy().reshape(n_steps, N_ENVS)
        rb.full, rb.generator_ready, rb.pos = True, False, n_steps
        return model

    models = [sb3(False), sb3(True)]
    probe = flat["obs"][0, RNG(5).permutation(size)[:500]].contiguous()
    start = outputs(pop, probe)
    for epoch in range(1, epochs + 1):
        order = RNG(100 + epoch).permutation(size)
        ours = torch.from_numpy((order % n_steps) * N_ENVS + order // n_steps)
        for i in range(0, size, PRESET["batch_size"]):
            pop.agent.update({k: v[:, ours[i:i + PRESET["batch_size"]]] for k, v in flat.items()})
        for model in models:
            np.random.permutation = lambda n: order
            model.train()
        if epoch in (1, 10, epochs):
            now, theirs, control = outputs(pop, probe), outputs(models[0], probe), outputs(models[1], probe)
            print(f"update, epoch {epoch}: moved from the start: {gaps(now, start)}; population vs SB3: {gaps(now, theirs)}; "
                  f"SB3 vs rounding-moved SB3: {gaps(theirs, control)}")
    np.random.permutation = RNG(0).permutation
    print(f"  ({time.process_time() - begun:.0f} CPU-s)")


def part_streams() -> None:
    kwargs = settings()
    pop = Population(TASK, PPOSettings.from_kwargs(kwargs), [Member(0), Member(1)], N_ENVS)
    model = PPO("MlpPolicy", make_env(TASK, N_ENVS, 0), seed=0, device="cpu", **kwargs)
    linears = lambda seq: [m for m in seq if isinstance(m, torch.nn.Linear)]  # noqa: E731
    theirs = linears(model.policy.mlp_extractor.policy_net) + [model.policy.action_net] + \
        linears(model.policy.mlp_extractor.value_net) + [model.policy.value_net]
    ours = [*zip(pop.agent.actor.weights, pop.agent.actor.biases), *zip(pop.agent.critic.weights, pop.agent.critic.biases)]
    for (w, b), layer in zip(ours, theirs):
        s, t = torch.linalg.svdvals(w[0].detach()), torch.linalg.svdvals(layer.weight.detach())
        print(f"init {tuple(layer.weight.shape)}: singular values population {s.min():.4f}..{s.max():.4f}, SB3 "
              f"{t.min():.4f}..{t.max():.4f}; biases {b.abs().max():.0f} / {layer.bias.abs().max():.0f}")
    print(f"init log std: population {pop.agent.log_std.unique().tolist()}, SB3 {model.policy.log_std.unique().tolist()}")
    gens = [generator(m, 0, 1) for m in (0, 1)]  # members 0 and 1's action noise in piece 0, as Population.train
    eps = torch.stack([noise(gens, (N_ENVS, 7)) for _ in range(PRESET["n_steps"])]).numpy()
    x = eps[:, 0].reshape(len(eps), -1)
    print(f"action noise of a rollout ({x.size} draws): mean {eps.mean():+.4f}, std {eps.std():.4f}, lag-1 autocorrelation "
          f"{np.corrcoef(x[:-1].ravel(), x[1:].ravel())[0, 1]:+.4f}, largest correlation between its {x.shape[1]} env x action "
          f"streams {np.abs(np.corrcoef(x.T) - np.eye(x.shape[1])).max():.3f} (iid: ~{4 / np.sqrt(len(x)):.3f}), "
          f"members 0 and 1 {np.corrcoef(eps[:, 0].ravel(), eps[:, 1].ravel())[0, 1]:+.4f}")
    episodes = PRESET["n_steps"] // 200  # a rollout's episodes per env

    def starts(envs) -> np.ndarray:
        out = []
        for env in envs:
            for _ in range(episodes):
                out.append(np.round(env.unwrapped.target, 6))
                env.reset()  # what the autoreset does
        return np.array(out)

    ours, theirs = [], []
    for piece in range(4):
        envs = MemberEnvs(TASK, [Member(0), Member(1), Member(2)], N_ENVS, piece)
        ours.append(starts(envs.envs.envs))
        envs.close()
        venv = make_env(TASK, N_ENVS, 0)  # what each of SB3's pieces makes: envs seeded seed..seed+7
        venv.reset()
        theirs.append(starts(venv.envs))
        venv.close()
    ours, theirs = np.concatenate(ours), np.concatenate(theirs)
    other = make_env(TASK, N_ENVS, 1)
    other.reset()
    shared = len(theirs[:episodes * N_ENVS]) * 2 - len(np.unique(np.concatenate([theirs[:episodes * N_ENVS], starts(other.envs)]), axis=0))
    print(f"episode starts (itch targets), the first rollout of 4 pieces: population, 3 members: {len(np.unique(ours, axis=0))} "
          f"distinct of {len(ours)}; SB3 seed 0: {len(np.unique(theirs, axis=0))} distinct of {len(theirs)} (every piece repeats "
          f"the first); SB3 seeds 0 and 1 share {shared} of a rollout's {episodes * N_ENVS}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["training", "update", "streams", "all"], default="all")
    parser.add_argument("--n-steps", type=int, default=250, help="rollout length of part 1 (the time limit is 200)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs of part 1")
    parser.add_argument("--update-epochs", type=int, default=PRESET["n_epochs"], help="epochs of part 2 (the preset's 50)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.part in ("training", "all"):
        part_training(args.n_steps, args.epochs)
    if args.part in ("update", "all"):
        part_update(args.update_epochs)
    if args.part in ("streams", "all"):
        part_streams()


if __name__ == "__main__":
    main()
