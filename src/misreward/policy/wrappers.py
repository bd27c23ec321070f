"""The learned reward inside the environment loop.

``LearnedReward`` is a Gymnasium wrapper for one environment; ``LearnedRewardVecEnv`` wraps an SB3
vector env and scores all environments' steps in one batched call. Both read the task's feature
vector from ``info["features"]``, keep the true reward in ``info["true_reward"]``, and leave the
observation the policy sees untouched.
"""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

RewardFn = Callable[[np.ndarray], np.ndarray]  # (B, D_selected) features -> (B,) rewards


class LearnedReward(gym.Wrapper):
    def __init__(self, env: gym.Env, reward_fn: RewardFn, columns: np.ndarray):
        super().__init__(env)
        self.reward_fn, self.columns = reward_fn, np.asarray(columns)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["true_reward"] = reward
        learned = float(self.reward_fn(info["features"][None, self.columns])[0])
        return obs, learned, terminated, truncated, info


class LearnedRewardVecEnv(VecEnvWrapper):
    def __init__(self, venv: VecEnv, reward_fn: RewardFn, columns: np.ndarray):
        super().__init__(venv)
        self.reward_fn, self.columns = reward_fn, np.asarray(columns)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        features = np.stack([info["features"] for info in infos])[:, self.columns]
        for info, r in zip(infos, reward):
            info["true_reward"] = float(r)
        return obs, self.reward_fn(features).astype(np.float32), done, infos
