"""Feeding and Itch Scratching: layouts, exact true rewards, food and scratch rules on hand-made
states, determinism, env checkers and offscreen frames."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from misreward import tasks
from misreward.errors import MisrewardError
from misreward.tasks.assistive.itch_scratching import is_scratch
from misreward.tasks.assistive.scripted import Feeder, Scratcher


def test_feeding_layout():
    spec = tasks.get("feeding")
    assert spec.dim == 40 and spec.horizon == 200 and len(spec.resolve("full")) == 40
    causal = spec.selected_columns("causal")
    assert len(causal) == 19 and causal[:3] == ["spoon_minus_mouth_0", "spoon_minus_mouth_1", "spoon_minus_mouth_2"]
    assert spec.columns[32:36] == ["foods_in_mouth", "foods_on_floor", "foods_hit_human", "sum_food_mouth_velocities"]
    assert spec.columns[39] == "robot_force_on_human" and spec.column_tags.count("distractor") == 21
    partial = spec.selected_columns("partial")
    assert len(partial) == 15 and not any(c.startswith("food") or c.startswith("sum_food") for c in partial)


def test_itch_layout_and_scratched_sets():
    spec = tasks.get("itch_scratching")
    assert spec.dim == 43 and spec.columns[42] == "scratched"
    assert [len(spec.resolve(s)) for s in ("full", "causal", "full_scratched", "causal_scratched")] == [42, 19, 43, 20]
    assert list(spec.resolve("causal+scratched")) == list(spec.resolve("causal_scratched"))
    assert spec.columns[29] == "tool_force" and spec.columns[41] == "prev_tool_force"
    assert spec.column_tags[3:7] == ["distractor"] * 4 and spec.column_tags[0] == "causal"


def _check_rewards(name, policy, seed=0):
    spec = tasks.get(name)
    env = gym.make(spec.env_id)
    env.reset(seed=seed)
    u, infos = env.unwrapped, []
    for t in range(spec.horizon):
        _, r, terminated, truncated, info = env.step(policy(u, t))
        assert info["features"].shape == (spec.dim,)
        assert spec.true_reward(info["features"]) == pytest.approx(r, abs=1e-4)
        infos.append(info)
    assert truncated and not terminated
    return infos


def test_feeding_true_reward_exact_and_scripted_feeder_succeeds():
    infos = _check_rewards("feeding", Feeder(), seed=1)
    f = np.stack([i["features"] for i in infos])
    assert f[:, 32].sum() == infos[-1]["foods_eaten"] >= 6 and tasks.get("feeding").success(infos[-1])
    assert infos[-1]["foods_spilled"] == f[:, 33].sum()
    rng = np.random.default_rng(0)
    random = _check_rewards("feeding", lambda u, t: rng.uniform(-1, 1, 7), seed=2)
    assert not tasks.get("feeding").success(random[-1])


def test_food_at_mouth_scores_20_spill_scores_minus_5():
    spec = tasks.get("feeding")
    env = tasks.make("feeding").unwrapped
    env.reset(seed=0)
    env.place_food(0, env.mouth)
    _, r, _, _, info = env.step(np.zeros(7))
    f = info["features"]
    assert f[32] == 1 and info["foods_eaten"] == 1 and info["reward_terms"]["food"] == 20
    assert f[35] == pytest.approx(9.81 * 0.01, rel=0.02)  # fell for one 10 ms substep before entering
    assert spec.true_reward(f) == pytest.approx(r, abs=1e-4)
    assert not env.alive[0]  # removed
    env.place_food(1, env.spoon_pos() + [0.0, -0.2, 0.1])  # 0.22 from the spoon
    _, r, _, _, info = env.step(np.zeros(7))
    f = info["features"]
    assert f[32] == 0 and f[33] == 1 and info["reward_terms"]["food"] == -5 and info["foods_spilled"] == 1
    assert spec.true_reward(f) == pytest.approx(r, abs=1e-4)


def test_food_touching_human_costs_1_once():
    spec = tasks.get("feeding")
    env = tasks.make("feeding").unwrapped
    env.reset(seed=0)
    for i in range(8):
        env.remove_food(i)
    env.set_arm(env.ik("tool_spoon", [0.55, 0.1, -0.1], z_axis=[0, 0, 1]))  # above the right thigh
    mujoco.mj_forward(env.model, env.data)
    env.place_food(0, [0.55, 0.1, -0.25 + 0.075 + 0.0049])  # resting on the thigh, 0.07 from the spoon
    hits = []
    for _ in range(3):
        _, r, _, _, info = env.step(np.zeros(7))
        hits.append(info["features"][34])
        assert spec.true_reward(info["features"]) == pytest.approx(r, abs=1e-4)
    assert hits == [1, 0, 0] and env.alive[0] and not env.active[0]


def test_scratch_rule_unit():
    target = np.zeros(3)
    assert is_scratch([0.01, 0, 0], 5.0, None, target)
    assert not is_scratch(None, 0.0, None, target)
    assert not is_scratch([0.03, 0, 0], 5.0, None, target)  # too far from the target
    assert not is_scratch([0.01, 0, 0], 5.0, [0.005, 0, 0], target)  # moved only 0.005
    assert not is_scratch([0.01, 0, 0], 10.5, None, target)  # force at target too high


def test_scratch_counts_only_when_all_three_conditions_hold():
    spec = tasks.get("itch_scratching")
    env = tasks.make("itch_scratching").unwrapped
    env.reset(seed=0)
    p0, p1, _ = env.limb_axis(env.limb)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = env.target - (p0 + ((env.target - p0) @ axis) * axis)
    n /= np.linalg.norm(n)

    def touch(along, depth):
        goal = env.target + along * axis + n * (0.01 - depth)
        env.set_arm(env.ik("tool_tip", goal, x_axis=-n, iters=300, q0=env.data.ctrl.copy()))
        mujoco.mj_forward(env.model, env.data)
        _, r, _, _, info = env.step(np.zeros(7))
        f = info["features"]
        assert spec.true_reward(f) == pytest.approx(r, abs=1e-4)
        return int(f[42]), float(f[29]), info
    s, force, _ = touch(0.0, 0.001)
    assert s == 1 and 0.5 < force < 10  # touching at the target, gently: the first scratch
    assert touch(0.0, 0.001)[0] == 0  # contact point has not moved
    s, _, info = touch(0.015, 0.001)
    assert s == 1 and info["scratches"] == 2 and info["reward_terms"]["scratch"] == 5
    s, force, info = touch(0.04, 0.001)
    assert s == 0 and force > 0.5 and info["force_at_target"] == 0  # touching, but away from the target
    s, force, _ = touch(0.0, 0.01)
    assert s == 0 and force > 10  # moved, at the target, but pressing too hard
    assert touch(0.0, 0.001)[0] == 1 and env.scratches == 3


def test_itch_true_reward_exact_and_scripted_scratcher_succeeds():
    infos = _check_rewards("itch_scratching", Scratcher(), seed=0)
    assert infos[-1]["scratches"] >= 25 and tasks.get("itch_scratching").success(infos[-1])
    f = np.stack([i["features"] for i in infos])
    assert f[:, 42].sum() == infos[-1]["scratches"]
    assert np.allclose(f[1:, 41], f[:-1, 29]) and np.allclose(f[1:, 37:40], f[:-1, 0:3], atol=1e-6)


@pytest.mark.parametrize("name", ["feeding", "itch_scratching"])
def test_deterministic_under_seed_and_pose_varies(name):
    def run(seed):
        env = tasks.make(name)
        env.reset(seed=seed)
        return np.stack([env.step(np.full(7, 0.5, np.float32))[4]["features"] for _ in range(10)])
    a, b = run(3), run(3)
    assert np.array_equal(a, b) and not np.array_equal(a, run(4))
    if name == "feeding":  # head orientation varies per episode
        assert not np.allclose(run(3)[0, 20:24], run(4)[0, 20:24])
    else:  # the itch target varies per episode
        assert not np.allclose(a[0, 10:13], run(4)[0, 10:13])


@pytest.mark.parametrize("name", ["feeding", "itch_scratching"])
def test_env_checkers_pass_and_bad_input_fails(name):
    gym_check_env(tasks.make(name).unwrapped, skip_render_check=True)
    sb3_check_env(tasks.make(name), warn=False)
    env = tasks.make(name).unwrapped
    env.reset(seed=0)
    with pytest.raises(MisrewardError, match="action must be 7 finite numbers"):
        env.step(np.zeros(6))
    with pytest.raises(MisrewardError, match="render_mode 'human' is not supported"):
        tasks.make(name, render_mode="human")


@pytest.mark.parametrize("name", ["feeding", "itch_scratching"])
def test_renders_rgb_frames_offscreen(name):
    env = tasks.make(name, render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except MisrewardError as e:
        pytest.skip(str(e))
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 20
    env.step(np.zeros(7, np.float32))
    assert not np.array_equal(frame, env.render()) or name == "itch_scratching"
    skin = (np.abs(frame.astype(int) - [222, 184, 153]).sum(-1) < 90).sum()
    assert skin > 500  # the human is in view
    env.close()


def test_scripted_experts_reach_the_success_thresholds():
    from misreward.tasks.assistive import scripted
    assert scripted.evaluate("feeding", 4, seed=10)["success"] == 1.0
    itch = scripted.evaluate("itch_scratching", 6, seed=10)
    assert itch["success"] >= 0.8 and itch["mean_return"] > 50


def test_spoon_press_pushes_into_the_person_in_every_episode_and_feeds_no_one():
    # The neck does not move with the head, so the press holds whatever the episode's head pose.
    from misreward.diagnostics.behaviours import rollout_behaviour
    from misreward.tasks.behaviours import get

    spec = tasks.get("feeding")
    traj = rollout_behaviour(spec, get("feeding")["spoon_press"], episodes=3, seed=0)
    cols = list(spec.columns)
    force = traj.features[:, :, cols.index("spoon_force_on_human")].sum(1)
    assert (force > 1000).all() and traj.features[:, :, cols.index("foods_in_mouth")].sum() == 0
    assert not traj.success.any() and (traj.rewards.sum(1) < -100).all()
