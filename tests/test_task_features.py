"""True rewards read features by name: bit-identical to the column-indexed rewards they replaced,
and unchanged when a feature is inserted into a copy of a spec."""

import dataclasses

import numpy as np
import pytest

from misreward import tasks
from misreward.errors import MisrewardError
from misreward.tasks import DISTRACTOR, Feature
from misreward.tasks.assistive.feeding import W, preferences

TASKS = ["reacher", "lunar_lander", "half_cheetah", "feeding", "itch_scratching"]


def _lunar(features):
    f = np.asarray(features, dtype=np.float64)
    shaping = (-100 * np.hypot(f[..., 0], f[..., 1]) - 100 * np.hypot(f[..., 2], f[..., 3])
               - 100 * np.abs(f[..., 4]) + 10 * f[..., 6] + 10 * f[..., 7])
    r = shaping - f[..., 12] - 0.30 * f[..., 10] - 0.03 * (f[..., 9] + f[..., 11])
    r = np.where(f[..., 13] > 0.5, -100.0, r)
    return np.where(f[..., 14] > 0.5, 100.0, r)


def _feeding(features):
    f = np.asarray(features, dtype=np.float64)
    ee_speed = np.linalg.norm(f[..., 0:3] - f[..., 36:39], axis=-1) / 0.1
    food = 20.0 * f[..., 32] - 5.0 * f[..., 33]
    return (-W["distance"] * np.linalg.norm(f[..., 7:10], axis=-1) - W["action"] * np.linalg.norm(f[..., 25:32], axis=-1)
            + food + preferences(ee_speed, f[..., 39], f[..., 24], f[..., 34], f[..., 35]))


def _itch(features):
    f = np.asarray(features, dtype=np.float64)
    ee_speed = np.linalg.norm(f[..., 0:3] - f[..., 37:40], axis=-1) / 0.1
    return (-np.linalg.norm(f[..., 7:10], axis=-1) - 0.01 * np.linalg.norm(f[..., 30:37], axis=-1)
            + 5.0 * f[..., 42] + preferences(ee_speed, f[..., 40], f[..., 29]))


# The column-indexed true rewards as they were before named access, kept as the reference.
COLUMN_REWARDS = {
    "reacher": lambda f: -np.linalg.norm(f[..., 8:11], axis=-1) - np.sum(f[..., 11:13] ** 2, axis=-1),
    "lunar_lander": _lunar,
    "half_cheetah": lambda f: (1.0 * np.asarray(f, np.float64)[..., 17]
                               - 0.1 * np.sum(np.asarray(f, np.float64)[..., 18:24] ** 2, axis=-1)),
    "feeding": _feeding,
    "itch_scratching": _itch,
}


def _rows(spec, n=300, seed=0):
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, spec.dim)).astype(np.float32)
    for name in ("crashed", "at_rest", "scratched"):  # 0/1 columns take both branches
        if name in spec.blocks:
            rows[:, spec.blocks[name]] = rng.integers(0, 2, (n, 1))
    return rows


@pytest.mark.parametrize("name", TASKS)
def test_named_reward_is_bit_identical_to_the_column_indexed_one(name):
    spec = tasks.get(name)
    for rows in (_rows(spec), _rows(spec).astype(np.float64), _rows(spec, 12).reshape(3, 4, spec.dim)):
        new, old = spec.true_reward(rows), COLUMN_REWARDS[name](rows)
        assert new.dtype == old.dtype and new.shape == rows.shape[:-1] and new.tobytes() == old.tobytes()


def _steps(name, n=5):
    env = tasks.make(name)
    env.reset(seed=0)
    env.action_space.seed(0)
    infos = [env.step(env.action_space.sample())[4] for _ in range(n)]
    env.close()
    return infos


@pytest.mark.parametrize("name", TASKS)
def test_inserting_a_feature_leaves_true_reward_and_success_unchanged(name):
    spec = tasks.get(name)
    at = len(spec.features) // 2
    wider = dataclasses.replace(spec, features=spec.features[:at] + (Feature("extra", 2, DISTRACTOR),) + spec.features[at:])
    col = spec.blocks[spec.features[at].name].start

    def insert(features):
        return np.insert(features, [col, col], np.float32(7.5), axis=-1)

    rows = _rows(spec)
    assert wider.dim == spec.dim + 2 and wider.true_reward(insert(rows)).tobytes() == spec.true_reward(rows).tobytes()
    for info in _steps(name):  # real steps: reward and success from the wider features match
        wide_info = {**info, "features": insert(info["features"])}
        assert wider.true_reward(wide_info["features"]) == spec.true_reward(info["features"])
        assert wider.success(wide_info) == spec.success(info)


def test_view_reads_blocks_by_name_and_refuses_a_wrong_width():
    spec = tasks.get("reacher")
    rows = _rows(spec, 4)
    view = spec.view(rows)
    assert np.array_equal(view.fingertip_minus_target, rows[:, 8:11]) and view.vel.shape == (4, 2)
    with pytest.raises(AttributeError, match="no feature 'speed'"):
        view.speed
    with pytest.raises(MisrewardError, match="has 13 feature columns; got features of shape"):
        spec.true_reward(rows[:, :12])
