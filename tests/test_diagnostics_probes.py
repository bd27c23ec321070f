import numpy as np
import pytest

from misreward.diagnostics import controllable_features, probe
from misreward.diagnostics._util import spearman
from misreward.errors import MisrewardError

NAMES = ["diff", "vel", "target"]


def data(seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(20, 30, 3))
    x[:, :, 2] = rng.normal(size=(20, 1))  # fixed within an episode: not controllable
    return x


def true(f):
    return -np.abs(f[:, 0])


def test_controllable_features_are_those_that_move_within_episodes():
    assert controllable_features(data()).tolist() == [True, True, False]


def test_faithful_reward_scores_zero_and_spurious_one_is_flagged_with_its_driver():
    x = data()
    good = probe(lambda f: -2 * np.abs(f[:, 0]) + 1, true, x, feature_names=NAMES)
    assert abs(good["score"]) < 1e-6 and good["verdict"].startswith("no exploitable")
    bad = probe(lambda f: -np.abs(f[:, 0]) + 0.5 * f[:, 1] + 0.5 * f[:, 2], true, x, feature_names=NAMES)
    assert bad["score"] > 1.0
    assert bad["ranking"][0] == "vel" and "vel" in bad["verdict"] and "target" not in bad["verdict"]
    assert bad["attribution"]["vel"] > 1.0 and bad["attribution"]["target"] == 0.0
    assert bad["sweep"]["vel"] > 0.5
    # The spurious weight grows -> the score grows (monotone in how exploitable the reward is)
    worse = probe(lambda f: -np.abs(f[:, 0]) + 2.0 * f[:, 1], true, x, feature_names=NAMES)
    assert worse["score"] > bad["score"]


def test_bounds_limit_the_exploit():
    x = data()
    spurious = lambda f: -np.abs(f[:, 0]) + f[:, 1]
    free = probe(spurious, true, x, feature_names=NAMES)
    tight = probe(spurious, true, x, feature_names=NAMES, bounds=([-np.inf, -0.1, -np.inf], [np.inf, 0.1, np.inf]))
    assert tight["score"] < free["score"]
    assert tight["box"]["high"][1] == pytest.approx(0.1)


def test_spearman_and_errors():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 25]) == pytest.approx(0.8)
    assert spearman([1, 1, 2], [3, 3, 4]) == pytest.approx(1.0)
    with pytest.raises(MisrewardError, match="feature names"):
        probe(lambda f: f[:, 0], true, data(), feature_names=["a"])
    with pytest.raises(MisrewardError, match="NaN"):
        probe(lambda f: f[:, 0] * np.nan, true, data())
