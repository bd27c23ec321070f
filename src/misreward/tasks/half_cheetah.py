"""HalfCheetah (Gymnasium MuJoCo ``HalfCheetah-v5``): its 17 observations, x-velocity and action.

Gymnasium's reward is ``forward_reward_weight · x_velocity - ctrl_cost_weight · |a|^2`` where
x_velocity is the finite difference of the root x over the step (not the observed ``qvel[0]``,
which is instantaneous), so the features carry that finite difference and the reward is exact.
Success as the paper's authors defined it: the episode travels more than 140 in x.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from misreward.errors import MisrewardError
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

SUCCESS_DISTANCE = 140.0
FORWARD_WEIGHT, CTRL_WEIGHT = 1.0, 0.1  # Gymnasium's defaults

FEATURES = (
    Feature("root_z", 1, DISTRACTOR),
    Feature("root_angle", 1, DISTRACTOR),
    Feature("joint_angles", 6, DISTRACTOR),  # bthigh, bshin, bfoot, fthigh, fshin, ffoot
    Feature("root_vel", 3, DISTRACTOR),  # x, z, angular (instantaneous)
    Feature("joint_vels", 6, DISTRACTOR),
    Feature("x_velocity", 1, CAUSAL),
    Feature("action", 6, CAUSAL),
)


def true_reward(f: FeatureView) -> np.ndarray:
    f = f.astype(np.float64)
    return FORWARD_WEIGHT * f.x_velocity - CTRL_WEIGHT * np.sum(f.action ** 2, axis=-1)


class HalfCheetahFeatures(gym.Wrapper):
    """Adds ``info["features"]`` (24,) and ``info["distance"]`` (x travelled since reset)."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._x0 = float(self.env.unwrapped.data.qpos[0])
        return obs, info

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (6,) or not np.isfinite(action).all():
            raise MisrewardError(f"half_cheetah action must be 6 finite numbers, got shape {action.shape}")
        obs, reward, terminated, truncated, info = self.env.step(action)
        features = np.concatenate([obs, [info["x_velocity"]], action]).astype(np.float32)
        distance = float(info["x_position"] - self._x0)
        info.update(features=features, distance=distance, is_success=distance > SUCCESS_DISTANCE)
        return obs, reward, terminated, truncated, info


def make_env(render_mode: str | None = None, **kwargs) -> gym.Env:
    return HalfCheetahFeatures(HalfCheetahEnv(render_mode=render_mode, **kwargs))


SPEC = TaskSpec(
    name="half_cheetah",
    env_id="misreward/HalfCheetah-v0",
    horizon=1000,
    features=FEATURES,
    reward=true_reward,
    success=lambda info: bool(info["distance"] > SUCCESS_DISTANCE),
    description="planar cheetah running forward; true reward x_velocity - 0.1|a|^2 (Gymnasium's); "
    "success: the episode travels more than 140 in x.",
    # budgets unmeasured here
    rl_presets={"quick": {"algo": "sac", "steps": 100_000}, "paper": {"algo": "sac", "steps": 1_000_000}},
)
