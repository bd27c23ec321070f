"""Stage bundles, for real: a tiny PPO policy's stage exported, imported into another root and
reused there without training; an unfinished policy's pieces carried over and finished to the same
weights as an unbroken run; crafted or damaged bundles refused in one line with nothing written."""

import io
import json
import shutil
import tarfile

import pytest
import torch

from misreward import pipeline
from misreward.artifacts import read_json
from misreward.cli import main
from misreward.errors import MisrewardError
from misreward.policy.algorithms import load_policy
from misreward.policy.config import RLConfig
from misreward.stage_bundles import bundled, export_stages, import_stages, list_stages

RL = RLConfig("ppo", 128, n_envs=2, kwargs={"n_steps": 32, "batch_size": 32, "n_epochs": 1}, chunk_steps=64)


def _params(path):
    return torch.cat([t.flatten() for t in load_policy(path).policy.parameters()])


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("made")
    return root, pipeline.policy_stage(root / "stages", "reacher", RL, 0)  # a results root's layout


def test_an_imported_stage_is_reused_without_training(made, tmp_path, capsys):
    root, stage = made
    assert main(["stages", "export", str(root), str(tmp_path / "b.tar.gz")]) == 0
    assert "exported 1 stages" in capsys.readouterr().out
    assert bundled(tmp_path / "b.tar.gz") == {f"policies/{stage.name}"}
    there = tmp_path / "there"
    summary = import_stages(tmp_path / "b.tar.gz", there)
    assert summary.added == [f"policies/{stage.name}"] and not summary.rejected
    built = read_json(stage / "MANIFEST.json")["built"]
    again = pipeline.policy_stage(there / "stages", "reacher", RL, 0)  # a rebuild would write a new manifest
    assert again == there / "stages" / "policies" / stage.name and read_json(again / "MANIFEST.json")["built"] == built
    assert torch.equal(_params(again / "policy.pt"), _params(stage / "policy.pt"))
    assert import_stages(tmp_path / "b.tar.gz", there).kept == [f"policies/{stage.name}"]
    [info] = list_stages(there)
    assert info.finished and info.kind == "policies" and info.bytes > 1000
    assert info.seconds == read_json(stage / "metrics.json")["seconds"] > 0  # training's time, not the save's
    with pytest.raises(MisrewardError, match="nothing to export"):
        export_stages(root, tmp_path / "c.tar.gz", not_in=(tmp_path / "b.tar.gz",))
    (there / "stages" / "rewards").mkdir()  # rewards still training: none finished, no typo
    assert export_stages(there, tmp_path / "d.tar.gz", kinds=("policies", "rewards"))["stages"]
    with pytest.raises(MisrewardError, match="no stage of kind 'reward' under .*; kinds there: policies, rewards"):
        export_stages(there, tmp_path / "d.tar.gz", kinds=("reward",))


def test_an_unfinished_policys_pieces_go_on_elsewhere_to_the_unbroken_weights(made, tmp_path):
    _, stage = made
    killed = tmp_path / "killed"  # as a run killed in its second piece leaves it: one piece, no stage
    pieces = killed / "stages" / "policies" / f".{stage.name}.pieces"
    shutil.copytree(stage / "pieces", pieces)
    (pieces / "piece_001.pt").unlink()
    (pieces / "pieces.json").write_text(json.dumps(read_json(stage / "pieces" / "pieces.json")[:1]))
    with pytest.raises(MisrewardError, match="no finished stage"):
        export_stages(killed, tmp_path / "p.tar.gz")
    index = export_stages(killed, tmp_path / "p.tar.gz", pieces=True)
    assert index["pieces"] == [f"policies/.{stage.name}.pieces"] and index["stages"] == []
    # --hash and --kind choose the unfinished stages whose pieces travel as they choose finished ones
    assert export_stages(killed, tmp_path / "h.tar.gz", pieces=True, hashes=(stage.name[:6],))["pieces"] == index["pieces"]
    with pytest.raises(MisrewardError, match="nothing to export"):
        export_stages(killed, tmp_path / "x.tar.gz", pieces=True, hashes=("f" * 12 if stage.name[0] != "f" else "0" * 12,))
    assert export_stages(killed, tmp_path / "k.tar.gz", pieces=True, kinds=("policies",))["pieces"] == index["pieces"]
    summary = import_stages(tmp_path / "p.tar.gz", tmp_path / "next")
    assert summary.pieces == index["pieces"]
    carried = tmp_path / "next" / "stages" / "policies" / f".{stage.name}.pieces" / "piece_000.pt"
    assert carried.read_bytes() == (stage / "pieces" / "piece_000.pt").read_bytes()
    again = pipeline.policy_stage(tmp_path / "next" / "stages", "reacher", RL, 0)
    assert torch.equal(_params(again / "policy.pt"), _params(stage / "policy.pt"))


def _bundle(path, members):
    """A bundle with a valid index and the given (name, bytes or TarInfo-maker) members."""
    with tarfile.open(path, "w:gz") as tar:
        for name, data in [("bundle.json", json.dumps({"format": "misreward-stages/1", "stages": [], "pieces": []}).encode()),
                           *members]:
            info = tarfile.TarInfo(name)
            if isinstance(data, bytes):
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
            else:
                data(info)
                tar.addfile(info)


@pytest.mark.parametrize("name, data, word", [
    ("../evil.py", b"x", "outside stages/KIND/HASH"),
    ("stages/policies/0123456789ab/../../../x", b"x", "outside stages/KIND/HASH"),
    ("/etc/x", b"x", "outside stages/KIND/HASH"),
    ("stages/policies/notahash/policy.pt", b"x", "not under stages/KIND/HASH"),
    ("stages/policies/.0123456789ab.pieces/run.py", b"x", "not a piece"),
    ("stages/user_rewards/0123456789ab/config.json", b"{}", "runs code when read"),
    ("stages/policies/0123456789ab/link", lambda i: setattr(i, "type", tarfile.SYMTYPE) or setattr(i, "linkname", "/etc/passwd"),
     "not a plain file"),
])
def test_a_crafted_bundle_is_refused_before_anything_is_written(tmp_path, capsys, name, data, word):
    _bundle(tmp_path / "x.tar.gz", [(name, data)])
    assert main(["stages", "import", str(tmp_path / "x.tar.gz"), str(tmp_path / "root")]) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and "nothing was imported" in err and "\n" not in err
    assert not (tmp_path / "root" / "stages").exists() or not any((tmp_path / "root" / "stages").rglob("*"))


def test_a_stage_whose_files_do_not_match_their_manifest_is_rejected(made, tmp_path):
    root, stage = made
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    policy = copy / "stages" / "policies" / stage.name / "policy.pt"
    data = bytearray(policy.read_bytes())
    data[-100] ^= 0xFF  # same size: only the digest can tell
    policy.write_bytes(bytes(data))
    with pytest.raises(MisrewardError, match=f"policies/{stage.name}.*fails verification.*SHA-256"):
        export_stages(copy, tmp_path / "b.tar.gz")
    # A bundle edited after export: the import checks the digests itself.
    export_stages(root, tmp_path / "good.tar.gz")
    with tarfile.open(tmp_path / "good.tar.gz") as tar, tarfile.open(tmp_path / "edited.tar.gz", "w:gz") as out:
        for member in tar.getmembers():
            f = tar.extractfile(member)
            out.addfile(member, io.BytesIO(bytes(data)) if member.name.endswith(f"{stage.name}/policy.pt") else f)
    summary = import_stages(tmp_path / "edited.tar.gz", tmp_path / "there")
    assert not summary.added and "SHA-256" in summary.rejected[f"policies/{stage.name}"]
    assert not (tmp_path / "there" / "stages" / "policies" / stage.name).exists()
    with pytest.raises(MisrewardError, match="holds stages itself; give the results root above it"):
        list_stages(root / "stages")


@pytest.mark.parametrize("content, word", [(b"not a tarball", "not a readable .tar.gz"), (None, "does not exist")])
def test_a_file_that_is_no_bundle_is_one_line(tmp_path, capsys, content, word):
    if content is not None:
        (tmp_path / "b.tar.gz").write_bytes(content)
    assert main(["stages", "import", str(tmp_path / "b.tar.gz"), str(tmp_path / "root")]) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and "\n" not in err
