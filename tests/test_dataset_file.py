"""The preference dataset file: exact round trip, validation of everything, plain-array export;
and segments cut from trajectories."""

import zipfile

import numpy as np
import pytest

from misreward.data import dataset_file
from misreward.data.dataset_file import PreferenceDataset
from misreward.data.segments import cut_segments, take, windows
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError
from misreward.teachers.datasets import label_dataset, random_split, within_split_pairs


def make_trajectories(n=24, t=12, d=3, seed=0, variable=True):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(4, t + 1, size=n) if variable else np.full(n, t)
    mask = np.arange(t)[None, :] < lengths[:, None]
    features = rng.normal(size=(n, t, d)).astype(np.float32) * mask[:, :, None]
    rewards = rng.normal(size=(n, t)).astype(np.float32) * mask
    source = np.where(np.arange(n) % 3 == 0, np.nan, np.arange(n) % 3 / 2.0)  # NaN must survive the round trip
    return Trajectories(features, rewards, [f"x{i}" for i in range(d)], ["causal"] * (d - 1) + ["distractor"],
                        source, rng.random(n) < 0.5, lengths)


@pytest.fixture
def dataset():
    tr = make_trajectories()
    split = random_split(len(tr), 0.25, 0.25, seed=1)
    return label_dataset(tr, "stochastic:beta=1+mistakes:eps=0.1", 3, split)[0]


def assert_same(a: PreferenceDataset, b: PreferenceDataset):
    ta, tb = a.trajectories, b.trajectories
    for x, y in ((ta.features, tb.features), (ta.rewards, tb.rewards), (ta.lengths, tb.lengths), (ta.success, tb.success),
                 (a.pairs, b.pairs), (a.labels, b.labels), (a.split, b.split), (a.origin, b.origin), (a.offset, b.offset)):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert np.array_equal(ta.source, tb.source, equal_nan=True)
    assert ta.columns == tb.columns and ta.tags == tb.tags
    assert (a.teacher, a.seed, a.n_skipped) == (b.teacher, b.seed, b.n_skipped)


def test_round_trip_is_exact(tmp_path, dataset):
    path = dataset_file.save(dataset, tmp_path / "prefs.data")  # no .npz suffix: written exactly there
    assert path.exists() and not (tmp_path / "prefs.data.npz").exists()
    loaded = dataset_file.load(path)
    assert_same(dataset, loaded)
    assert loaded.stats() == dataset.stats()
    assert loaded.trajectories.tags == ["causal", "causal", "distractor"]


def test_pairs_stay_within_splits(dataset):
    s = dataset.split
    assert (s[dataset.pairs[:, 0]] == s[dataset.pairs[:, 1]]).all()
    counts = {k: int((s == k).sum()) for k in ("train", "val", "test")}
    assert counts == {"train": 12, "val": 6, "test": 6}
    assert len(dataset.pairs) == sum(c * (c - 1) // 2 for c in counts.values())
    tr, pairs, labels = dataset.split_pairs("val")
    assert len(tr) == 6 and len(pairs) == 15 and pairs.max() == 5
    full = np.flatnonzero(s == "val")
    assert np.array_equal(tr.rewards, dataset.trajectories.rewards[full])


def write_npz(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def arrays_of(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("change, words", [
    (lambda a: a.update(version=np.array(2)), "newer than this misreward"),
    (lambda a: a.update(format=np.array("something.else")), "not a misreward preference dataset"),
    (lambda a: a.pop("labels"), "lacks entries ['labels']"),
    (lambda a: a.update(pairs=a["pairs"] + 100), "pair indices must lie in"),
    (lambda a: a.update(pairs=a["pairs"][:, :1]), "shape (P, 2)"),
    (lambda a: a.update(labels=a["labels"] * 3), "probabilities in [0, 1]"),
    (lambda a: a.update(labels=a["labels"][:-1]), "pairs but"),
    (lambda a: a.update(split=np.where(a["split"] == "val", "valid", a["split"])), "unknown split name"),
    (lambda a: a.update(rewards=a["rewards"][:, :5]), "disagree on (N, T)"),
    (lambda a: a.update(lengths=a["lengths"] * 0 + 1), "must be zero (padding)"),
    (lambda a: a.update(pairs=np.array([[0, 0]]), labels=np.array([1.0], np.float32)), "with itself"),
    (lambda a: a.update(teacher=np.array(3.0)), "dtype"),
    (lambda a: a.update(columns=a["columns"][:2]), "feature names"),
])
def test_load_validates(tmp_path, dataset, change, words):
    path = dataset_file.save(dataset, tmp_path / "d.npz")
    a = arrays_of(path)
    change(a)
    write_npz(path, a)
    with pytest.raises(MisrewardError) as e:
        dataset_file.load(path)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_cross_split_pair_rejected(dataset):
    s = dataset.split
    i, j = np.flatnonzero(s == "train")[0], np.flatnonzero(s == "test")[0]
    with pytest.raises(MisrewardError, match="different splits"):
        PreferenceDataset(dataset.trajectories, [[i, j]], [1.0], s, "oracle", 0)


def test_truncated_and_corrupt_files(tmp_path, dataset):
    path = dataset_file.save(dataset, tmp_path / "d.npz")
    raw = path.read_bytes()
    for name, data in (("half", raw[: len(raw) // 2]), ("empty", b""), ("text", b"hello, not a zip\n"),
                       ("flipped", raw[:200] + bytes(b ^ 0xFF for b in raw[200:260]) + raw[260:])):
        bad = tmp_path / f"{name}.npz"
        bad.write_bytes(data)
        with pytest.raises(MisrewardError) as e:
            dataset_file.load(bad)
        assert str(bad) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(MisrewardError, match="does not exist"):
        dataset_file.load(tmp_path / "missing.npz")
    assert zipfile.is_zipfile(path)  # the format is a plain zip of .npy files


def test_trajectories_file_is_recognised(tmp_path):
    tr = make_trajectories()
    tr.save(tmp_path / "train.npz")
    with pytest.raises(MisrewardError, match="saved Trajectories file"):
        dataset_file.load(tmp_path / "train.npz")


def test_export_and_import_plain_arrays(tmp_path, dataset):
    files = dataset_file.export_arrays(dataset, tmp_path / "exp")
    pairs, labels = np.load(files["pairs"]), np.load(files["labels"])
    assert pairs.dtype == np.int64 and labels.dtype == np.float32
    assert np.array_equal(np.load(files["split"]), dataset.split)
    again = dataset_file.import_arrays(dataset, files["pairs"], files["labels"], teacher=dataset.teacher)
    assert_same(dataset, again)
    # Soft labels from another tool are fine; out-of-range ones are not.
    soft = dataset_file.import_arrays(dataset, pairs, np.full(len(pairs), 0.25))
    assert soft.teacher == "imported" and soft.stats()["n_ties"] == 0
    with pytest.raises(MisrewardError, match=r"\[0, 1\]"):
        dataset_file.import_arrays(dataset, pairs, np.full(len(pairs), 1.5))
    with pytest.raises(MisrewardError, match="integer array"):
        dataset_file.import_arrays(dataset, pairs.astype(float), labels)


def test_random_windows_match_their_parents():
    tr = make_trajectories(n=30, t=20)
    parent, start = windows(tr.lengths, 6, "random", per_trajectory=3, seed=2)
    assert len(parent) == 90 and np.array_equal(parent, np.repeat(np.arange(30), 3))
    seg = take(tr, parent, start, 6)
    assert seg.features.shape == (90, 6, 3)
    for k in range(90):
        i, s = parent[k], start[k]
        real = min(6, tr.lengths[i] - s)
        assert seg.lengths[k] == real and s + 6 <= max(tr.lengths[i], 6)
        assert np.array_equal(seg.rewards[k, :real], tr.rewards[i, s:s + real])
        assert np.array_equal(seg.features[k, :real], tr.features[i, s:s + real])
        assert not seg.rewards[k, real:].any()
    assert len(np.unique(start)) > 3  # starts are spread, not all 0
    assert np.array_equal(seg.source, tr.source[parent], equal_nan=True)
    again = cut_segments(tr, 6, "random", 3, seed=2)
    assert np.array_equal(again.rewards, seg.rewards)


def test_aligned_windows_cover_each_trajectory():
    tr = make_trajectories(n=10, t=20)
    parent, start = windows(tr.lengths, 4, "aligned")
    for i in range(10):
        s = start[parent == i]
        assert np.array_equal(s, np.arange(tr.lengths[i] // 4) * 4)
    seg = cut_segments(tr, 4, "aligned")
    assert (seg.lengths == 4).all()
    # Segment returns add up to the parent's return over the covered steps.
    for i in range(10):
        covered = tr.rewards[i, : (tr.lengths[i] // 4) * 4].astype(np.float64).sum()
        assert seg.returns()[parent == i].sum() == pytest.approx(covered, abs=1e-5)
    short = cut_segments(tr, 50, "aligned")  # longer than every trajectory: one padded window each
    assert len(short) == 10 and np.array_equal(short.lengths, tr.lengths)
    with pytest.raises(MisrewardError, match="segment mode"):
        windows(tr.lengths, 4, "sliding")
    with pytest.raises(MisrewardError, match=">= 1"):
        windows(tr.lengths, 0)


def test_segments_dataset_inherits_split_and_origin(tmp_path):
    tr = make_trajectories(n=20, t=12)
    split = random_split(20, 0.3, 0.0, seed=0)
    ds, lab = label_dataset(tr, "oracle", 1, split, segment_length=4, segments_per_trajectory=2)
    assert len(ds.trajectories) == 40
    assert np.array_equal(ds.split, split[ds.origin])
    for k in range(40):
        i, s = ds.origin[k], ds.offset[k]
        n = ds.trajectories.lengths[k]
        assert np.array_equal(ds.trajectories.rewards[k, :n], tr.rewards[i, s:s + n])
    assert np.array_equal(ds.pairs, within_split_pairs(ds.split)) and lab.n_skipped == 0
    assert_same(ds, dataset_file.load(dataset_file.save(ds, tmp_path / "seg.npz")))
