"""What every RL backend shares: ``RLConfig`` (a policy's RL settings), a policy stage's config
(its directory name is its hash) and ``PolicyJob``, one policy stage to train. Here, below the
backends (``policy.backends``) and the pipeline, so that both name policy stages alike."""

from __future__ import annotations

from copy import deepcopy
from dataclasses import asdict, dataclass, field
from pathlib import Path

from misreward.artifacts import pieces_dir, stage_dir
from misreward.errors import MisrewardError, check
from misreward.policy.weights import ALGORITHMS
from misreward.reward.base import TaskReward, pref_reward
from misreward.reward.orpo import OrpoConfig

# 4 envs and one gradient step per vector step: ~3.5x the env throughput of SAC's defaults on 2
# cores, and still reaches Reacher success > 0.8 within 120k steps.
DEFAULT_N_ENVS = {"ppo": 8, "sac": 4}
DEFAULT_KWARGS = {"ppo": {}, "sac": {"train_freq": 1, "gradient_steps": 1, "learning_starts": 1000}}
POLICY_FILE = "policy.pt"  # a policy stage's final policy, in its backend's format
# The backend a config names by leaving it out: configs from before the field keep their hashes.
DEFAULT_BACKEND = "sb3"


@dataclass
class RLConfig:
    algo: str = "sac"
    steps: int = 120_000
    n_envs: int | None = None  # None: the algorithm's default above
    kwargs: dict = field(default_factory=dict)  # passed to the SB3 constructor (e.g. learning_rate)
    # > 0: train in resumable pieces of this many steps (``policy.pieces``); 0: in one piece.
    chunk_steps: int = 0
    # a name in ``policy.backends``: sb3, or population (policies batched into one network)
    backend: str = DEFAULT_BACKEND

    def resolved(self) -> "RLConfig":
        """The algorithm's defaults filled in; one-line errors for bad settings (an unknown backend
        fails where it is looked up, ``policy.backends.get``)."""
        algo = self.algo.lower()
        if algo not in ALGORITHMS:
            raise MisrewardError(f"unknown RL algorithm {self.algo!r}; use one of {', '.join(ALGORITHMS)}")
        check(int(self.chunk_steps) == self.chunk_steps >= 0, f"chunk_steps must be an integer >= 0; got {self.chunk_steps}")
        check(int(self.steps) == self.steps >= 1, f"RL steps must be a positive integer; got {self.steps}")
        # a deep copy: SB3's SAC writes use_sde into the policy_kwargs it is given, which would change
        # the caller's config and so the hash of every stage named from it later in the process
        kwargs = deepcopy({**DEFAULT_KWARGS[algo], **self.kwargs})
        return RLConfig(algo, int(self.steps), self.n_envs or DEFAULT_N_ENVS[algo], kwargs, int(self.chunk_steps), self.backend)

    def pieces(self) -> list[int]:
        """The steps of each piece of training: ``chunk_steps`` each, the last one the remainder."""
        if not self.chunk_steps or self.chunk_steps >= self.steps:
            return [int(self.steps)]
        n = -(-self.steps // self.chunk_steps)
        return [self.chunk_steps] * (n - 1) + [self.steps - self.chunk_steps * (n - 1)]

    def record(self) -> dict:
        """The fields that determine the trained policy, as stages and results record (and hash)
        them: ``chunk_steps`` only where it splits training and ``backend`` only where it is not
        the default, so the configs from before either field keep their hashes."""
        d = asdict(self)
        if len(self.pieces()) == 1:
            d.pop("chunk_steps")
        if d["backend"] == DEFAULT_BACKEND:
            d.pop("backend")
        return d


def policy_config(task: str, rl: RLConfig, seed: int, reward: str | None = None, checkpoints: int = 0,
                  kl_penalty: float = 0.0, discriminator: str | None = None, ensemble: str | None = None,
                  beta: float = 0.0, orpo: OrpoConfig | None = None, dataset: str | None = None) -> dict:
    """A policy stage's config; ``reward``, ``discriminator``, ``ensemble`` and ``dataset`` are stage
    names (directory names)."""
    config = {"task": task, "rl": rl.resolved(), "seed": seed, "reward": reward}
    if checkpoints:
        config["checkpoints"] = int(checkpoints)
    if kl_penalty:
        config.update(kl_penalty=float(kl_penalty), discriminator=discriminator)
    if ensemble:  # PREF on the ensemble's mean − β·std; ``reward`` stays the cell's own (member 0 or the first)
        config.update(ensemble=ensemble, beta=float(beta))
    if orpo is not None:  # PREF on r̂ − λ·logit_D, D trained during RL against ``dataset``'s reward-learning steps
        config.update(orpo=orpo, dataset=dataset)
    return config


@dataclass
class PolicyJob:
    """One policy stage to train: ``pipeline.policy_stage``'s arguments, as every backend takes them."""

    root: Path  # the stages root
    task: str
    rl: RLConfig
    seed: int
    reward_dir: Path | None = None  # a reward stage (PREF); None: the true reward (GT)
    kl_penalty: float = 0.0  # λ > 0: PREF on r̂ − λ·logit of ``discriminator_dir``'s discriminator
    discriminator_dir: Path | None = None
    ensemble_dir: Path | None = None  # a reward ensemble stage: PREF on its mean − beta·std
    beta: float = 0.0
    checkpoints: int = 0  # >= 2: also save that many snapshots over training (the T-REX data source)
    orpo: OrpoConfig | None = None  # PREF on r̂ − λ·logit of a discriminator trained during RL (``reward.orpo``)
    dataset_dir: Path | None = None  # with orpo: the dataset stage whose reward-learning steps D tells apart

    def config(self) -> dict:
        return policy_config(self.task, self.rl, self.seed, self.reward_dir.name if self.reward_dir else None,
                             self.checkpoints, self.kl_penalty, self.discriminator_dir.name if self.kl_penalty else None,
                             self.ensemble_dir.name if self.ensemble_dir else None, self.beta, self.orpo,
                             self.dataset_dir.name if self.orpo else None)

    @property
    def directory(self) -> Path:
        return stage_dir(self.root, "policies", self.config())

    @property
    def pieces_dir(self) -> Path:
        """Where its pieces wait while it trains (``.HASH.pieces`` beside the stage), for a rerun to go on from."""
        return pieces_dir(self.directory)

    def reward(self) -> TaskReward | None:
        """What the policy trains on (``reward.base.pref_reward``); None: the true reward (GT)."""
        if self.reward_dir is None:
            return None
        return pref_reward(self.task, self.reward_dir, self.kl_penalty, self.discriminator_dir if self.kl_penalty else None,
                           self.ensemble_dir, self.beta, self.orpo, self.dataset_dir, self.seed)

    @property
    def desc(self) -> str:
        remedy = (f" λ={self.kl_penalty:g}" if self.kl_penalty else f" ensemble β={self.beta:g}" if self.ensemble_dir else
                  f" ORPO λ={self.orpo.lam:g}" if self.orpo else "")
        return f"RL {'PREF' if self.reward_dir else 'GT'}{remedy} ({self.rl.resolved().algo}, seed {self.seed})"
