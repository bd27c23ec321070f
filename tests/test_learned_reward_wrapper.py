import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from misreward import tasks
from misreward.policy.wrappers import LearnedReward, LearnedRewardVecEnv


def reward_fn(x):
    return 10 * x[:, 0] - x[:, 1]


def test_vec_wrapper_scores_all_envs_in_one_call_and_keeps_true_reward():
    spec = tasks.get("reacher")
    columns = spec.resolve(["vel_0", "torque_0"])
    calls = []
    venv = LearnedRewardVecEnv(make_vec_env(spec.env_id, n_envs=3, seed=0), lambda x: calls.append(len(x)) or reward_fn(x), columns)
    obs = venv.reset()
    for _ in range(60):  # crosses the 50-step auto-reset
        actions = np.random.default_rng(0).uniform(-1, 1, (3, 2))
        obs2, rew, done, infos = venv.step(actions)
        feats = np.stack([i["features"] for i in infos])
        assert np.allclose(rew, reward_fn(feats[:, columns]), atol=1e-5)
        assert np.allclose([i["true_reward"] for i in infos], spec.true_reward(feats), atol=1e-5)
        assert obs2.shape == obs.shape == (3, 10)  # the policy sees Reacher's own observation
    assert calls == [3] * 60


def test_gym_wrapper_replaces_reward():
    spec = tasks.get("reacher")
    env = LearnedReward(tasks.make("reacher"), reward_fn, spec.resolve(["vel_0", "torque_0"]))
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([0.5, 0.1]))
    f = info["features"]
    assert r == np.float32(10 * f[6] - f[11]) or abs(r - (10 * f[6] - f[11])) < 1e-5
    assert abs(info["true_reward"] - spec.true_reward(f)) < 1e-5
