"""What population SAC and PPO share: members and their seeded randomness, their settings read from
SB3's keyword names, all members' environments as one vector env with each member's own reward,
and saved member policies.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np
import torch

from misreward import tasks
from misreward.artifacts import LOAD_ERRORS, StageLoadError, stage_file
from misreward.errors import MisrewardError, check
from misreward.policy.population.batched import BatchedMLP
from misreward.policy.wrappers import RewardFn


@dataclass
class Member:
    """One policy of the population: its seed and its reward (None: the environment's true reward)."""

    seed: int
    reward_fn: RewardFn | None = None
    columns: np.ndarray | None = None  # the feature columns ``reward_fn`` reads


def generator(*key: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.SeedSequence(key).generate_state(1)[0]))


def noise(generators: Sequence[torch.Generator], shape: tuple[int, ...]) -> torch.Tensor:
    """Standard normal noise with a population axis, each member's row from its own generator."""
    return torch.stack([torch.randn(shape, generator=g) for g in generators])


# -- settings ----------------------------------------------------------------------------------
def split_kwargs(settings: type, algo: str, kwargs: dict, policy_keys: set[str]) -> tuple[dict, dict]:
    """SB3 keyword arguments as (``settings`` fields, ``policy_kwargs``); any setting this trainer
    does not implement fails in one line, so a config cannot mean one thing here and another in SB3."""
    kwargs = dict(kwargs)
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}) or {})
    known = {f.name for f in fields(settings)} - policy_keys
    unknown = sorted(set(kwargs) - known) + sorted(f"policy_kwargs.{k}" for k in set(policy_kwargs) - policy_keys)
    check(not unknown, f"the population backend does not support {algo} settings {', '.join(unknown)}; "
                       f"drop them or use backend='sb3'")
    return kwargs, policy_kwargs


def layer_widths(arch, what: str) -> tuple[int, ...]:
    check(isinstance(arch, (list, tuple)) and all(isinstance(h, int) and h > 0 for h in arch),
          f"population {what} takes net_arch as a list of layer widths; got {arch!r}")
    return tuple(arch)


def check_integers(kwargs: dict, names: Sequence[str], algo: str) -> None:
    for k in names:
        check(isinstance(kwargs.get(k, 1), int) and kwargs.get(k, 1) > 0,
              f"{algo} setting {k} must be a positive integer here; got {kwargs.get(k)!r}")


def box_space(task: str, algo: str) -> tuple[int, np.ndarray, np.ndarray]:
    """(observation size, action low, action high) of a task with continuous actions."""
    env = tasks.make(task)
    space, obs_dim = env.action_space, int(np.prod(env.observation_space.shape))
    env.close()
    if not isinstance(space, gym.spaces.Box):
        hint = "; use --algo ppo" if algo == "SAC" else "; use backend='sb3'"
        raise MisrewardError(f"population {algo} needs continuous actions but task {task} has {space}{hint}")
    return obs_dim, space.low.astype(np.float32), space.high.astype(np.float32)


# -- environments ------------------------------------------------------------------------------
def _merge_final(info: dict, key: str, n: int, dim: int) -> np.ndarray:
    """``info[key]`` of every env's step, also of envs that just ended and were reset in the same
    step (gymnasium's same-step autoreset moves their step's info to ``final_info``)."""
    out = np.zeros((n, dim) if dim else n, np.float32)
    for source in (info, info.get("final_info", {})):
        if key in source:
            mask = source[f"_{key}"]
            out[mask] = source[key][mask]
    return out


@dataclass
class Step:
    """One vector step, every array with a leading (K, n_envs): ``final_obs`` is the observation
    the step reached (before an autoreset), ``obs`` the one the next step starts from."""

    obs: np.ndarray
    final_obs: np.ndarray
    reward: np.ndarray  # each member's own reward: its learned one, or the true one
    terminated: np.ndarray
    truncated: np.ndarray


class _ResetRecord(gym.Wrapper):
    """Keeps the state of the env's generator as it was before its last reset: a task env's reset
    depends on that alone, so an env is put back just after a reset by setting it and resetting."""

    def reset(self, *, seed=None, options=None):
        self.before_reset = self.env.unwrapped.np_random.bit_generator.state
        return self.env.reset(seed=seed, options=options)


class MemberEnvs:
    """All members' environments as one gymnasium ``SyncVectorEnv`` of K x n_envs task envs (member
    i owns rows i*n..(i+1)*n, seeded from (its seed, ``piece``)), with same-step autoreset. Steps
    give each member its own reward; ``episodes`` logs finished episodes' true returns. Just after
    every env reset (every episode ended at one step), ``member_state`` and ``restore`` save and put
    back a member's envs."""

    def __init__(self, task: str, members: Sequence[Member], n_envs: int, piece: int):
        self.members, self.k, self.n, self.dim = list(members), len(members), n_envs, tasks.get(task).dim
        self.envs = gym.vector.SyncVectorEnv([lambda: _ResetRecord(tasks.make(task))] * (self.k * n_envs),
                                             autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        seeds = [int(x) for m in self.members for x in np.random.SeedSequence([m.seed, piece, 3]).generate_state(n_envs)]
        obs, _ = self.envs.reset(seed=seeds)
        self.obs = self._split(obs)
        self.true_return = np.zeros(self.k * n_envs)
        self.episodes: list[list] = [[] for _ in self.members]  # [num_timesteps, true return, success]

    def _split(self, x: np.ndarray) -> np.ndarray:
        return x.astype(np.float32).reshape(self.k, self.n, *x.shape[1:])

    def step(self, env_action: np.ndarray, num_timesteps: int) -> Step:
        """Step every env with ``env_action`` (K, n_envs, A); ``num_timesteps`` (per member, after
        this step) labels the episodes that end here."""
        next_obs, reward, terminated, truncated, info = self.envs.step(env_action.reshape(self.k * self.n, -1))
        ended = terminated | truncated
        final_obs = next_obs.copy()
        if ended.any():
            final_obs[ended] = np.stack(info["final_obs"][ended])
        features = _merge_final(info, "features", self.k * self.n, self.dim)
        rewards = self._split(reward)
        for i, m in enumerate(self.members):
            if m.reward_fn is not None:
                rewards[i] = m.reward_fn(features[i * self.n:(i + 1) * self.n][:, m.columns])
        self.true_return += reward
        if ended.any():
            success = _merge_final(info, "is_success", self.k * self.n, 0)
            for j in np.flatnonzero(ended):
                self.episodes[j // self.n].append([num_timesteps, float(self.true_return[j]), bool(success[j])])
            self.true_return[ended] = 0
        self.obs = self._split(next_obs)
        return Step(self.obs, self._split(final_obs), rewards, terminated.reshape(self.k, self.n),
                    truncated.reshape(self.k, self.n))

    def member_state(self, i: int) -> dict:
        """Member ``i``'s envs, each just reset: its generator's state before that reset, the
        observation it gave, and the member's finished episodes."""
        envs = self.envs.envs[i * self.n:(i + 1) * self.n]
        return {"before_reset": [env.before_reset for env in envs], "obs": torch.from_numpy(self.obs[i].copy()),
                "episodes": self.episodes[i]}

    def restore(self, states: Sequence[dict]) -> bool:
        """Every member's envs as ``member_state`` saved them (reset again from the generator state
        each had); False, leaving the envs to be rebuilt, where a reset gives another observation."""
        for i, state in enumerate(states):
            for j, (env, before) in enumerate(zip(self.envs.envs[i * self.n:(i + 1) * self.n], state["before_reset"])):
                env.unwrapped.np_random.bit_generator.state = before
                obs, _ = env.reset()
                if not np.array_equal(np.asarray(obs, np.float32), state["obs"][j].numpy()):
                    return False
            self.obs[i] = state["obs"].numpy()
            self.episodes[i] = [list(e) for e in state["episodes"]]
        return True

    def close(self) -> None:
        self.envs.close()


# -- saved member policies ---------------------------------------------------------------------
def load_record(path: Path) -> dict:
    """A saved member policy's record (tensors only: loadable with ``weights_only``)."""
    try:
        with stage_file(path, f"the population policy {Path(path).name}"):  # a stage's: verified, moved aside if damaged
            return torch.load(Path(path), weights_only=True)
    except StageLoadError:
        raise
    except FileNotFoundError:
        raise MisrewardError(f"no population policy at {path}; train the stage first") from None
    except LOAD_ERRORS as e:
        raise MisrewardError(f"corrupt population policy at {path} ({type(e).__name__}); delete its stage and retrain it") from None


class MemberPolicy:
    """A saved member's actor alone, on the CPU: batched observations in, env actions out.
    Subclasses name their record ``FORMAT`` and their actor's ``ACTIVATION`` and write ``act``."""

    FORMAT, ALGO, ACTIVATION = "", "", "relu"

    def __init__(self, record: dict):
        check(record.get("format") == self.FORMAT, f"not a population {self.ALGO} policy (format {record.get('format')!r})")
        self.record = record
        self.net = BatchedMLP(record["sizes"], [torch.Generator()], self.ACTIVATION)
        self.net.load_state_dict(record["actor"])
        self.low, self.high = np.asarray(record["low"]), np.asarray(record["high"])
        self.act_dim = len(self.low)

    @classmethod
    def load(cls, path: Path) -> "MemberPolicy":
        return cls(load_record(path))

    def act(self, obs: np.ndarray, deterministic: bool = True, generator: torch.Generator | None = None) -> np.ndarray:
        raise NotImplementedError

    def policy_fns(self, seed: int = 0) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
        """(deterministic, stochastic) action functions, batched over observations like ``policy_fn``."""
        gen = torch.Generator().manual_seed(seed)
        return (lambda obs: self.act(obs, True)), (lambda obs: self.act(obs, False, gen))
