"""Nothing on disk runs code: one tiny real run, then its whole results root scanned for pickles,
crafted pickles planted where stages and results hold files (none may execute), and each stage
file kind damaged in turn under the commands that read it."""

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from misreward import artifacts
from misreward.cli import main

RUN = ["run", "--preset", "quick", "--rl-steps", "400", "--expert-steps", "400", "--size", "4", "--features", "full",
       "--eval-episodes", "2", "--name", "t"]


class Payload:
    """Unpickled, it would create ``marker``: the proof that a load ran code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("ondisk") / "root"
    assert main([*RUN, "--out", str(root)]) == 0
    return root


@pytest.fixture
def copy(tiny, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(tiny, root)
    path = root / "runs" / "t" / "results.json"  # its stages named by absolute paths: moved with the copy
    path.write_text(path.read_text().replace(str(tiny), str(root)))
    return root


def results(root):
    return json.loads((root / "runs" / "t" / "results.json").read_text())


def stages(root, kind):
    return sorted(d for d in (root / "stages" / kind).iterdir() if not d.name.startswith("."))


def reseal(stage):
    """As an attacker who edits a stage would: its manifest rewritten to match, so --verify passes."""
    artifacts.write_manifest(stage, json.loads((stage / "config.json").read_text())["config"])


def one_line_error(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("misreward: error")]
    assert len(err) == 1, err
    return err[0]


# -- no pickles written ---------------------------------------------------------------------------
def test_no_file_of_a_run_holds_a_pickle(tiny):
    kinds = set()
    for path in sorted(p for p in tiny.rglob("*") if p.is_file()):
        kinds.add(path.suffix)
        assert path.suffix not in (".zip", ".pkl"), path
        if path.suffix == ".pt":  # torch's zip: loads with weights_only, so its data.pkl names tensors and plain data only
            torch.load(path, weights_only=True)
        elif path.suffix == ".npz":  # no member is an object array
            with np.load(path, allow_pickle=False) as z:
                [z[k] for k in z.files]
        elif path.suffix == ".npy":
            np.load(path, allow_pickle=False)
        elif zipfile.is_zipfile(path):
            pytest.fail(f"{path} is a zip of another kind")
        else:
            assert path.read_bytes()[:1] != b"\x80", f"{path} starts like a pickle"
    assert {".pt", ".npz", ".json"} <= kinds


# -- crafted pickles run nothing --------------------------------------------------------------------
def sb3_zip(path, marker):
    """A policy.zip as SB3 writes it, one entry cloudpickled: SB3's ``load`` would run the payload."""
    data = {"policy_class": {":type:": "<class 'type'>", ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("policy.pth", pickle.dumps(Payload(marker)))


def test_crafted_pickles_in_stages_and_results_run_nothing(copy, tmp_path, capsys, caplog):
    marker = tmp_path / "RAN"
    pref = Path(results(copy)["rows"][0]["stages"]["pref"])
    assert pref.is_absolute() and pref.is_relative_to(copy)
    torch.save({"policy": Payload(marker)}, pref / "policy.pt")
    reseal(pref)
    with pytest.raises(pickle.UnpicklingError):  # what any reader of it gets: refused, not run
        torch.load(pref / "policy.pt", weights_only=True)
    # report renders the rollout GIF from the policies: refused in one logged line, the page without it
    with caplog.at_level("WARNING", "misreward"):
        assert main(["report", str(copy), "--out", str(tmp_path / "report")]) == 0
    (line,) = [r.getMessage() for r in caplog.records if "policy.pt" in r.getMessage()]
    assert "pickled Python objects beyond weights, which are never loaded" in line and "move it aside" in line
    assert not marker.exists()

    rollouts = tmp_path / "expert.npz"  # an object array: np.save pickles it
    np.savez(rollouts, features=np.array([Payload(marker)], dtype=object))
    assert main(["probe", "--reward", str(stages(copy, "rewards")[0]), "--task", "reacher", "--expert", str(rollouts)]) == 2
    assert "cannot read trajectories" in one_line_error(capsys) and not marker.exists()

    reward = stages(copy, "rewards")[0]
    torch.save({"weight": Payload(marker)}, reward / "reward_model.pt")
    reseal(reward)
    for argv in (["diagnose", str(copy / "runs" / "t"), "--out", str(tmp_path / "diag")],
                 ["probe", "--reward", str(reward), "--task", "reacher"]):
        assert main(argv) == 2
        assert "incompatible version" in one_line_error(capsys) and not marker.exists()

    gt = Path(results(copy)["rows"][0]["stages"]["gt"]).name
    sb3_zip(copy / "stages" / "policies" / gt / "policy.zip", marker)  # an SB3 zip beside the weights
    reseal(copy / "stages" / "policies" / gt)
    assert main([*RUN, "--out", str(copy), "--verify"]) == 2  # rebuilt the stale policies, then met the reward
    assert "incompatible version" in one_line_error(capsys) and not marker.exists()
    assert not list((copy / "stages" / "policies" / gt).glob("*.zip"))  # the stage holding the zip was rebuilt
    assert list((copy / "stages" / "policies").glob(f".{gt}.bad-*/policy.zip"))  # and kept aside, never opened


# -- damaged stage files, one kind at a time -----------------------------------------------------
def flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: only the digests can tell
    path.write_bytes(bytes(data))


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize("kind, file, damage", [
    ("policies", "policy.pt", truncate), ("rewards", "reward_model.pt", flip), ("rewards", "preferences.npz", truncate),
    ("evaluations", "rollouts.npz", flip), ("datasets", "test.npz", truncate), ("rewards", "metrics.json", flip),
], ids=lambda x: getattr(x, "__name__", x))
def test_a_damaged_stage_file_is_rebuilt_on_rerun_with_the_same_numbers(copy, capsys, kind, file, damage):
    before = results(copy)
    stage = stages(copy, kind)[0]
    damage(stage / file)
    verify = ["--verify"] if damage is flip else []  # a same-size change is the digests' to find
    assert main([*RUN, "--out", str(copy), *verify]) == 0
    assert list(stage.parent.glob(f".{stage.name}.bad-*")) and artifacts.stage_problem(stage, digests=True) is None
    assert results(copy)["rows"] == before["rows"]


@pytest.mark.parametrize("file", ["rollouts.npz", "reward_model.pt"])
def test_a_file_that_fails_to_load_moves_its_stage_aside_with_one_line(copy, tmp_path, capsys, file):
    kind = "evaluations" if file == "rollouts.npz" else "rewards"
    stage = next(d for d in stages(copy, kind) if (d / file).exists())
    path = stage / file
    data = bytearray(path.read_bytes())
    data[:4] = b"\0\0\0\0"  # same size, so reused without --verify; no zip reader opens it
    path.write_bytes(bytes(data))
    argv = (["probe", "--reward", str(stages(copy, "rewards")[0]), "--task", "reacher", "--expert", str(path)]
            if file == "rollouts.npz" else ["diagnose", str(copy / "runs" / "t"), "--out", str(tmp_path / "diag")])
    assert main(argv) == 2
    line = one_line_error(capsys)
    assert "damaged" in line and "moved it aside" in line and "rerun" in line and not stage.exists()
    assert main([*RUN, "--out", str(copy)]) == 0 and stage.is_dir()  # the advice works


# -- outputs whole and readable from anywhere -----------------------------------------------------
def test_diagnose_and_report_work_from_another_directory_and_replace_their_output_whole(copy, tmp_path, monkeypatch,
                                                                                        capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # results.json names its stages by absolute path
    run = copy / "runs" / "t"
    assert main(["diagnose", str(run), "--out", str(tmp_path / "diag")]) == 0
    assert (tmp_path / "diag" / "diagnostics.json").is_file()
    report = tmp_path / "report"
    assert main(["report", str(copy), "--out", str(report), "--no-gifs"]) == 0
    first = (report / "index.html").stat().st_mtime_ns
    assert main(["report", str(copy), "--out", str(report), "--no-gifs"]) == 0  # a previous report: replaced whole
    assert (report / "index.html").stat().st_mtime_ns >= first and not list(tmp_path.glob(".report.*"))
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert main(["report", str(copy), "--out", str(foreign), "--no-gifs"]) == 2  # never replaces another directory
    assert "holds something other than" in one_line_error(capsys) and (foreign / "notes.txt").read_text() == "keep me"
