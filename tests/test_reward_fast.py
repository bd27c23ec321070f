"""The fast reward trainers: the compiled per-pair loop (same weights as the plain autograd loop),
the trajectory-subset sampler, cross-validated budgets, the output-bias option, and the hashes of
existing configs."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from misreward import teachers
from misreward.artifacts import config_hash, to_jsonable
from misreward.data.pairs import all_pairs
from misreward.errors import MisrewardError
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, _pair_table, evaluate, pair_logits, train_reward


def ragged_data(n=8, t=8, d=4, seed=0):
    """Varied lengths, pairs in both orientations, soft labels: every path of the per-pair loop."""
    rng = np.random.default_rng(seed)
    features = (rng.normal(size=(n, t, d)) * 2 + 1).astype(np.float32)
    lengths = rng.integers(2, t + 1, n)
    pairs = all_pairs(n)
    pairs[::3] = pairs[::3, ::-1]
    returns = (features[..., 0] * (np.arange(t) < lengths[:, None])).sum(1)
    labels = 1 / (1 + np.exp(returns[pairs[:, 0]] - returns[pairs[:, 1]]))
    return PreferenceSet(features, pairs, labels.astype(np.float32), lengths)


def linear_data(n, seed, t=20, d=6, teacher="oracle"):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, t, d)).astype(np.float32) + rng.normal(size=(n, 1, d)).astype(np.float32)
    labelling = teachers.label(features[..., 0] - 0.5 * features[..., 1], all_pairs(n), teacher, seed)
    return PreferenceSet(features, labelling.pairs, labelling.labels)


def plain_loop(data, config, seed, epochs):
    """Alg. 1 with autograd: one forward, backward and Adam step per pair, in the trainer's order."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mask = np.arange(data.features.shape[1])[None, :] < data.lengths[:, None]
    steps = data.features[mask]
    std = steps.std(0) if config.normalize else None
    model = RewardModel([f"f{i}" for i in range(data.features.shape[2])], config.hidden,
                        steps.mean(0) if config.normalize else None, std, output_bias=config.output_bias)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    labels = data.tensors()[3]
    for _ in range(epochs):
        for k in torch.as_tensor(rng.permutation(len(labels))):
            loss = F.binary_cross_entropy_with_logits(pair_logits(model, data, k[None]), labels[k[None]])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return model


@pytest.mark.parametrize("hidden, normalize, output_bias", [((16, 8), False, True), ((12,), True, False), ((), True, True)])
def test_compiled_per_pair_loop_gives_the_plain_loops_weights(hidden, normalize, output_bias):
    data = ragged_data()
    config = RewardConfig(hidden=hidden, lr=0.01, batch_pairs=1, normalize=normalize, output_bias=output_bias,
                          max_epochs=3, patience=3)
    model, metrics = train_reward(data, data, [f"f{i}" for i in range(4)], config, seed=5)
    reference = plain_loop(data, config, 5, metrics["best_epoch"])
    assert metrics["best_epoch"] >= 2  # hundreds of updates were compared, not a handful
    for (name, a), b in zip(model.state_dict().items(), reference.state_dict().values()):
        assert torch.allclose(a, b, rtol=0, atol=1e-6), name


@pytest.mark.parametrize("batch_pairs", [1, 16])
def test_flushing_denormals_leaves_a_rewards_outputs_the_same(monkeypatch, batch_pairs):
    data = ragged_data(n=12, d=5)
    data.features[..., 4] = 0  # an always-zero column, like Reacher's fingertip_minus_target_2
    config = RewardConfig(hidden=(16, 8), lr=0.01, batch_pairs=batch_pairs, normalize=False, max_epochs=30, patience=30)
    models = {}
    for flush in ("1", "0"):
        monkeypatch.setenv("MISREWARD_FLUSH_DENORMALS", flush)
        models[flush] = train_reward(data, data, [f"f{i}" for i in range(5)], config, seed=3)[0]
    x = torch.as_tensor(data.features)
    assert torch.equal(models["1"](x), models["0"](x))


def test_trajectory_sampler_learns_and_finds_every_labelled_pair():
    train, val, test = linear_data(40, 1), linear_data(12, 2), linear_data(20, 3)
    config = RewardConfig(hidden=(32,), lr=3e-3, max_epochs=60, sampler="trajectories", batch_pairs=64)
    model, metrics = train_reward(train, val, [f"f{i}" for i in range(6)], config, seed=0)
    assert metrics["train_accuracy"] > 0.95 and evaluate(model, test)["accuracy"] > 0.93
    # a skipping teacher leaves some pairs out, a repeated label adds a second copy of a pair
    sparse = linear_data(15, 4, teacher="skip:quantile=0.3")
    pairs = np.concatenate([sparse.pairs, sparse.pairs[:3]])
    table = _pair_table(pairs, 15).numpy()
    assert table.shape == (2, 15, 15)
    copy, first, second = np.nonzero(table >= 0)
    assert sorted(table[copy, first, second]) == list(range(len(pairs)))
    assert (pairs[table[copy, first, second]] == np.stack([first, second], 1)).all()
    model, _ = train_reward(sparse, val, [f"f{i}" for i in range(6)], config, seed=0)
    assert evaluate(model, test)["accuracy"] > 0.8


def test_cross_validated_budget_trains_that_many_epochs_on_all_training_pairs():
    train, val = linear_data(24, 5), linear_data(4, 6)
    config = RewardConfig(hidden=(16,), lr=3e-2, max_epochs=40, patience=4, folds=3)
    _, metrics = train_reward(train, val, [f"f{i}" for i in range(6)], config, seed=1)
    cv = metrics["cross_validation"]
    assert cv["folds"] == 3 and len(cv["val_loss"]) == 40  # every fold ran max_epochs
    assert cv["epochs"] == int(np.argmin(cv["val_loss"])) + 1 == metrics["epochs"] == metrics["best_epoch"]
    assert len(metrics["history"]) == cv["epochs"] and metrics["n_train_pairs"] == len(train.pairs)
    for folds in (1, 25):
        with pytest.raises(MisrewardError, match="folds must be 0"):
            train_reward(train, val, [f"f{i}" for i in range(6)], RewardConfig(folds=folds), seed=1)


def test_cross_validation_by_accuracy_picks_the_earliest_best_pooled_accuracy():
    train, val = linear_data(24, 5), linear_data(4, 6)
    config = RewardConfig(hidden=(16,), lr=3e-2, max_epochs=30, folds=3, cv_metric="accuracy")
    _, metrics = train_reward(train, val, [f"f{i}" for i in range(6)], config, seed=1)
    cv = metrics["cross_validation"]
    by_loss = train_reward(train, val, [f"f{i}" for i in range(6)], RewardConfig(**{**vars(config), "cv_metric": "loss"}), seed=1)[1]
    assert cv["metric"] == "accuracy" and len(cv["val_accuracy"]) == 30
    assert cv["epochs"] == int(np.argmax(cv["val_accuracy"])) + 1 == metrics["epochs"]
    assert by_loss["cross_validation"]["val_accuracy"] == cv["val_accuracy"]  # the same folds, another pick
    assert by_loss["epochs"] == int(np.argmin(cv["val_loss"])) + 1
    with pytest.raises(MisrewardError, match="reward.cv_metric must be one of loss, accuracy"):
        train_reward(train, val, [f"f{i}" for i in range(6)], RewardConfig(folds=3, cv_metric="auc"), seed=1)


def test_output_bias_option_round_trips_and_old_files_keep_their_bias(tmp_path):
    model = RewardModel(["a", "b"], (8,), output_bias=False)
    assert model.net[-1].bias is None and len(list(model.parameters())) == 3
    model.save(tmp_path / "nobias")
    loaded = RewardModel.load(tmp_path / "nobias")
    x = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    assert loaded.net[-1].bias is None and np.allclose(loaded.predict(x), model.predict(x))
    RewardModel(["a", "b"], (8,)).save(tmp_path / "bias")
    assert "output_bias" not in (tmp_path / "bias" / "reward_model.json").read_text()
    assert RewardModel.load(tmp_path / "bias").net[-1].bias is not None


def test_existing_configs_keep_their_hashes_and_new_fields_show_when_set():
    # the hashes these configs had before the sampler, folds and output_bias fields existed
    assert config_hash(RewardConfig()) == "fc299eb86ec5"
    assert config_hash(RewardConfig(batch_pairs=1, lr=0.01, normalize=False)) == "428b4e42ca40"
    assert config_hash({"reward": RewardConfig(hidden=())}) == "343f41669633"
    record = to_jsonable(RewardConfig(sampler="trajectories", folds=5, output_bias=False))
    assert record["sampler"] == "trajectories" and record["folds"] == 5 and record["output_bias"] is False
    assert "cv_metric" not in record and to_jsonable(RewardConfig(folds=5, cv_metric="accuracy"))["cv_metric"] == "accuracy"
    with pytest.raises(MisrewardError, match="reward.sampler must be one of pairs, trajectories"):
        train_reward(ragged_data(), ragged_data(), [f"f{i}" for i in range(4)], RewardConfig(sampler="triplets"))
    with pytest.raises(MisrewardError, match="itself"):
        PreferenceSet(np.zeros((3, 2, 1), np.float32), np.array([[1, 1]]), np.array([1.0]))
