"""SAC for a population: K policies of one task trained together as one batched network.

Read top to bottom: the settings (SB3's names and defaults, so a config means the same on either
backend), the population agent (actor, twin critics, targets, entropy coefficients, each with a
population axis), its replay buffer, and the training loop over one gymnasium vector env of all
members' environments. Members share the task, the algorithm and its settings; each has its own
seed (initial weights, exploration noise, replay sampling, env seeds), environments, replay buffer
and reward (the true one or a learned ``RewardFn``). The update follows SB3's SAC step for step
(``PopulationSAC.update``; tests/test_population_sac.py compares the two to 1e-5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from misreward.errors import check
from misreward.policy.population.batched import BatchedMLP, PopulationAgent, rows
from misreward.policy.population.common import (Member, MemberEnvs, MemberPolicy, box_space, check_integers, generator,
                                                layer_widths, noise, split_kwargs)
from misreward.threads import flushed_denormals, torch_threads

LOG_STD_MIN, LOG_STD_MAX = -20, 2  # SB3's clamp
POLICY_FORMAT = "misreward.population_sac"


@dataclass
class SACSettings:
    """The SB3 SAC keyword arguments this trainer understands, with SB3's defaults."""

    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1  # vector steps between updates
    gradient_steps: int = 1
    net_arch: tuple[int, ...] = (256, 256)  # actor and critics alike

    @staticmethod
    def from_kwargs(kwargs: dict) -> "SACSettings":
        kwargs, policy_kwargs = split_kwargs(SACSettings, "SAC", kwargs, {"net_arch"})
        arch = layer_widths(policy_kwargs.get("net_arch", (256, 256)), "SAC (one list for actor and critics)")
        check_integers(kwargs, ("train_freq", "gradient_steps", "batch_size", "buffer_size"), "SAC")
        check(isinstance(kwargs.get("learning_starts", 0), int), f"SAC setting learning_starts must be an integer here; "
                                                                f"got {kwargs.get('learning_starts')!r}")
        return SACSettings(**kwargs, net_arch=arch)


class PopulationSAC(PopulationAgent):
    """Actor (M=K), twin critics and their targets (M=2K: member k owns rows 2k, 2k+1) and the
    log entropy coefficients (K,), with one Adam each for actor, critics and coefficients."""

    def __init__(self, seeds: Sequence[int], obs_dim: int, act_dim: int, settings: SACSettings):
        super().__init__()
        self.k, self.act_dim, self.settings = len(seeds), act_dim, settings
        gens = [generator(s, 0) for s in seeds]
        self.actor = BatchedMLP([obs_dim, *settings.net_arch, 2 * act_dim], gens)  # mean and log std
        twins = [g for g in gens for _ in range(2)]
        self.critic = BatchedMLP([obs_dim + act_dim, *settings.net_arch, 1], twins)
        self.critic_target = BatchedMLP(self.critic.sizes, twins)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.nn.Parameter(torch.zeros(self.k))  # SB3: ent_coef 'auto', starting at 1
        self.target_entropy = -float(act_dim)
        lr = settings.learning_rate
        self.optimizers = {"actor": torch.optim.Adam(self.actor.parameters(), lr=lr),
                           "critic": torch.optim.Adam(self.critic.parameters(), lr=lr),
                           "alpha": torch.optim.Adam([self.log_alpha], lr=lr)}

    # -- acting --------------------------------------------------------------------------------
    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Squashed-Gaussian actions in [-1, 1] (M, B, A) and their log-probabilities (M, B)."""
        mean, log_std = self.actor(obs).split(self.act_dim, dim=-1)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        u = mean + log_std.exp() * noise
        action = torch.tanh(u)
        # from the noise itself: SB3's (u - mean) / std cancels in float32 where std << |mean|
        gaussian = (-0.5 * noise**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        return action, gaussian - torch.log(1 - action**2 + 1e-6).sum(-1)  # SB3's tanh correction

    def q(self, critic: BatchedMLP, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Both critics of every member: (K, B, ·) -> (K, 2, B)."""
        x = torch.cat([obs, action], -1).repeat_interleave(2, dim=0)
        return critic(x).view(self.k, 2, -1)

    # -- one gradient step of every member ------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor], generators: Sequence[torch.Generator]) -> None:
        """SB3's SAC step: entropy coefficient, critics, actor, then Polyak targets. Every loss is
        a sum over members of that member's mean loss, so each member's gradient is its own. The
        critics' target and the actor's loss take α from before its step, as SB3's do
        (tests/test_population_sac.py)."""
        s, (_, b, _) = self.settings, batch["obs"].shape
        pi, log_prob = self.sample(batch["obs"], noise(generators, (b, self.act_dim)))
        alpha = self.log_alpha.detach().exp()[:, None]
        alpha_loss = -(self.log_alpha[:, None] * (log_prob + self.target_entropy).detach()).mean(1).sum()
        self._step("alpha", alpha_loss)
        with torch.no_grad():
            next_pi, next_log_prob = self.sample(batch["next_obs"], noise(generators, (b, self.act_dim)))
            next_q = self.q(self.critic_target, batch["next_obs"], next_pi).min(1).values - alpha * next_log_prob
            target = batch["reward"] + (1 - batch["done"]) * s.gamma * next_q
        q = self.q(self.critic, batch["obs"], batch["action"])
        self._step("critic", 0.5 * ((q - target[:, None]) ** 2).mean(2).sum())
        self.critic.requires_grad_(False)  # the actor's loss needs no critic gradients
        actor_loss = (alpha * log_prob - self.q(self.critic, batch["obs"], pi).min(1).values).mean(1).sum()
        self.critic.requires_grad_(True)
        self._step("actor", actor_loss)
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), s.tau)

    def _step(self, name: str, loss: torch.Tensor) -> None:
        opt = self.optimizers[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # -- a member's share of the state, for pieces and for its own stage ------------------------
    def _parts(self):
        for prefix, module, r, opt in (("actor", self.actor, 1, "actor"), ("critic", self.critic, 2, "critic"),
                                       ("critic_target", self.critic_target, 2, None)):
            for name, p in module.named_parameters():
                yield f"{prefix}.{name}", p, r, opt
        yield "log_alpha", self.log_alpha, 1, "alpha"

    def policy_record(self, i: int, low: np.ndarray, high: np.ndarray) -> dict:
        """What ``PolicyActor`` needs: member ``i``'s actor and the action bounds."""
        return {"format": POLICY_FORMAT, "sizes": self.actor.sizes, "actor": rows(self.actor.state_dict(), i, i + 1),
                "low": torch.as_tensor(low), "high": torch.as_tensor(high)}  # tensors: loadable with weights_only


class ReplayBuffer:
    """A ring buffer per member, stored as (K, capacity, ·) arrays; timeouts are not terminal
    (SB3's ``handle_timeout_termination``), so ``done`` is termination only."""

    def __init__(self, k: int, capacity: int, obs_dim: int, act_dim: int):
        self.capacity, self.pos, self.size = capacity, 0, 0
        self.data = {"obs": np.zeros((k, capacity, obs_dim), np.float32), "next_obs": np.zeros((k, capacity, obs_dim), np.float32),
                     "action": np.zeros((k, capacity, act_dim), np.float32), "reward": np.zeros((k, capacity), np.float32),
                     "done": np.zeros((k, capacity), np.float32)}

    def add(self, **step: np.ndarray) -> None:
        """One vector step: each array (K, n_envs, ·)."""
        n = next(iter(step.values())).shape[1]
        idx = (self.pos + np.arange(n)) % self.capacity
        for key, value in step.items():
            self.data[key][:, idx] = value
        self.pos, self.size = (self.pos + n) % self.capacity, min(self.size + n, self.capacity)

    def sample(self, rngs: Sequence[np.random.Generator], batch: int) -> dict[str, torch.Tensor]:
        idx = np.stack([rng.integers(0, self.size, batch) for rng in rngs])
        member = np.arange(len(rngs))[:, None]
        return {key: torch.from_numpy(value[member, idx]) for key, value in self.data.items()}

    def member_state(self, i: int) -> dict[str, np.ndarray]:
        return {"pos": np.array(self.pos), "size": np.array(self.size), **{k: v[i, :self.size] for k, v in self.data.items()}}

    def load_members(self, states: Sequence[dict[str, np.ndarray]]) -> None:
        self.pos, self.size = int(states[0]["pos"]), int(states[0]["size"])
        for key, value in self.data.items():
            value[:, :self.size] = np.stack([s[key] for s in states])


@dataclass
class Population:
    """The population's training state: agent, buffers, step counter, and finished episodes."""

    task: str
    settings: SACSettings
    members: list[Member]
    n_envs: int
    total_steps: int  # per member, over all pieces (sizes the replay buffer like SB3's never-full one)
    num_timesteps: int = 0  # env steps per member so far
    agent: PopulationSAC = field(init=False)
    buffer: ReplayBuffer = field(init=False)
    stats: list[dict[str, float]] = field(init=False, default_factory=list)  # none recorded yet (PPO's: its ``stats``)

    def __post_init__(self):
        self.obs_dim, self.low, self.high = box_space(self.task, "SAC")
        act_dim = len(self.low)
        self.agent = PopulationSAC([m.seed for m in self.members], self.obs_dim, act_dim, self.settings)
        capacity = min(self.settings.buffer_size, self.total_steps + self.n_envs)
        self.buffer = ReplayBuffer(len(self.members), capacity, self.obs_dim, act_dim)

    def train(self, steps: int, piece: int = 0, progress: Callable[[int], None] | None = None) -> list[list]:
        """``steps`` more env steps per member (whole vector steps), on fresh environments.

        All randomness of the piece comes from (member seed, ``piece``): envs reset with seeds from
        it, noise and replay sampling draw from generators seeded by it; so a piece continued from a
        saved state is the same as in an unbroken run, and a member trains as it would alone.
        Returns each member's finished episodes as [num_timesteps, true return, success]."""
        with torch_threads():
            return self._train(steps, piece, progress)

    def _train(self, steps: int, piece: int, progress: Callable[[int], None] | None) -> list[list]:
        s, n = self.settings, self.n_envs
        gens = [generator(m.seed, piece, 1) for m in self.members]
        rngs = [np.random.default_rng([m.seed, piece, 2]) for m in self.members]
        envs = MemberEnvs(self.task, self.members, n, piece)
        for t in range(-(-steps // n)):
            obs = envs.obs
            if self.num_timesteps < s.learning_starts:  # SB3: uniform random actions first
                action = np.stack([rng.uniform(-1, 1, (n, len(self.low))) for rng in rngs]).astype(np.float32)
            else:
                with torch.no_grad():
                    action = self.agent.sample(torch.from_numpy(obs), noise(gens, (n, len(self.low))))[0].numpy()
            self.num_timesteps += n
            step = envs.step(self.low + (action + 1) / 2 * (self.high - self.low), self.num_timesteps)
            self.buffer.add(obs=obs, next_obs=step.final_obs, action=action, reward=step.reward,
                            done=step.terminated.astype(np.float32))
            if self.num_timesteps > s.learning_starts and (t + 1) % s.train_freq == 0:
                with flushed_denormals():
                    for _ in range(s.gradient_steps):
                        self.agent.update(self.buffer.sample(rngs, s.batch_size), gens)
            if progress is not None:
                progress(n)
        envs.close()
        return envs.episodes

    def member_state(self, i: int) -> dict:
        return {"agent": self.agent.member_state(i), "buffer": self.buffer.member_state(i), "num_timesteps": self.num_timesteps}

    def load_members(self, states: Sequence[dict]) -> None:
        self.agent.load_members([s["agent"] for s in states])
        self.buffer.load_members([s["buffer"] for s in states])
        self.num_timesteps = int(states[0]["num_timesteps"])


# -- a saved member as a policy ----------------------------------------------------------------
class PolicyActor(MemberPolicy):
    """A member's squashed-Gaussian actor: the tanh of the mean (deterministic) or of a sample."""

    FORMAT, ALGO = POLICY_FORMAT, "SAC"

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True, generator: torch.Generator | None = None) -> np.ndarray:
        obs_t = torch.as_tensor(np.asarray(obs, np.float32)).reshape(1, -1, self.net.sizes[0])
        mean, log_std = self.net(obs_t).split(self.act_dim, dim=-1)
        u = mean if deterministic else mean + log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * torch.randn(mean.shape, generator=generator)
        return (self.low + (torch.tanh(u[0]).numpy() + 1) / 2 * (self.high - self.low)).astype(np.float32)
