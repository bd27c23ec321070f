"""``misreward label``: in-process through ``cli.main`` and once as a real subprocess."""

import json
import subprocess
import sys

import numpy as np
import pytest

from misreward import teachers
from misreward.cli import main
from misreward.data import dataset_file
from misreward.data.pairs import all_pairs
from misreward.data.trajectories import Trajectories


@pytest.fixture
def arrays(tmp_path):
    rng = np.random.default_rng(0)
    features = rng.normal(size=(40, 10, 4)).astype(np.float32)
    rewards = (0.3 * rng.normal(size=(40, 10))).astype(np.float32)
    np.save(tmp_path / "F.npy", features)
    np.save(tmp_path / "R.npy", rewards)
    return tmp_path, features, rewards


def run(capsys, *argv):
    rc = main(["label", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else None), err


def test_label_arrays_writes_a_dataset(arrays, capsys):
    d, features, rewards = arrays
    spec = "stochastic:beta=1+mistakes:eps=0.1"
    rc, out, _ = run(capsys, "--features", d / "F.npy", "--rewards", d / "R.npy", "--teacher", spec, "--seed", 3,
                     "--out", d / "prefs.npz")
    assert rc == 0
    assert out["n_pairs"] == 780 and out["n_skipped"] == 0 and out["n_ties"] == 0
    ds = dataset_file.load(d / "prefs.npz")
    # The file holds exactly what the Python API labels for the same inputs.
    lab = teachers.label(rewards, all_pairs(40), spec, 3)
    assert np.array_equal(ds.pairs, lab.pairs) and np.array_equal(ds.labels, lab.labels)
    assert out["mislabel_rate"] == pytest.approx(lab.mislabel_rate) and 0.05 < out["mislabel_rate"] < 0.5
    assert np.array_equal(ds.trajectories.features, features) and ds.teacher == spec and ds.seed == 3


def test_label_with_splits_segments_and_export(arrays, capsys):
    d, _, _ = arrays
    (d / "names.txt").write_text("a causal\nb causal\nc distractor\nd\n")
    rc, out, _ = run(capsys, "--features", d / "F.npy", "--rewards", d / "R.npy", "--feature-names", d / "names.txt",
                     "--teacher", "skip:quantile=0.5", "--val-frac", 0.25, "--segment-length", 5,
                     "--segments-per-trajectory", 2, "--out", d / "seg.npz", "--export", d / "exp")
    assert rc == 0 and out["splits"] == {"train": 60, "val": 20, "test": 0}
    ds = dataset_file.load(d / "seg.npz")
    assert ds.trajectories.tags == ["causal", "causal", "distractor", "unknown"]
    assert out["n_pairs"] + out["n_skipped"] == 60 * 59 // 2 + 20 * 19 // 2
    r = ds.trajectories.returns()
    thr = np.quantile(r, 0.5)
    assert ((r[ds.pairs] >= thr).any(axis=1)).all()  # no kept pair has both below the threshold
    assert np.array_equal(np.load(d / "exp" / "labels.npy"), ds.labels)


def test_relabel_a_dataset_and_a_trajectories_file(arrays, capsys):
    d, features, rewards = arrays
    tr = Trajectories(features, rewards, [f"f{i}" for i in range(4)])
    tr.save(d / "train.npz")
    rc, out, _ = run(capsys, "--dataset", d / "train.npz", "--teacher", "equal:margin=0.3", "--out", d / "a.npz")
    assert rc == 0
    returns = rewards.astype(np.float64).sum(1)
    gap = np.abs(np.diff(returns[all_pairs(40)], axis=1))[:, 0]
    assert out["n_ties"] == int((gap < 0.3).sum()) > 0
    rc, out2, _ = run(capsys, "--dataset", d / "a.npz", "--teacher", "oracle", "--out", d / "b.npz")
    assert rc == 0 and out2["n_ties"] == 0 and out2["mislabel_rate"] == 0.0
    assert np.array_equal(dataset_file.load(d / "b.npz").split, dataset_file.load(d / "a.npz").split)


@pytest.mark.parametrize("extra, words", [
    (["--teacher", "stochastic:beta=-2"], "beta must be >= 0"),
    (["--teacher", "noisy"], "unknown teacher 'noisy'"),
    (["--val-frac", "1.2"], "--val-frac"),
    (["--segment-length", "0"], "segment length"),
])
def test_errors_are_one_line(arrays, capsys, extra, words):
    d, _, _ = arrays
    rc, _, err = run(capsys, "--features", d / "F.npy", "--rewards", d / "R.npy", "--out", d / "x.npz", *extra)
    assert rc == 2 and words in err and err.count("\n") == 1 and not (d / "x.npz").exists()


def test_missing_inputs(tmp_path, capsys):
    rc, _, err = run(capsys, "--out", tmp_path / "x.npz")
    assert rc == 2 and "--features" in err
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    rc, _, err = run(capsys, "--dataset", tmp_path / "bad.npz", "--out", tmp_path / "x.npz")
    assert rc == 2 and "bad.npz" in err and err.count("\n") == 1


def test_subprocess(arrays):
    d, _, _ = arrays
    proc = subprocess.run([sys.executable, "-m", "misreward.cli", "label", "--features", str(d / "F.npy"),
                           "--rewards", str(d / "R.npy"), "--teacher", "myopic:gamma=0.9", "--out", str(d / "p.npz")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"n_pairs", "n_skipped", "n_ties", "mislabel_rate"} <= set(out) and out["n_pairs"] == 780
    assert 0 < out["mislabel_rate"] < 0.5  # a discount of 0.9 over 10 steps reorders some pairs
