"""PPO for a population: K policies of one task trained together as one batched network.

Read top to bottom: the settings (SB3's PPO names and defaults, so a config means the same on
either backend), the population agent (Gaussian actor, critic and state-independent log std, each
with a population axis, and one Adam over all of them), the rollout buffer with its GAE, and the
training loop: collect ``n_steps`` vector steps of all members' environments, then ``n_epochs``
passes over each member's rollout in its own shuffled minibatches.

It follows SB3's ``PPO`` with ``MlpPolicy`` step for step: separate actor and critic MLPs
(``net_arch``) with tanh, orthogonal init (gains sqrt(2), 0.01 for the action head, 1 for the
value head, zero biases), Adam with eps 1e-5, Gaussian actions clipped to the action bounds for the
environment (the unclipped action is what is trained on), timeouts bootstrapped with the value of
the final observation, GAE(λ), advantages normalised per minibatch, clipped surrogate plus
``vf_coef`` x MSE value loss minus ``ent_coef`` x entropy, and the gradient norm clipped to
``max_grad_norm``, each member's over its own parameters, so a member trains exactly as alone.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from misreward.errors import check
from misreward.policy.population.batched import BatchedMLP, PopulationAgent, clip_grad_norm_per_member, rows
from misreward.policy.population.common import (Member, MemberEnvs, MemberPolicy, box_space, check_integers, generator,
                                                layer_widths, noise, split_kwargs)
from misreward.threads import torch_threads

log = logging.getLogger("misreward")
POLICY_FORMAT = "misreward.population_ppo"
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


@dataclass
class PPOSettings:
    """The SB3 PPO keyword arguments this trainer understands, with SB3's defaults."""

    learning_rate: float = 3e-4
    n_steps: int = 2048  # vector steps per rollout, per env
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    normalize_advantage: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    # policy_kwargs: SB3's MlpPolicy default is dict(pi=[64, 64], vf=[64, 64]); a list means both
    net_arch: tuple[tuple[int, ...], tuple[int, ...]] = ((64, 64), (64, 64))  # (actor, critic)
    log_std_init: float = 0.0

    @staticmethod
    def from_kwargs(kwargs: dict) -> "PPOSettings":
        kwargs, policy_kwargs = split_kwargs(PPOSettings, "PPO", kwargs, {"net_arch", "log_std_init"})
        arch = policy_kwargs.get("net_arch", {"pi": [64, 64], "vf": [64, 64]})
        if isinstance(arch, dict):  # SB3 reads a missing key as no hidden layers
            check(set(arch) <= {"pi", "vf"}, f"PPO net_arch takes keys pi and vf; got {sorted(arch)}")
            arch = (layer_widths(arch.get("pi", []), "PPO"), layer_widths(arch.get("vf", []), "PPO"))
        else:
            arch = (layer_widths(arch, "PPO"),) * 2
        check_integers(kwargs, ("n_steps", "batch_size", "n_epochs"), "PPO")
        for k in ("learning_rate", "clip_range", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"):
            check(isinstance(kwargs.get(k, 0.0), (int, float)) and not isinstance(kwargs.get(k, 0.0), bool),
                  f"PPO setting {k} must be a number here (no schedules); got {kwargs.get(k)!r}")
        settings = PPOSettings(**kwargs, net_arch=arch, log_std_init=float(policy_kwargs.get("log_std_init", 0.0)))
        check(not settings.normalize_advantage or settings.batch_size > 1,
              "PPO batch_size must be > 1 with normalize_advantage (SB3's rule)")
        return settings


class PopulationPPO(PopulationAgent):
    """Actor means (M=K), critics (M=K) and log stds (K, A), with one Adam over all of them as
    SB3's policy has, so each member's parameters see exactly SB3's optimiser."""

    def __init__(self, seeds: Sequence[int], obs_dim: int, act_dim: int, settings: PPOSettings):
        super().__init__()
        self.k, self.settings = len(seeds), settings
        gens = [generator(s, 0) for s in seeds]
        pi, vf = settings.net_arch
        root2 = math.sqrt(2)
        self.actor = BatchedMLP([obs_dim, *pi, act_dim], gens, "tanh", gains=[root2] * len(pi) + [0.01])
        self.critic = BatchedMLP([obs_dim, *vf, 1], gens, "tanh", gains=[root2] * len(vf) + [1.0])
        self.log_std = torch.nn.Parameter(torch.full((self.k, act_dim), settings.log_std_init))
        # Adam is elementwise, so still K independent Adams. foreach, not fused: fused Adam rounds a
        # tensor's last partial SIMD vector differently, so a member's numbers would depend on K.
        self.optimizers = {"policy": torch.optim.Adam(self.parameters(), lr=settings.learning_rate, eps=1e-5, foreach=True)}

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs)[..., 0]

    def log_prob(self, mean: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Diagonal Gaussian log-density (K, B) of ``action`` (K, B, A) about ``mean``."""
        log_std = self.log_std[:, None]
        return (-0.5 * ((action - mean) / log_std.exp()) ** 2 - log_std - HALF_LOG_2PI).sum(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sampled actions (K, B, A), their log-probabilities and the values of ``obs`` (K, B)."""
        mean = self.actor(obs)
        action = mean + self.log_std[:, None].exp() * eps
        return action, self.log_prob(mean, action), self.value(obs)

    # -- one minibatch step of every member ------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """SB3's PPO minibatch step. Every loss is a sum over members of that member's mean loss,
        so each member's gradient is its own; each member's norm is clipped on its own too.
        Returns each member's statistics of the step (``STATS``, (K,) each), as SB3 logs them."""
        s = self.settings
        advantages = batch["advantage"]
        if s.normalize_advantage and advantages.shape[1] > 1:  # per member, over its minibatch (unbiased std, as SB3)
            advantages = (advantages - advantages.mean(1, keepdim=True)) / (advantages.std(1, keepdim=True) + 1e-8)
        log_ratio = self.log_prob(self.actor(batch["obs"]), batch["action"]) - batch["log_prob"]
        ratio = torch.exp(log_ratio)
        surrogate = torch.min(advantages * ratio, advantages * ratio.clamp(1 - s.clip_range, 1 + s.clip_range))
        policy_loss = -surrogate.mean(1)
        value_loss = ((batch["return"] - self.value(batch["obs"])) ** 2).mean(1)
        entropy = (0.5 + HALF_LOG_2PI + self.log_std).sum(-1)  # state-independent: the same for every row
        loss = (policy_loss - s.ent_coef * entropy + s.vf_coef * value_loss).sum()
        opt = self.optimizers["policy"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = clip_grad_norm_per_member(list(self.parameters()), s.max_grad_norm)
        opt.step()
        with torch.no_grad():  # SB3's approx_kl ((r − 1) − log r) and clip_fraction, per member
            return {"policy_loss": policy_loss.detach(), "value_loss": value_loss.detach(), "entropy": entropy.detach(),
                    "approx_kl": ((ratio - 1) - log_ratio).mean(1), "grad_norm": grad_norm,
                    "clip_fraction": ((ratio - 1).abs() > s.clip_range).float().mean(1)}

    def _parts(self):
        for prefix, module in (("actor", self.actor), ("critic", self.critic)):
            for name, p in module.named_parameters():
                yield f"{prefix}.{name}", p, 1, "policy"
        yield "log_std", self.log_std, 1, "policy"

    def policy_record(self, i: int, low: np.ndarray, high: np.ndarray) -> dict:
        """What ``GaussianActor`` needs: member ``i``'s actor mean, log std and the action bounds."""
        return {"format": POLICY_FORMAT, "sizes": self.actor.sizes, "actor": rows(self.actor.state_dict(), i, i + 1),
                "log_std": self.log_std.detach()[i].clone(), "low": torch.as_tensor(low), "high": torch.as_tensor(high)}


class RolloutBuffer:
    """One rollout of every member: (n_steps, K, n_envs, ·) arrays, as SB3's ``RolloutBuffer``."""

    def __init__(self, n_steps: int, k: int, n: int, obs_dim: int, act_dim: int):
        shape = (n_steps, k, n)
        self.data = {"obs": np.zeros((*shape, obs_dim), np.float32), "action": np.zeros((*shape, act_dim), np.float32),
                     "reward": np.zeros(shape, np.float32), "episode_start": np.zeros(shape, np.float32),
                     "value": np.zeros(shape, np.float32), "log_prob": np.zeros(shape, np.float32)}

    def add(self, t: int, **step: np.ndarray) -> None:
        for key, value in step.items():
            self.data[key][t] = value

    def advantages(self, last_value: np.ndarray, done: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """SB3's GAE(λ): (advantages, returns = advantages + values), each (n_steps, K, n_envs)."""
        d = self.data
        adv, last = np.zeros_like(d["reward"]), np.zeros_like(last_value)
        for t in reversed(range(len(adv))):
            next_value, not_done = (last_value, 1.0 - done) if t == len(adv) - 1 else (d["value"][t + 1], 1.0 - d["episode_start"][t + 1])
            delta = d["reward"][t] + gamma * next_value * not_done - d["value"][t]
            last = adv[t] = delta + gamma * lam * not_done * last
        return adv, adv + d["value"]

    def flat(self, adv: np.ndarray, returns: np.ndarray) -> dict[str, torch.Tensor]:
        """What the updates read, per member: (K, n_steps * n_envs, ·) tensors."""
        d = {"obs": self.data["obs"], "action": self.data["action"], "log_prob": self.data["log_prob"],
             "advantage": adv, "return": returns}
        return {k: torch.from_numpy(np.ascontiguousarray(np.swapaxes(v, 0, 1).reshape(v.shape[1], -1, *v.shape[3:])))
                for k, v in d.items()}


def rollout_stats(epochs: list[list[dict[str, torch.Tensor]]]) -> dict[str, np.ndarray]:
    """A rollout's update statistics per member, as SB3 logs them: means over every update, but
    approx-KL over the last epoch's only (SB3 resets its list each epoch)."""
    steps = [x for epoch in epochs for x in epoch]
    out = {key: torch.stack([x[key] for x in steps]).mean(0).numpy() for key in steps[0]}
    out["approx_kl"] = torch.stack([x["approx_kl"] for x in epochs[-1]]).mean(0).numpy()
    return out


def explained_variance(values: np.ndarray, returns: np.ndarray) -> np.ndarray:
    """SB3's ``explained_variance`` of a rollout's values for its returns, per member: (n_steps, K, n) -> (K,)."""
    v, r = (np.swapaxes(x, 0, 1).reshape(x.shape[1], -1) for x in (values, returns))
    var = r.var(1)
    return np.where(var == 0, np.nan, 1 - (r - v).var(1) / np.where(var == 0, 1, var))


def minibatches(flat: dict[str, torch.Tensor], rngs: Sequence[np.random.Generator], batch_size: int):
    """One epoch: each member's rollout in its own random order (from its own generator), cut into
    minibatches of ``batch_size`` (the last one shorter where it does not divide, as SB3's)."""
    size = flat["obs"].shape[1]
    order = torch.from_numpy(np.stack([rng.permutation(size) for rng in rngs]))
    member = torch.arange(len(rngs))[:, None]
    shuffled = {k: v[member, order] for k, v in flat.items()}
    for start in range(0, size, batch_size):
        yield {k: v[:, start:start + batch_size] for k, v in shuffled.items()}


@dataclass
class Population:
    """The population's training state: agent, step counter, and each member's finished episodes.
    Nothing carries over between pieces but the agent (a rollout is collected and used in one go)."""

    task: str
    settings: PPOSettings
    members: list[Member]
    n_envs: int
    num_timesteps: int = 0  # env steps per member so far
    agent: PopulationPPO = field(init=False)
    buffer: RolloutBuffer | None = field(init=False, default=None)  # the last rollout
    stats: list[dict[str, float]] = field(init=False, default_factory=list)  # each member's, over the last ``train``

    def __post_init__(self):
        self.obs_dim, self.low, self.high = box_space(self.task, "PPO")
        self.agent = PopulationPPO([m.seed for m in self.members], self.obs_dim, len(self.low), self.settings)

    def train(self, steps: int, piece: int = 0, progress: Callable[[int], None] | None = None,
              resume: Sequence[dict] | None = None, checkpoint: Callable[[Callable[[], list[dict]]], None] | None = None) -> list[list]:
        """At least ``steps`` more env steps per member, in whole rollouts (SB3's ``learn``), on
        fresh environments. All randomness of the piece comes from (member seed, ``piece``), as in
        population SAC. Returns each member's finished episodes as [num_timesteps, true return, success].

        Within the piece: after a rollout whose last step ended every env's episode (a fixed-horizon
        task whose ``n_steps`` the horizon divides), ``checkpoint`` is called with a function that
        gives every member's state there (``rollout_states``); ``resume``, states it gave for this
        piece, goes on from them to what the unbroken piece gives."""
        with torch_threads():
            return self._train(steps, piece, progress, resume, checkpoint)

    def _train(self, steps: int, piece: int, progress, resume, checkpoint) -> list[list]:
        s, k, n, act_dim = self.settings, len(self.members), self.n_envs, len(self.low)
        buffer = self.buffer = RolloutBuffer(s.n_steps, k, n, self.obs_dim, act_dim)
        episode_start, end = np.ones((k, n), np.float32), self.num_timesteps + steps
        gens, rngs, envs = self._piece_start(piece)
        rollouts = []  # each rollout's statistics: its updates' means, per member
        if resume is not None:
            before, why = [self.member_state(i) for i in range(k)], None
            try:
                if envs.restore([state["envs"] for state in resume]):
                    end, rollouts = self._resume(resume, gens, rngs)
                else:
                    why = "does not reset its environments as it recorded"
            except (KeyError, TypeError, ValueError, IndexError, RuntimeError, AttributeError) as e:
                why = f"is unusable ({type(e).__name__})"
            if why:
                log.warning("a saved rollout of piece %d %s; training the piece from its start", piece, why)
                envs.close()
                self.load_members(before)
                (gens, rngs, envs), end = self._piece_start(piece), self.num_timesteps + steps
        while self.num_timesteps < end:
            for t in range(s.n_steps):
                obs = envs.obs
                action, log_prob, value = (x.numpy() for x in self.agent.act(torch.from_numpy(obs), noise(gens, (n, act_dim))))
                self.num_timesteps += n
                step = envs.step(np.clip(action, self.low, self.high), self.num_timesteps)
                reward = step.reward
                timeout = step.truncated & ~step.terminated
                if timeout.any():  # SB3: a time limit is no terminal state, bootstrap with its value
                    with torch.no_grad():
                        reward = reward + s.gamma * self.agent.value(torch.from_numpy(step.final_obs)).numpy() * timeout
                buffer.add(t, obs=obs, action=action, reward=reward, episode_start=episode_start, value=value, log_prob=log_prob)
                episode_start = (step.terminated | step.truncated).astype(np.float32)
                if progress is not None:
                    progress(n)
            with torch.no_grad():
                last_value = self.agent.value(torch.from_numpy(envs.obs)).numpy()
            adv, returns = buffer.advantages(last_value, episode_start, s.gamma, s.gae_lambda)
            flat = buffer.flat(adv, returns)
            epochs = [[self.agent.update(batch) for batch in minibatches(flat, rngs, s.batch_size)] for _ in range(s.n_epochs)]
            rollouts.append(rollout_stats(epochs))
            rollouts[-1]["explained_variance"] = explained_variance(buffer.data["value"], returns)
            rollouts[-1]["log_std"] = self.agent.log_std.detach().mean(-1).numpy()
            if checkpoint is not None and episode_start.all() and self.num_timesteps < end:
                checkpoint(lambda: self.rollout_states(piece, end, rollouts, gens, rngs, envs))
        envs.close()
        self.stats = [{key: float(np.mean([r[key][i] for r in rollouts])) for key in rollouts[0]} for i in range(k)]
        return envs.episodes

    def _piece_start(self, piece: int):
        """The piece's generators and envs as it starts: all from (member seed, ``piece``)."""
        gens = [generator(m.seed, piece, 1) for m in self.members]  # action noise
        rngs = [np.random.default_rng([m.seed, piece, 2]) for m in self.members]  # minibatch order
        return gens, rngs, MemberEnvs(self.task, self.members, self.n_envs, piece)

    def member_state(self, i: int) -> dict:
        return {"agent": self.agent.member_state(i), "num_timesteps": self.num_timesteps}

    def rollout_states(self, piece: int, end: int, rollouts: list[dict], gens, rngs, envs: MemberEnvs) -> list[dict]:
        """Every member's state between two rollouts of a piece, its envs just reset (tensors and numbers only)."""
        return [{"piece": piece, "end": end, **self.member_state(i), "noise": gens[i].get_state(),
                 "order": rngs[i].bit_generator.state, "envs": envs.member_state(i),
                 "rollouts": [{key: torch.from_numpy(np.array(r[key][i:i + 1])) for key in r} for r in rollouts]}
                for i in range(len(self.members))]

    def _resume(self, states: Sequence[dict], gens, rngs) -> tuple[int, list[dict]]:
        self.load_members(states)
        for gen, rng, state in zip(gens, rngs, states):
            gen.set_state(state["noise"])
            rng.bit_generator.state = state["order"]
        rollouts = [{key: np.concatenate([state["rollouts"][r][key].numpy() for state in states]) for key in states[0]["rollouts"][r]}
                    for r in range(len(states[0]["rollouts"]))]
        return int(states[0]["end"]), rollouts

    def load_members(self, states: Sequence[dict]) -> None:
        self.agent.load_members([s["agent"] for s in states])
        self.num_timesteps = int(states[0]["num_timesteps"])


# -- a saved member as a policy ----------------------------------------------------------------
class GaussianActor(MemberPolicy):
    """A member's Gaussian actor: the mean (deterministic) or a sample, clipped to the bounds (SB3's ``predict``)."""

    FORMAT, ALGO, ACTIVATION = POLICY_FORMAT, "PPO", "tanh"

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True, generator: torch.Generator | None = None) -> np.ndarray:
        obs_t = torch.as_tensor(np.asarray(obs, np.float32)).reshape(1, -1, self.net.sizes[0])
        action = self.net(obs_t)[0]
        if not deterministic:
            action = action + self.record["log_std"].exp() * torch.randn(action.shape, generator=generator)
        return np.clip(action.numpy(), self.low, self.high).astype(np.float32)
