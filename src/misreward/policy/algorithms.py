"""RL with stable-baselines3: PPO and SAC, on the true reward or on a learned one."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from misreward import tasks
from misreward.errors import MisrewardError
from misreward.policy.wrappers import LearnedRewardVecEnv, RewardFn
from misreward.progress import Progress
from misreward.threads import torch_threads

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
# 4 envs and one gradient step per vector step: ~3.5x the env throughput of SAC's defaults on 2
# cores, and still reaches Reacher success > 0.8 within 120k steps.
DEFAULT_N_ENVS = {"ppo": 8, "sac": 4}
DEFAULT_KWARGS = {"ppo": {}, "sac": {"train_freq": 1, "gradient_steps": 1, "learning_starts": 1000}}


@dataclass
class RLConfig:
    algo: str = "sac"
    steps: int = 120_000
    n_envs: int | None = None  # None: the algorithm's default above
    kwargs: dict = field(default_factory=dict)  # passed to the SB3 constructor (e.g. learning_rate)

    def resolved(self) -> "RLConfig":
        algo = self.algo.lower()
        if algo not in ALGORITHMS:
            raise MisrewardError(f"unknown RL algorithm {self.algo!r}; use one of {', '.join(ALGORITHMS)}")
        kwargs = {**DEFAULT_KWARGS[algo], **self.kwargs}
        return RLConfig(algo, int(self.steps), self.n_envs or DEFAULT_N_ENVS[algo], kwargs)


class _ProgressCallback(BaseCallback):
    def __init__(self, total: int, desc: str):
        super().__init__()
        self.total, self.desc = total, desc

    def _on_training_start(self) -> None:
        self.bar = Progress(self.total, self.desc, "step")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def make_env(task: str, n_envs: int, seed: int, reward_fn: RewardFn | None = None, columns=None):
    """SB3 vector env of a task; with ``reward_fn`` its reward is the learned one."""
    spec = tasks.get(task)
    venv = make_vec_env(spec.env_id, n_envs=n_envs, seed=seed)
    if reward_fn is not None:
        venv = LearnedRewardVecEnv(venv, reward_fn, columns)
    return venv


def train_policy(task: str, config: RLConfig, seed: int, out_dir: Path, reward_fn: RewardFn | None = None,
                 columns=None, desc: str = "RL") -> tuple[BaseAlgorithm, dict]:
    """Train a policy with SB3 and save it to ``out_dir/policy.zip``; TensorBoard logs go to
    ``out_dir/tb`` (``rollout/ep_rew_mean`` there is the environment's true return)."""
    config = config.resolved()
    venv = make_env(task, config.n_envs, seed, reward_fn, columns)
    algo = ALGORITHMS[config.algo]
    model = algo("MlpPolicy", venv, seed=seed, verbose=0, tensorboard_log=str(Path(out_dir) / "tb"), **config.kwargs)
    start = time.time()
    with torch_threads():
        model.learn(total_timesteps=config.steps, callback=_ProgressCallback(config.steps, desc))
    seconds = time.time() - start
    model.save(Path(out_dir) / "policy.zip")
    venv.close()
    return model, {"seconds": seconds, "steps_per_second": config.steps / max(seconds, 1e-9), "config": config}


def load_policy(path: Path, algo: str) -> BaseAlgorithm:
    return ALGORITHMS[algo].load(Path(path), device="cpu")


def policy_fn(model: BaseAlgorithm):
    """Deterministic action function of an SB3 model, batched over observations."""
    return lambda obs: model.predict(obs, deterministic=True)[0]
