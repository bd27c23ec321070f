"""Reward training that goes on after a stop: killed part-way through an epoch, a rerun from its
saved state ends with the weights, history and metrics of an unbroken training, for every sampler
and with cross-validated folds; a state of other data, a damaged one or a crafted pickle is
ignored (one warning) and training starts over; the pipeline's reward stage keeps it beside the
stage, and a bundle carries it to another machine, unfinished or as a finished reward's final state."""

import json
import tarfile

import pytest
import torch

from misreward.artifacts import run_stage
from misreward.errors import MisrewardError
from misreward.pipeline.stages import resumable_reward
from misreward.reward import train as reward_train
from misreward.reward.model import RewardModel
from misreward.reward.train import EPOCHS_FILE, TRAINING_FILE, RewardConfig, train_reward
from misreward.stage_bundles import export_stages, import_stages, under_way
from test_no_code_on_disk import Payload
from test_reward_fast import linear_data, ragged_data

NAMES = [f"f{i}" for i in range(6)]


class Killed(Exception):
    """What the test raises where a kill would land: inside an epoch's validation."""


def killed_after(monkeypatch, calls):
    """Make the ``calls``-th validation (counting from 1) raise, as a kill mid-training would."""
    real, count = reward_train.evaluate, {"n": 0}

    def evaluate(model, data):
        count["n"] += 1
        if count["n"] == calls:
            raise Killed
        return real(model, data)
    monkeypatch.setattr(reward_train, "evaluate", evaluate)


def same(a, b):
    (ma, xa), (mb, xb) = a, b
    assert all(torch.equal(p, q) for p, q in zip(ma.state_dict().values(), mb.state_dict().values()))
    drop = lambda m: {k: v for k, v in m.items() if k != "seconds"}  # noqa: E731
    assert drop(xa) == drop(xb)


@pytest.mark.parametrize("config", [
    RewardConfig(hidden=(16, 8), lr=1e-2, batch_pairs=1, max_epochs=12, patience=3),  # the paper's per-pair loop
    RewardConfig(hidden=(16,), lr=3e-2, batch_pairs=8, max_epochs=12, patience=3),
    RewardConfig(hidden=(16,), lr=3e-2, batch_pairs=8, max_epochs=12, sampler="trajectories"),
    RewardConfig(hidden=(8,), lr=3e-2, batch_pairs=8, max_epochs=6, folds=3),  # kill in a fold, after others ended
], ids=["per-pair", "pairs", "trajectories", "folds"])
def test_a_killed_training_goes_on_to_the_unbroken_weights(config, tmp_path, monkeypatch):
    train, val = linear_data(12, 5), linear_data(4, 6)
    unbroken = train_reward(train, val, NAMES, config, seed=3)
    kill_at = 8 if config.folds else 5
    with monkeypatch.context() as m:
        killed_after(m, kill_at)
        with pytest.raises(Killed):
            train_reward(train, val, NAMES, config, seed=3, resume=tmp_path, save_every=0)
    epochs = json.loads((tmp_path / EPOCHS_FILE).read_text())
    assert len(epochs) == kill_at - 1  # every finished epoch saved
    if config.folds:
        assert [e["fit"] for e in epochs] == [0] * 6 + [1]  # the first fold ended, the second was under way
    resumed = train_reward(train, val, NAMES, config, seed=3, resume=tmp_path, save_every=0)
    same(resumed, unbroken)
    assert resumed[1]["epochs"] > 2 and 0 < resumed[1]["best_epoch"] <= config.max_epochs


def test_the_paper_loop_on_ragged_trajectories_resumes_mid_way_through(tmp_path, monkeypatch):
    data = ragged_data()
    config = RewardConfig(hidden=(12,), lr=1e-2, batch_pairs=1, max_epochs=8, patience=8)
    unbroken = train_reward(data, data, [f"f{i}" for i in range(4)], config, seed=0)
    for kill_at in (3, 6):  # killed twice, each time going on from the last save
        with monkeypatch.context() as m:
            killed_after(m, kill_at)
            with pytest.raises(Killed):
                train_reward(data, data, [f"f{i}" for i in range(4)], config, seed=0, resume=tmp_path, save_every=0)
    same(train_reward(data, data, [f"f{i}" for i in range(4)], config, seed=0, resume=tmp_path, save_every=0), unbroken)


def test_a_state_of_other_data_a_damaged_or_a_crafted_one_starts_over(tmp_path, monkeypatch, caplog):
    train, val = linear_data(12, 5), linear_data(4, 6)
    config = RewardConfig(hidden=(8,), lr=3e-2, batch_pairs=8, max_epochs=6)
    with monkeypatch.context() as m:
        killed_after(m, 4)
        with pytest.raises(Killed):
            train_reward(train, val, NAMES, config, seed=1, resume=tmp_path, save_every=0)
    marker = tmp_path / "RAN"
    good = torch.load(tmp_path / TRAINING_FILE, weights_only=True)

    def keyed(**change):  # the right key, a state that does not fit: loads, then fails as it is applied
        return lambda p: torch.save({**good, "fits": {0: {**good["fits"][0], **change}}}, p)
    for what, damage in [("of fit 0 is unusable (RuntimeError)", keyed(model={"net.0.weight": torch.zeros(1)})),
                         ("is no training state", keyed(history=0)),
                         ("of fit 0 is unusable (TypeError)", keyed(rng="x")),
                         ("other data, config or seed", None),
                         ("unreadable (UnpicklingError)", lambda p: torch.save({"key": Payload(marker)}, p)),
                         ("unreadable", lambda p: p.write_bytes(p.read_bytes()[:40]))]:
        if damage:
            damage(tmp_path / TRAINING_FILE)
        caplog.clear()
        seed = 1 if what.startswith(("of fit", "is no")) else 2  # the keyed ones must match seed 1's key
        with caplog.at_level("WARNING", "misreward"):
            fresh = train_reward(train, val, NAMES, config, seed=seed, resume=tmp_path, save_every=0)
        (line,) = [r.getMessage() for r in caplog.records]
        assert what in line and "training from the start" in line and not marker.exists()
        same(fresh, train_reward(train, val, NAMES, config, seed=seed))


def test_save_every_throttles_the_writes(tmp_path):
    train, val = linear_data(12, 5), linear_data(4, 6)
    config = RewardConfig(hidden=(8,), lr=3e-2, batch_pairs=8, max_epochs=5, patience=5)
    train_reward(train, val, NAMES, config, seed=1, resume=tmp_path, save_every=3600)
    assert len(json.loads((tmp_path / EPOCHS_FILE).read_text())) == 5  # only the fit's last epoch wrote, holding all five


def test_the_reward_stage_keeps_its_state_beside_it_and_a_bundle_carries_it_unfinished_or_finished(tmp_path, monkeypatch):
    train, val = linear_data(12, 5), linear_data(4, 6)
    config = RewardConfig(hidden=(8,), lr=3e-2, batch_pairs=8, max_epochs=6)

    def build(out, resume):
        model, metrics = train_reward(train, val, NAMES, config, seed=1, resume=resume, save_every=0)
        model.save(out)
        (out / "metrics.json").write_text(json.dumps({"epochs": metrics["epochs"]}))

    stage_config = {"reward": config, "seed": 1}
    stages = tmp_path / "a" / "stages"
    with monkeypatch.context() as m:
        killed_after(m, 4)
        with pytest.raises(Killed):
            resumable_reward(stages, stage_config, build)
    (pieces,) = (stages / "rewards").glob(".*.pieces")
    assert len(json.loads((pieces / EPOCHS_FILE).read_text())) == 3
    assert under_way(tmp_path / "a") == [(f"rewards/{pieces.name[1:13]}", "3 epochs")]
    index = export_stages(tmp_path / "a", tmp_path / "b.tar.gz", pieces=True)
    assert index["pieces"] == [f"rewards/{pieces.name}"] and index["stages"] == []
    assert import_stages(tmp_path / "b.tar.gz", tmp_path / "c").pieces == index["pieces"]
    carried = resumable_reward(tmp_path / "c" / "stages", stage_config, build)
    here = resumable_reward(stages, stage_config, build)
    assert carried.name == here.name and under_way(tmp_path / "a") == []
    a, b = (RewardModel.load(d).state_dict() for d in (carried, here))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert run_stage(stages, "rewards", stage_config, lambda out: 1 / 0) == here  # finished: reused, not rebuilt

    # Finished, it travels as its final state when the bundle leaves the stage out; rebuilt from it, no epoch runs.
    assert export_stages(tmp_path / "a", tmp_path / "all.tar.gz", pieces=True)["pieces"] == []  # the stage itself went
    (pieces / ".training.pt.abc.tmp").write_bytes(b"half")  # a killed save's leftover: never packed
    with pytest.raises(MisrewardError, match="nothing to export"):  # the states follow the stages chosen, no more
        export_stages(tmp_path / "a", tmp_path / "none.tar.gz", hashes=("none",), pieces=True, reward_states=True)
    slim = export_stages(tmp_path / "a", tmp_path / "slim.tar.gz", kinds=("rewards",), pieces=True, reward_states=True)
    assert slim["pieces"] == [f"rewards/{pieces.name}"] and slim["stages"] == []
    with tarfile.open(tmp_path / "slim.tar.gz") as tar:
        assert not [n for n in tar.getnames() if n.endswith(".tmp")]
    import_stages(tmp_path / "slim.tar.gz", tmp_path / "d")
    calls = []
    with monkeypatch.context() as m:
        real = reward_train.evaluate
        m.setattr(reward_train, "evaluate", lambda model, data: calls.append(1) or real(model, data))
        rebuilt = resumable_reward(tmp_path / "d" / "stages", stage_config, build)
    assert len(calls) == 2  # the final train and val metrics only: no epoch trained
    c = RewardModel.load(rebuilt).state_dict()
    assert all(torch.equal(a[k], c[k]) for k in a) and (rebuilt / "metrics.json").read_text() == (here / "metrics.json").read_text()
