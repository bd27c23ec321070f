import numpy as np
import pytest

from misreward.diagnostics import symmetric_kl
from misreward.errors import MisrewardError


def test_two_gaussians_with_known_kl():
    rng = np.random.default_rng(0)
    mu = np.array([1.0, 0.0])  # N(0, I) vs N(mu, I): KL = |mu|^2 / 2 each way, symmetric |mu|^2 = 1
    p, q = rng.normal(size=(3000, 2)), rng.normal(size=(3000, 2)) + mu
    r = symmetric_kl(p, q, seed=0)
    assert r.symmetric == pytest.approx(1.0, abs=0.25)
    assert r.kl_pq == pytest.approx(0.5, abs=0.15) and r.kl_qp == pytest.approx(0.5, abs=0.15)
    # Bayes accuracy for a unit separation: Phi(0.5) = 0.691
    assert r["accuracy"] == pytest.approx(0.691, abs=0.04)
    assert r.symmetric == pytest.approx(r.kl_pq + r.kl_qp)


def test_same_distribution_gives_about_zero_and_chance_accuracy():
    rng = np.random.default_rng(1)
    r = symmetric_kl(rng.normal(size=(2000, 3)), rng.normal(size=(1200, 3)), seed=0)  # unequal counts
    assert abs(r.symmetric) < 0.1 and abs(r.kl_pq) < 0.1 and abs(r.kl_qp) < 0.1
    assert 0.4 < r.accuracy < 0.6


def test_trajectories_split_by_episode_and_ignore_padding():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(30, 20, 2))
    q = rng.normal(size=(30, 20, 2)) + np.array([2.0, 0.0])
    q[:, 10:] = 1e3  # padding beyond length 10: would make the classes trivially separable
    r = symmetric_kl(p, q, lengths_q=np.full(30, 10), seed=0)
    assert r.symmetric == pytest.approx(4.0, abs=1.2)
    assert r.n_test == 6 * 20 + 6 * 10  # 20% of the 30 trajectories per side, padding dropped
    assert r.symmetric == symmetric_kl(p, q, lengths_q=np.full(30, 10), seed=0).symmetric  # seeded


def test_bad_inputs():
    with pytest.raises(MisrewardError, match="width"):
        symmetric_kl(np.ones((10, 2)), np.ones((10, 3)))
    with pytest.raises(MisrewardError, match="NaN"):
        symmetric_kl(np.full((10, 2), np.nan), np.ones((10, 2)))
    with pytest.raises(MisrewardError, match="too few"):
        symmetric_kl(np.ones((2, 2)), np.ones((10, 2)))
