import numpy as np
import pytest
import torch
import torch.nn.functional as F

from misreward import teachers
from misreward.data.pairs import all_pairs
from misreward.errors import MisrewardError
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, evaluate, pair_logits, train_reward


def linear_data(n, seed, t=20, d=6):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, t, d)).astype(np.float32) + rng.normal(size=(n, 1, d)).astype(np.float32)
    rewards = features[..., 0] - 0.5 * features[..., 1]
    labelling = teachers.label(rewards, all_pairs(n))
    return PreferenceSet(features, labelling.pairs, labelling.labels)


def test_batched_pair_logits_equal_a_per_pair_loop():
    data = linear_data(12, 0)
    model = RewardModel([f"f{i}" for i in range(6)], (16,))
    batched = pair_logits(model, data)
    feats = torch.as_tensor(data.features)
    loop = torch.stack([model(feats[j]).sum() - model(feats[i]).sum() for i, j in data.pairs])
    assert torch.allclose(batched, loop, atol=1e-5)


def test_learns_a_linear_reward_with_high_test_accuracy():
    train, val, test = linear_data(40, 1), linear_data(12, 2), linear_data(20, 3)
    model, metrics = train_reward(train, val, [f"f{i}" for i in range(6)], RewardConfig(hidden=(32,), lr=3e-3, max_epochs=60), seed=0)
    assert metrics["train_accuracy"] > 0.95
    assert evaluate(model, test)["accuracy"] > 0.93
    assert metrics["epochs"] <= 60 and 1 <= metrics["best_epoch"] <= metrics["epochs"]


def test_early_stopping_keeps_best_validation_weights():
    train, val = linear_data(30, 4), linear_data(8, 5)
    cfg = RewardConfig(hidden=(64, 64), lr=3e-2, max_epochs=100, patience=3)
    model, metrics = train_reward(train, val, [f"f{i}" for i in range(6)], cfg, seed=0)
    best = min(h["val_loss"] for h in metrics["history"])
    assert metrics["val_loss"] == pytest.approx(best, rel=1e-5)
    assert metrics["epochs"] - metrics["best_epoch"] == 3 or metrics["epochs"] == 100


def test_linear_model_and_seeded_determinism():
    train, val = linear_data(20, 6), linear_data(8, 7)
    cfg = RewardConfig(hidden=(), max_epochs=5)
    m1, a = train_reward(train, val, [f"f{i}" for i in range(6)], cfg, seed=3)
    m2, b = train_reward(train, val, [f"f{i}" for i in range(6)], cfg, seed=3)
    assert len(list(m1.parameters())) == 2  # one Linear layer
    assert a["val_loss"] == b["val_loss"]


def test_soft_labels_are_accepted_and_ties_excluded_from_accuracy():
    data = linear_data(10, 8)
    data = PreferenceSet(data.features, data.pairs, np.full(len(data.pairs), 0.5, np.float32))
    model = RewardModel([f"f{i}" for i in range(6)], ())
    result = evaluate(model, data)
    assert np.isnan(result["accuracy"])
    assert result["loss"] == pytest.approx(F.binary_cross_entropy_with_logits(pair_logits(model, data), torch.full((45,), 0.5)).item(), rel=1e-5)



def test_accuracy_is_an_exact_ratio():
    """9 of 10 pairs right is 0.9 exactly (the verdict's threshold), not float32's 0.89999998."""
    data = linear_data(5, 3)
    model = RewardModel([f"f{i}" for i in range(6)], ())
    labels = (pair_logits(model, data) > 0).numpy().astype(np.float32)
    labels[0] = 1 - labels[0]
    assert evaluate(model, PreferenceSet(data.features, data.pairs, labels))["accuracy"] == 0.9

def test_save_load_round_trip_and_width_check(tmp_path):
    model = RewardModel(["a", "b", "c"], (8,), mean=np.array([1.0, 2, 3]), std=np.array([2.0, 2, 2]))
    model.save(tmp_path)
    loaded = RewardModel.load(tmp_path)
    x = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    assert np.allclose(model.predict(x), loaded.predict(x))
    with pytest.raises(MisrewardError, match="expects 3"):
        loaded.predict(np.zeros((5, 4), np.float32))
    (tmp_path / "reward_model.pt").write_bytes(b"garbage")
    with pytest.raises(MisrewardError, match="corrupt reward model"):
        RewardModel.load(tmp_path)


def test_bad_pairs_and_labels_are_rejected():
    feats = np.zeros((4, 3, 2), np.float32)
    with pytest.raises(MisrewardError, match="pair indices"):
        PreferenceSet(feats, np.array([[0, 4]]), np.array([1.0]))
    with pytest.raises(MisrewardError, match="probabilities"):
        PreferenceSet(feats, np.array([[0, 1]]), np.array([2.0]))
