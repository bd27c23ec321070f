"""Policy training in resumable pieces, for real on Reacher with a tiny PPO: a run that loses its
last piece goes on from the pieces it finished and ends with the same policy as an unbroken run."""

import shutil

import pytest
import torch

from misreward import pipeline
from misreward.artifacts import read_json
from misreward.errors import MisrewardError
from misreward.policy.algorithms import RLConfig, load_policy, train_policy

PPO = {"n_steps": 32, "batch_size": 32, "n_epochs": 1}
RL = RLConfig("ppo", 192, n_envs=2, kwargs=PPO, chunk_steps=64)  # three pieces of one rollout each


def _params(path):
    return torch.cat([t.flatten() for t in load_policy(path, "ppo").policy.parameters()])


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    root = tmp_path_factory.mktemp("pieces")
    return root, pipeline.policy_stage(root, "reacher", RL, 0)


def test_each_piece_continues_the_last(stage):
    root, done = stage
    pieces = read_json(done / "pieces" / "pieces.json")
    assert [p["num_timesteps"] for p in pieces] == [64, 128, 192]
    assert load_policy(done / "policy.zip", "ppo").num_timesteps == 192
    assert torch.equal(_params(done / "policy.zip"), _params(done / "pieces" / "piece_002.zip"))
    assert not torch.equal(_params(done / "pieces" / "piece_001.zip"), _params(done / "pieces" / "piece_002.zip"))
    assert read_json(done / "config.json")["config"]["rl"]["chunk_steps"] == 64
    assert not list((root / "policies").glob(".*"))  # the pieces' working folder is gone


def test_interrupted_run_resumes_from_its_last_piece_and_matches_an_unbroken_one(stage):
    root, done = stage
    final = _params(done / "policy.zip")
    # As a run killed during its third piece leaves things: two pieces beside an unfinished stage.
    pieces = root / "policies" / f".{done.name}.pieces"
    shutil.copytree(done / "pieces", pieces)
    (pieces / "piece_002.zip").unlink()
    first = (pieces / "piece_000.zip").stat().st_mtime_ns
    shutil.rmtree(done)
    again = pipeline.policy_stage(root, "reacher", RL, 0)
    assert again == done and (again / "pieces" / "piece_000.zip").stat().st_mtime_ns == first
    assert torch.equal(_params(again / "policy.zip"), final)


def test_one_piece_configs_keep_their_stage_hashes(tmp_path):
    plain = RLConfig("ppo", 64, n_envs=2, kwargs=PPO)
    assert RLConfig("ppo", 64, 2, PPO, chunk_steps=64).record() == plain.record() == RLConfig("ppo", 64, 2, PPO, 100).record()
    assert "chunk_steps" not in plain.record() and RL.record()["chunk_steps"] == 64
    assert RLConfig("ppo", 250, chunk_steps=100).pieces() == [100, 100, 50]


@pytest.mark.parametrize("kw, message", [
    (dict(rl=RLConfig("ppo", 192, 2, PPO, chunk_steps=-1)), "chunk_steps must be an integer >= 0"),
    (dict(rl=RL, checkpoints=3), "checkpoints need training in one piece"),
])
def test_bad_piece_settings_fail_in_one_line(tmp_path, kw, message):
    with pytest.raises(MisrewardError, match=message):
        train_policy("reacher", kw["rl"], 0, tmp_path, checkpoints=kw.get("checkpoints", 0))
