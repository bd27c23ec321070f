import numpy as np

from misreward.data.rollouts import noise_injection, rollout


def zero_policy(obs):
    return np.zeros((len(obs), 2), np.float32)


def test_epsilon_greedy_replaces_the_expected_fraction_of_actions():
    for eps in (0.0, 0.3, 1.0):
        tr = rollout("reacher", zero_policy, 8, epsilon=eps, seed=1)
        torque = tr.features[:, :, 11:13]
        frac = (np.abs(torque).sum(-1) > 0).mean()
        assert abs(frac - eps) < 0.06, (eps, frac)  # 400 steps: 3 sigma ~ 0.07
        assert np.allclose(tr.rewards, -np.linalg.norm(tr.features[:, :, 8:11], axis=-1) - (torque**2).sum(-1), atol=1e-5)


def test_noise_injection_balances_epsilons_and_is_seeded():
    a = noise_injection("reacher", zero_policy, 14, [0.0, 0.5, 1.0], seed=2)
    b = noise_injection("reacher", zero_policy, 14, [0.0, 0.5, 1.0], seed=2)
    assert list(np.unique(a.source, return_counts=True)[1]) == [5, 5, 4]
    assert np.array_equal(a.features, b.features)
    # Different episodes: targets differ between trajectories.
    assert len(np.unique(a.features[:, 0, 4])) == 14
