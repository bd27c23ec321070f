"""Label a set of trajectories (optionally cut into segments) into a ``PreferenceDataset``: the
Python API behind ``misreward label``."""

from __future__ import annotations

import numpy as np

from misreward import teachers
from misreward.data import dataset_file
from misreward.data.dataset_file import SPLITS, PreferenceDataset
from misreward.data.pairs import all_pairs
from misreward.data.segments import windows, take
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError, check


def random_split(n: int, val_frac: float = 0.0, test_frac: float = 0.0, seed: int = 0) -> np.ndarray:
    """Assign n trajectories to train / val / test at random, ``round(frac * n)`` to each held-out split."""
    check(0 <= val_frac < 1 and 0 <= test_frac < 1 and val_frac + test_frac < 1,
          f"--val-frac and --test-frac must be in [0, 1) and sum below 1; got {val_frac} and {test_frac}")
    n_val, n_test = int(round(val_frac * n)), int(round(test_frac * n))
    split = np.full(n, "train", dtype="<U5")
    order = np.random.default_rng(seed).permutation(n)
    split[order[:n_val]] = "val"
    split[order[n_val:n_val + n_test]] = "test"
    return split


def within_split_pairs(split: np.ndarray) -> np.ndarray:
    """All pairs (i, j), i < j, of trajectories in the same split: train pairs, then val, then test."""
    parts = []
    for s in SPLITS:
        index = np.flatnonzero(split == s)
        parts.append(index[all_pairs(len(index))] if len(index) >= 2 else np.zeros((0, 2), np.int64))
    return np.concatenate(parts).astype(np.int64)


def label_dataset(trajectories: Trajectories, teacher: str = "oracle", seed: int = 0, split: np.ndarray | None = None,
                  pairs: np.ndarray | None = None, segment_length: int | None = None, segment_mode: str = "random",
                  segments_per_trajectory: int = 1, origin: np.ndarray | None = None,
                  offset: np.ndarray | None = None) -> tuple[PreferenceDataset, teachers.Labelling]:
    """Label all within-split pairs (or the given ``pairs``) of ``trajectories`` with ``teacher``.

    ``split`` defaults to all "train". With ``segment_length``, the trajectories are first cut into
    segments (each inherits its parent's split) and the pairs are over segments. The teacher's
    skip / tie counts and mislabel rate come back in the ``Labelling``.
    """
    teachers.parse(teacher)  # fail on a bad spec before cutting or pairing anything
    n = len(trajectories)
    split = np.full(n, "train") if split is None else np.asarray(split, dtype=str)
    origin = np.arange(n, dtype=np.int64) if origin is None else np.asarray(origin, np.int64)
    offset = np.zeros(n, np.int64) if offset is None else np.asarray(offset, np.int64)
    check(split.shape == (n,), f"split must hold one name per trajectory ({n}); got shape {split.shape}")
    if segment_length is not None:
        parent, start = windows(trajectories.lengths, segment_length, segment_mode, segments_per_trajectory, seed)
        trajectories = take(trajectories, parent, start, segment_length)
        split, origin, offset = split[parent], origin[parent], offset[parent] + start
    if pairs is None:
        pairs = within_split_pairs(split)
    check(len(pairs) > 0, f"no pairs to label: every split has fewer than 2 {'segments' if segment_length else 'trajectories'}")
    labelling = teachers.label(trajectories.rewards, pairs, teacher, seed, trajectories.lengths)
    dataset = PreferenceDataset(trajectories, labelling.pairs, labelling.labels, split, teacher, seed,
                                labelling.n_skipped, origin, offset)
    return dataset, labelling


def read_trajectories(path) -> tuple[Trajectories, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """A preference dataset file or a saved ``Trajectories`` .npz: (trajectories, split, origin, offset);
    the last three are None for a Trajectories file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            is_dataset = "format" in z.files
    except FileNotFoundError:
        raise MisrewardError(f"dataset file {path} does not exist") from None
    except Exception:  # unreadable: let dataset_file.load phrase the one-line error
        is_dataset = True
    if is_dataset:
        d = dataset_file.load(path)
        return d.trajectories, d.split, d.origin, d.offset
    return Trajectories.load(path), None, None, None
