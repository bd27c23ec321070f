import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from misreward import tasks
from misreward.errors import MisrewardError


def test_feature_layout_matches_paper():
    spec = tasks.get("reacher")
    assert spec.dim == 13 and spec.horizon == 50
    causal = spec.selected_columns("causal")
    assert causal == ["fingertip_minus_target_0", "fingertip_minus_target_1", "fingertip_minus_target_2", "torque_0", "torque_1"]
    assert spec.column_tags.count("distractor") == 8
    assert list(spec.resolve("causal+vel_1")) == [7, 8, 9, 10, 11, 12]
    assert list(spec.resolve(["target", "torque"])) == [4, 5, 11, 12]


def test_unknown_names_fail_with_one_line():
    spec = tasks.get("reacher")
    with pytest.raises(MisrewardError, match="unknown feature or feature set 'velocity'"):
        spec.resolve("causal+velocity")
    with pytest.raises(MisrewardError, match="unknown task 'reachr'"):
        tasks.get("reachr")


def test_true_reward_from_features_equals_env_reward_and_success_rule():
    spec = tasks.get("reacher")
    env = gym.make("misreward/Reacher-v0")
    env.reset(seed=3)
    env.action_space.seed(3)
    for t in range(50):
        _, r, terminated, truncated, info = env.step(env.action_space.sample())
        f = info["features"]
        assert f.shape == (13,)
        assert spec.true_reward(f) == pytest.approx(r, abs=1e-5)
        assert info["distance"] == pytest.approx(np.linalg.norm(f[8:11]), abs=1e-6)
        assert info["is_success"] == (info["distance"] < 0.05)
    assert truncated and not terminated and t == 49


def test_deterministic_under_seed():
    def run(seed):
        env = tasks.make("reacher")
        env.reset(seed=seed)
        return np.stack([env.step(np.array([0.3, -0.2]))[4]["features"] for _ in range(10)])
    assert np.array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_env_checkers_pass():
    gym_check_env(tasks.make("reacher").unwrapped, skip_render_check=True)
    sb3_check_env(tasks.make("reacher"), warn=False)
