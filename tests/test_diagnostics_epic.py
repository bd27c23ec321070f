import numpy as np
import pytest

from misreward.diagnostics import epic_distance, feature_reward, transitions
from misreward.errors import MisrewardError
from misreward.tasks import reacher

GAMMA = 0.9


def coverage(n=600, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.uniform(-1, 1, size=(n, 2)), rng.normal(size=(n, 3))


def R(s, a, s2):  # depends on s, a and s', so the general (per-state) canonicalisation runs
    return np.sin(s2[:, 0]) + a[:, 0] * s2[:, 1] - 0.5 * (a ** 2).sum(1) + 0.3 * s[:, 2] ** 2


def phi(s):
    return s[:, 0] ** 2 + np.cos(s[:, 1]) + 2 * s[:, 2]


def shaped(s, a, s2):
    return 2.5 * R(s, a, s2) + 3.0 + GAMMA * phi(s2) - phi(s)


def other(s, a, s2):
    return s2[:, 2] * a[:, 1] + s[:, 0]


def test_identity_shaping_negation_symmetry_and_range():
    cov = coverage()
    kw = dict(gamma=GAMMA, n_mean_samples=64, bootstrap=200, seed=1)
    assert epic_distance(R, R, *cov, **kw).distance == pytest.approx(0.0, abs=1e-6)
    d_shaped = epic_distance(R, shaped, *cov, **kw)
    assert d_shaped.distance == pytest.approx(0.0, abs=1e-6)
    assert d_shaped["high"] < 1e-5
    assert epic_distance(R, lambda s, a, s2: -R(s, a, s2), *cov, **kw).distance == pytest.approx(1.0, abs=1e-6)
    ab, ba = epic_distance(R, other, *cov, **kw), epic_distance(other, R, *cov, **kw)
    assert ab.distance == pytest.approx(ba.distance, abs=1e-12)
    assert 0.2 < ab.distance < 0.9  # genuinely different rewards: clearly non-zero
    assert ab.low <= ab.distance <= ab.high and ab.high - ab.low < 0.2
    for seed in range(3):
        d = epic_distance(lambda s, a, s2, k=seed: np.random.default_rng(k).normal(size=len(s)), other, *coverage(200, seed), bootstrap=0).distance
        assert 0.0 <= d <= 1.0


def test_shaping_alone_is_not_a_difference_but_raw_correlation_would_say_so():
    cov = coverage(800, 3)
    # Without canonicalisation the shaped reward is far from R; EPIC removes the shaping.
    raw = np.corrcoef(R(*cov), shaped(*cov))[0, 1]
    assert raw < 0.8
    assert epic_distance(R, shaped, *cov, gamma=GAMMA, bootstrap=0).distance < 1e-6


def test_feature_adapter_and_transitions_on_reacher_features():
    rng = np.random.default_rng(0)
    f = rng.normal(size=(4, 6, 13)).astype(np.float32)
    acts = [11, 12]
    obs, act, nxt = transitions(f, lengths=[6, 6, 3, 6], action_columns=acts)
    assert obs.shape == (5 + 5 + 2 + 5, 11) and act.shape == (17, 2) and nxt.shape == (17, 11)
    np.testing.assert_array_equal(obs[1], nxt[0])  # s_{t+1} of one step is s of the next
    R_true = feature_reward(reacher.SPEC.true_reward, acts, 13)
    np.testing.assert_allclose(R_true(obs, act, nxt)[:5], reacher.SPEC.true_reward(f[0, 1:]), rtol=1e-6)
    scaled = feature_reward(lambda x: 4 * reacher.SPEC.true_reward(x) - 7, acts, 13)
    assert epic_distance(R_true, scaled, obs, act, nxt, bootstrap=0).distance < 1e-3
    torque_lover = feature_reward(lambda x: (x[:, 11:13] ** 2).sum(1), acts, 13)
    assert epic_distance(R_true, torque_lover, obs, act, nxt, bootstrap=0).distance > 0.6


def test_bad_inputs():
    s, a, s2 = coverage(10)
    with pytest.raises(MisrewardError, match="same number"):
        epic_distance(R, R, s, a[:5], s2)
    s_nan = s.copy()
    s_nan[0, 0] = np.nan
    with pytest.raises(MisrewardError, match="NaN"):
        epic_distance(R, R, s_nan, a, s2)
    with pytest.raises(MisrewardError, match=r"\(B,\)"):
        epic_distance(R, lambda s, a, s2: np.ones(3), s, a, s2)
    with pytest.raises(MisrewardError, match="gamma"):
        epic_distance(R, R, s, a, s2, gamma=2.0)
