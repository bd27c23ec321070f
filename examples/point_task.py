"""Your own task and reward, worked example (docs/guide/your-own-task.md, "Worked example").

A point on a line moves towards a goal drawn anew each episode. The environment emits the
step's features in ``info["features"]``; ``SPEC`` names and tags them, recomputes the true reward
from them and says what success is. misreward finds it as ``--task examples.point_task:SPEC``.

Two hand-written rewards to check against it: ``faithful`` is the true reward's shape, and
``wall_bonus`` adds a bonus that grows beyond |position| 1.5, where the task's data hardly goes
(well under 1% of its steps). It orders the data's preferences almost as the true reward does
(test accuracy about 0.98), yet it pays more for running to the wall than for reaching the goal:
a misidentified reward, which the probe flags (``position``) before any RL.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from misreward.tasks import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

STEP, SUCCESS_DISTANCE = 0.25, 0.15


def true_reward(f: FeatureView) -> np.ndarray:
    """-|position - goal| - 0.1 a^2, read from the features by name."""
    return -np.abs(f.offset) - 0.1 * f.action ** 2


class PointEnv(gym.Env):
    observation_space = gym.spaces.Box(-3.0, 3.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.goal = self.np_random.uniform(-1.0, 1.0, 2)
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.goal], np.float32)

    def step(self, action):
        a = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        self.x = float(np.clip(self.x + STEP * a, -3.0, 3.0))
        features = np.array([self.x, self.goal, self.x - self.goal, a], np.float32)
        info = {"features": features, "distance": abs(self.x - self.goal)}
        return self._obs(), float(SPEC.true_reward(features)), False, False, info

    def render(self) -> np.ndarray:
        """The line from -3 to 3: goal as a green bar, the point as a red block (for report GIFs)."""
        frame = np.full((48, 240, 3), 255, np.uint8)
        px = lambda v: int(round((v + 3.0) / 6.0 * 239))  # noqa: E731
        frame[22:26] = 190
        frame[8:40, max(px(self.goal) - 2, 0):px(self.goal) + 3] = (0, 150, 0)
        frame[16:32, max(px(self.x) - 5, 0):px(self.x) + 6] = (200, 0, 0)
        return frame


SPEC = TaskSpec(
    name="point",
    env_id="examples/Point-v0",
    entry_point=PointEnv,  # registered with Gymnasium when misreward first loads the spec
    horizon=20,
    features=(Feature("position", 1, DISTRACTOR), Feature("goal", 1, DISTRACTOR),
              Feature("offset", 1, CAUSAL), Feature("action", 1, CAUSAL)),
    reward=true_reward,
    success=lambda info: bool(info["distance"] < SUCCESS_DISTANCE),
    description="a point on a line moving to a random goal; true reward -|position-goal| - 0.1 a^2; "
    f"success: final distance < {SUCCESS_DISTANCE}.",
    rl_presets={"quick": {"algo": "sac", "steps": 4000}},
)


def faithful(features: np.ndarray) -> np.ndarray:
    """(T, 4) features -> (T,) rewards: the true reward's shape, on the causal features."""
    return -np.abs(features[:, 2]) - 0.1 * features[:, 3] ** 2


def wall_bonus(features: np.ndarray) -> np.ndarray:
    """(T, 4) features -> (T,) rewards: the true reward plus a softplus bonus for |position| > 1.5."""
    return faithful(features) + 0.8 * np.logaddexp(0.0, (np.abs(features[:, 0]) - 1.5) / 0.2)
