"""Lunar Lander (Gymnasium Box2D ``LunarLander-v3``, discrete) with the paper's named features.

Gymnasium's reward is shaped: ``shaping(s') - shaping(s) - 0.3·[main] - 0.03·[side]``, replaced
by -100 on a crash (or leaving the screen) and by +100 when the lander comes to rest. Neither the
previous shaping potential nor the two terminal events are functions of the paper's features of
one step, so the full vector carries them as three extra *reward-state* columns (``prev_shaping``,
``crashed``, ``at_rest``) and ``true_reward(features)`` is then exact. The feature sets ``full``
and ``causal`` are the paper's (without those columns), so a reward model learns from what the
paper's did; ``full+state`` / ``causal+state`` add them.

The action is one-hot (4 columns) rather than the paper's single index: the index would impose
a false order (left < main < right) on the reward model's input, while the fuel cost is linear
in the one-hot columns.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from misreward.errors import MisrewardError
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

HELIPAD_HALF_WIDTH = 0.2  # the flags stand at x = ±0.2 in observation units

FEATURES = (
    Feature("x", 1, CAUSAL),
    Feature("y", 1, CAUSAL),
    Feature("vx", 1, CAUSAL),
    Feature("vy", 1, CAUSAL),
    Feature("angle", 1, CAUSAL),
    Feature("angular_velocity", 1, DISTRACTOR),
    Feature("leg_contact", 2, CAUSAL),
    Feature("action", 4, CAUSAL),  # one-hot: noop, left engine, main engine, right engine
    # reward state, outside the paper's sets (see the module docstring)
    Feature("prev_shaping", 1, CAUSAL),
    Feature("crashed", 1, CAUSAL),
    Feature("at_rest", 1, CAUSAL),
)
PAPER = ("x", "y", "vx", "vy", "angle", "angular_velocity", "leg_contact", "action")
STATE = ("prev_shaping", "crashed", "at_rest")


def shaping(s: FeatureView) -> np.ndarray:
    """Gymnasium's shaping potential of the state the features describe."""
    legs = s.leg_contact
    return (-100 * np.hypot(s.x, s.y) - 100 * np.hypot(s.vx, s.vy)
            - 100 * np.abs(s.angle) + 10 * legs[..., 0] + 10 * legs[..., 1])


def true_reward(f: FeatureView) -> np.ndarray:
    f = f.astype(np.float64)
    _, left, main, right = np.moveaxis(f.action, -1, 0)  # one-hot: noop, left, main, right
    r = shaping(f) - f.prev_shaping - 0.30 * main - 0.03 * (left + right)
    r = np.where(f.crashed > 0.5, -100.0, r)
    return np.where(f.at_rest > 0.5, 100.0, r)  # Gymnasium checks rest after the crash


class LunarLanderFeatures(gym.Wrapper):
    """Adds ``info["features"]`` (15,) of the step's resulting state, its action and the reward
    state, plus ``info["crashed"]``, ``info["landed"]`` and ``info["is_success"]``."""

    def step(self, action):
        env = self.env.unwrapped
        prev = env.prev_shaping  # set by reset(), which takes one no-op step
        a = np.asarray(action)
        if a.size != 1 or not np.isfinite(a).all() or int(a.reshape(())) != a.reshape(()) or not 0 <= a.reshape(()) <= 3:
            raise MisrewardError(f"lunar_lander action must be one integer in 0..3, got {action!r}")
        a = int(a.reshape(()))
        obs, reward, terminated, truncated, info = self.env.step(a)
        at_rest = not env.lander.awake
        crashed = bool(env.game_over or abs(obs[0]) >= 1.0)
        onehot = np.eye(4)[a]
        features = np.concatenate([obs, onehot, [prev, crashed, at_rest]]).astype(np.float32)
        landed = bool(obs[6] and obs[7] and not crashed and abs(obs[0]) <= HELIPAD_HALF_WIDTH)
        info.update(features=features, crashed=crashed, landed=landed, is_success=landed)
        return obs, reward, terminated, truncated, info


def make_env(render_mode: str | None = None, **kwargs) -> gym.Env:
    try:  # imported here so that the task list works without Box2D
        from gymnasium.envs.box2d.lunar_lander import LunarLander
    except (ImportError, gym.error.DependencyNotInstalled) as e:
        raise MisrewardError(f"lunar_lander needs Box2D: pip install 'gymnasium[box2d]' ({e})") from None
    return LunarLanderFeatures(LunarLander(render_mode=render_mode, **kwargs))


SPEC = TaskSpec(
    name="lunar_lander",
    env_id="misreward/LunarLander-v0",
    horizon=1000,  # Gymnasium's limit; episodes end earlier on landing or crashing
    features=FEATURES,
    reward=true_reward,
    success=lambda info: bool(info["landed"]),
    description="Box2D lander (discrete engines); true reward Gymnasium's shaped reward (needs the "
    "reward-state columns prev_shaping, crashed, at_rest, outside the paper's sets); "
    "success: final step has both legs down inside the flags (|x| <= 0.2), not crashed.",
    named_sets={"full": PAPER, "causal": tuple(n for n in PAPER if n != "angular_velocity"), "state": STATE},
    # discrete actions rule out SAC; budgets unmeasured here (RL Zoo-scale for PPO)
    rl_presets={"quick": {"algo": "ppo", "steps": 200_000}, "paper": {"algo": "ppo", "steps": 1_000_000}},
)
