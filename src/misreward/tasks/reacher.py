"""Reacher (Gymnasium MuJoCo ``Reacher-v5``) with the paper's 13 named features.

The features of step t describe the state the action led to plus the action itself, which is exactly
what ``Reacher-v5``'s reward uses (it measures the distance after simulating), so
``true_reward(features)`` equals the environment's reward to float precision.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

SUCCESS_DISTANCE = 0.05

FEATURES = (
    Feature("cos_theta", 2, DISTRACTOR),
    Feature("sin_theta", 2, DISTRACTOR),
    Feature("target", 2, DISTRACTOR),
    Feature("vel", 2, DISTRACTOR),
    Feature("fingertip_minus_target", 3, CAUSAL),
    Feature("torque", 2, CAUSAL),
)


def true_reward(f: FeatureView) -> np.ndarray:
    return -np.linalg.norm(f.fingertip_minus_target, axis=-1) - np.sum(f.torque**2, axis=-1)


class ReacherFeatures(gym.Wrapper):
    """Adds ``info["features"]`` (13,) of the step's resulting state and its action, and the
    fingertip-target ``info["distance"]`` and ``info["is_success"]`` after the step."""

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(2)
        obs, reward, terminated, truncated, info = self.env.step(action)
        env = self.env.unwrapped
        diff = env.get_body_com("fingertip") - env.get_body_com("target")
        features = np.concatenate([obs[:8], diff, action]).astype(np.float32)
        distance = float(np.linalg.norm(diff))
        info.update(features=features, distance=distance, is_success=distance < SUCCESS_DISTANCE)
        return obs, reward, terminated, truncated, info


def make_env(render_mode: str | None = None, **kwargs) -> gym.Env:
    return ReacherFeatures(ReacherEnv(render_mode=render_mode, **kwargs))


SPEC = TaskSpec(
    name="reacher",
    env_id="misreward/Reacher-v0",
    horizon=50,
    features=FEATURES,
    reward=true_reward,
    success=lambda info: bool(info["distance"] < SUCCESS_DISTANCE),
    description="2-link arm reaching a random target; true reward -|fingertip-target| - |a|^2; "
    "success: final distance < 0.05.",
    action_features=("torque",),
)
