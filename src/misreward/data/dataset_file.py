"""The preference dataset file: trajectories, their split, labelled pairs and the teacher that
labelled them, in one versioned ``.npz`` (format described in ``docs/dataset-format.md``).

Plain NumPy arrays, no pickles: any tool that reads ``.npz`` can read it. ``load`` validates
everything (format, version, shapes, index ranges, label values) and raises a one-line
``MisrewardError`` on anything wrong, including truncated or corrupt files.
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from misreward.artifacts import atomic_dir, atomic_file, stage_file
from misreward.data.pairs import mislabel_rate
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError, check

FORMAT = "misreward.preferences"
VERSION = 1
SPLITS = ("train", "val", "test")
KEYS = ("format", "version", "features", "rewards", "lengths", "source", "success", "columns", "tags",
        "split", "origin", "offset", "pairs", "labels", "teacher", "seed", "n_skipped")


@dataclass
class PreferenceDataset:
    """Trajectories (or segments) with a split each, and labelled pairs into them.

    ``labels[k]`` is P(trajectory ``pairs[k, 1]`` preferred over ``pairs[k, 0]``). ``origin`` and
    ``offset`` say which input trajectory, and from which step, each row was cut (whole
    trajectories: ``origin = arange(N)``, ``offset = 0``).
    """

    trajectories: Trajectories
    pairs: np.ndarray
    labels: np.ndarray
    split: np.ndarray
    teacher: str
    seed: int
    n_skipped: int = 0
    origin: np.ndarray | None = None
    offset: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.trajectories)
        self.pairs = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)
        self.labels = np.asarray(self.labels, dtype=np.float32).reshape(-1)
        self.split = np.asarray(self.split, dtype=str)
        self.origin = np.arange(n, dtype=np.int64) if self.origin is None else np.asarray(self.origin, dtype=np.int64)
        self.offset = np.zeros(n, np.int64) if self.offset is None else np.asarray(self.offset, dtype=np.int64)
        self.teacher, self.seed, self.n_skipped = str(self.teacher), int(self.seed), int(self.n_skipped)
        self.validate()

    def validate(self) -> None:
        """Raise MisrewardError unless every array agrees with the format's rules."""
        tr = self.trajectories
        n, t = tr.rewards.shape
        check(self.split.shape == (n,), f"split must hold one name per trajectory ({n}); got shape {self.split.shape}")
        bad = sorted(set(self.split.tolist()) - set(SPLITS))
        check(not bad, f"unknown split name(s) {bad}; each trajectory's split must be one of {', '.join(SPLITS)}")
        check(self.origin.shape == (n,) and self.offset.shape == (n,), "origin and offset must hold one value per trajectory")
        check(bool((self.offset >= 0).all()), "offset (segment start steps) must be >= 0")
        check(bool(((tr.lengths >= 0) & (tr.lengths <= t)).all()), f"lengths must lie in [0, {t}] (the padded length)")
        check(not bool((tr.rewards * ~tr.mask).any()), "rewards beyond a trajectory's length must be zero (padding); "
                                                       "zero them or fix the lengths")
        check(len(self.labels) == len(self.pairs), f"{len(self.pairs)} pairs but {len(self.labels)} labels; give one label per pair")
        if len(self.pairs):
            lo, hi = int(self.pairs.min()), int(self.pairs.max())
            check(lo >= 0 and hi < n, f"pair indices must lie in [0, {n}) for {n} trajectories; got [{lo}, {hi}]")
            same = np.flatnonzero(self.pairs[:, 0] == self.pairs[:, 1])
            check(len(same) == 0, f"pair {same[:1].tolist()} compares a trajectory with itself; drop such pairs")
            cross = np.flatnonzero(self.split[self.pairs[:, 0]] != self.split[self.pairs[:, 1]])
            check(len(cross) == 0, f"pair {int(cross[0]) if len(cross) else 0} joins trajectories of different splits, "
                                   "which leaks between train/val/test; pair trajectories within a split")
        check(bool((np.isfinite(self.labels) & (self.labels >= 0) & (self.labels <= 1)).all()),
              "labels must be probabilities in [0, 1] (P(second preferred)); found values outside or NaN")
        check(self.seed >= 0 and self.n_skipped >= 0, "seed and n_skipped must be >= 0")

    # -- views ---------------------------------------------------------------------------------
    def split_index(self, split: str) -> np.ndarray:
        check(split in SPLITS, f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
        return np.flatnonzero(self.split == split)

    def split_pairs(self, split: str) -> tuple[Trajectories, np.ndarray, np.ndarray]:
        """The trajectories of one split and its pairs re-indexed into them, with their labels."""
        index = self.split_index(split)
        where = np.full(len(self.trajectories), -1, np.int64)
        where[index] = np.arange(len(index))
        chosen = np.flatnonzero(self.split[self.pairs[:, 0]] == split) if len(self.pairs) else np.zeros(0, np.int64)
        return self.trajectories.subset(index), where[self.pairs[chosen]], self.labels[chosen]

    def stats(self) -> dict:
        """Counts, and the mislabel rate against the oracle on the stored true rewards."""
        return {"teacher": self.teacher, "seed": self.seed, "n_trajectories": len(self.trajectories),
                "n_pairs": int(len(self.pairs)), "n_skipped": self.n_skipped, "n_ties": int((self.labels == 0.5).sum()),
                "mislabel_rate": mislabel_rate(self.trajectories.returns(), self.pairs, self.labels),
                "splits": {s: int((self.split == s).sum()) for s in SPLITS}}


def save(dataset: PreferenceDataset, path: Path | str) -> Path:
    """Write ``dataset`` to ``path`` atomically (temp file + rename); returns the path."""
    dataset.validate()
    path = Path(path)
    check(not path.is_dir(), f"{path} is a directory; give a file name for the dataset (e.g. {path / 'prefs.npz'})")
    tr = dataset.trajectories
    # A file object, not a name: np.savez would append '.npz' to names without it.
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(
            f, format=np.array(FORMAT), version=np.array(VERSION, np.int64),
            features=tr.features, rewards=tr.rewards, lengths=tr.lengths, source=tr.source, success=tr.success,
            columns=np.array(tr.columns, dtype=str), tags=np.array(tr.tags, dtype=str),
            split=dataset.split, origin=dataset.origin, offset=dataset.offset,
            pairs=dataset.pairs, labels=dataset.labels, teacher=np.array(dataset.teacher),
            seed=np.array(dataset.seed, np.int64), n_skipped=np.array(dataset.n_skipped, np.int64))
    return path


def _kind(a: np.ndarray, kinds: str, key: str, path) -> np.ndarray:
    check(a.dtype.kind in kinds, f"{path}: entry {key!r} has dtype {a.dtype}, not the format's; the file is damaged or not a misreward dataset")
    return a


def load(path: Path | str) -> PreferenceDataset:
    """Read and validate a dataset file written by ``save`` (a stage's through ``stage_file``)."""
    path = Path(path)
    with stage_file(path, f"the preference dataset {path.name}"):
        return _load(path)


def _load(path: Path) -> PreferenceDataset:
    check(path.is_file(), f"dataset file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            if "format" not in keys:
                hint = (" (it looks like a saved Trajectories file; pass it to 'misreward label --dataset' to label it)"
                        if {"features", "rewards", "columns"} <= keys else "")
                raise MisrewardError(f"{path} is not a misreward preference dataset: it has no 'format' entry{hint}")
            fmt = str(z["format"])
            check(fmt == FORMAT, f"{path} has format {fmt!r}, not {FORMAT!r}; it is not a misreward preference dataset")
            version = int(z["version"])
            check(version <= VERSION, f"{path} is format version {version}, newer than this misreward reads ({VERSION}); upgrade misreward")
            check(version >= 1, f"{path} has invalid format version {version}")
            missing = [k for k in KEYS if k not in keys]
            check(not missing, f"{path} lacks entries {missing}; the file is truncated or was not written by misreward")
            a = {k: z[k] for k in KEYS}
    except MisrewardError:
        raise
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile, zlib.error) as e:
        raise MisrewardError(f"cannot read dataset file {path}: {type(e).__name__}: {e}; it is truncated, corrupt "
                             "or not a .npz; rewrite it with 'misreward label'") from None
    for key, kinds in (("features", "f"), ("rewards", "f"), ("lengths", "iu"), ("source", "f"), ("success", "b"),
                       ("columns", "U"), ("tags", "U"), ("split", "U"), ("origin", "iu"), ("offset", "iu"),
                       ("pairs", "iu"), ("labels", "f"), ("teacher", "U"), ("seed", "iu"), ("n_skipped", "iu")):
        _kind(a[key], kinds, key, path)
    for key in ("teacher", "seed", "n_skipped"):
        check(a[key].shape == (), f"{path}: entry {key!r} must be a single value; got shape {a[key].shape}")
    check(a["pairs"].ndim == 2 and a["pairs"].shape[1] == 2, f"{path}: pairs must have shape (P, 2); got {a['pairs'].shape}")
    try:
        trajectories = Trajectories(a["features"], a["rewards"], [str(c) for c in a["columns"]], [str(c) for c in a["tags"]],
                                    a["source"], a["success"], a["lengths"])
        check(len(trajectories.tags) == trajectories.features.shape[2], "one tag per feature column is required")
        return PreferenceDataset(trajectories, a["pairs"], a["labels"], a["split"], str(a["teacher"]), int(a["seed"]),
                                 int(a["n_skipped"]), a["origin"], a["offset"])
    except MisrewardError as e:
        raise MisrewardError(f"invalid dataset file {path}: {e}") from None


# -- plain arrays for other tools --------------------------------------------------------------
EXPORTED = ("pairs", "labels", "features", "rewards", "lengths", "split")


def export_arrays(dataset: PreferenceDataset, directory: Path | str) -> dict[str, Path]:
    """Write ``pairs.npy`` (P, 2) int64, ``labels.npy`` (P,) float32 and, for convenience,
    ``features.npy``, ``rewards.npy``, ``lengths.npy`` and ``split.npy`` (unicode) into ``directory``,
    whole: an earlier export there is replaced only once the new one is complete."""
    directory = Path(directory)
    tr = dataset.trajectories
    arrays = {"pairs": dataset.pairs, "labels": dataset.labels, "features": tr.features, "rewards": tr.rewards,
              "lengths": tr.lengths, "split": dataset.split}
    with atomic_dir(directory, "pairs.npy", "exported arrays") as tmp:
        for name in EXPORTED:
            np.save(tmp / f"{name}.npy", arrays[name], allow_pickle=False)
    return {name: directory / f"{name}.npy" for name in EXPORTED}


def _read_npy(path: Path, what: str) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MisrewardError(f"{what} file {path} does not exist") from None
    except (ValueError, OSError, EOFError) as e:
        raise MisrewardError(f"cannot read {what} file {path} as a .npy array ({e})") from None


def import_arrays(dataset: PreferenceDataset, pairs: Path | str | np.ndarray, labels: Path | str | np.ndarray,
                  teacher: str = "imported") -> PreferenceDataset:
    """A copy of ``dataset`` with pairs and labels from plain arrays or ``.npy`` files (e.g. labels
    from people or another tool), validated like a loaded file."""
    p = _read_npy(Path(pairs), "pairs") if isinstance(pairs, (str, Path)) else np.asarray(pairs)
    l = _read_npy(Path(labels), "labels") if isinstance(labels, (str, Path)) else np.asarray(labels)
    check(p.dtype.kind in "iu" and p.ndim == 2 and p.shape[1:] == (2,),
          f"pairs must be an integer array of shape (P, 2); got {p.dtype} {p.shape}")
    check(l.dtype.kind in "fiub" and l.ndim == 1, f"labels must be a 1-D numeric array of P(second preferred); got {l.dtype} {l.shape}")
    return PreferenceDataset(dataset.trajectories, p, l, dataset.split, teacher, dataset.seed, 0,
                             dataset.origin, dataset.offset)
