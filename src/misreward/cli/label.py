"""``misreward label``: label all pairs of trajectories (or segments) with a simulated teacher and
write a preference dataset file (``docs/dataset-format.md``)."""

from __future__ import annotations

import math
from pathlib import Path

from misreward import teachers
from misreward.data import dataset_file
from misreward.data.segments import MODES
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError, check
from misreward.output import print_json
from misreward.reward.arrays import load_array
from misreward.teachers.datasets import label_dataset, random_split, read_trajectories
from misreward.teachers.spec import EXAMPLE
from misreward.validation import check_memory, check_value, pairs_bytes

TAGS = ("causal", "distractor", "unknown")


def read_names_and_tags(path: Path | None, task: str | None, d: int) -> tuple[list[str], list[str]]:
    """Feature names and tags: from a text file (``name`` or ``name tag`` per line), a task, or f0..f{d-1}."""
    if task is not None:
        from misreward import tasks

        spec = tasks.get(task)
        check(spec.dim == d, f"task {task!r} has {spec.dim} feature columns but the data has {d}; drop --task or fix the data")
        return list(spec.columns), list(spec.column_tags)
    if path is None:
        return [f"f{i}" for i in range(d)], ["unknown"] * d
    try:
        lines = [line.split() for line in Path(path).read_text().splitlines() if line.strip()]
    except OSError as e:
        raise MisrewardError(f"cannot read feature names from {path}: {e}") from None
    check(len(lines) == d, f"{path} names {len(lines)} features but the data has {d} columns; give one name per line")
    check(all(len(w) in (1, 2) for w in lines), f"{path}: each line must be 'name' or 'name tag'")
    tags = [w[1].lower() if len(w) == 2 else "unknown" for w in lines]
    bad = sorted(set(tags) - set(TAGS))
    check(not bad, f"{path}: unknown tag(s) {bad}; use {', '.join(TAGS)}")
    return [w[0] for w in lines], tags


def _inputs(args):
    if args.dataset is not None:
        check(args.features is None and args.rewards is None, "give either --dataset or --features/--rewards, not both")
        trajectories, split, origin, offset = read_trajectories(args.dataset)
        if split is None:
            split = random_split(len(trajectories), args.val_frac, args.test_frac, args.seed)
        elif args.val_frac or args.test_frac:
            raise MisrewardError(f"{args.dataset} already has a split; drop --val-frac/--test-frac")
        return trajectories, split, origin, offset
    check(args.features is not None and args.rewards is not None,
          "give --features F.npy and --rewards R.npy (or --dataset FILE)")
    features, rewards = load_array(args.features, "features"), load_array(args.rewards, "rewards")
    check(features.ndim == 3, f"features must have shape (N, T, D); got shape {features.shape}")
    names, tags = read_names_and_tags(args.feature_names, args.task, features.shape[2])
    source = load_array(args.source, "source") if args.source else None
    lengths = load_array(args.lengths, "lengths") if args.lengths else None
    trajectories = Trajectories(features, rewards, names, tags, source, None, lengths)
    return trajectories, random_split(len(trajectories), args.val_frac, args.test_frac, args.seed), None, None


def check_label_memory(n: int, shape: tuple[int, int], segment_length: int | None, per_trajectory: int,
                       all_pairs: bool = True) -> None:
    """The segments (or trajectories) and (``all_pairs``) all pairs among them, before any is cut or labelled."""
    count, steps = (n * per_trajectory, segment_length) if segment_length else (n, shape[0])
    what = f"{count:,} segments ({per_trajectory:,} per trajectory)" if segment_length else f"{count:,} trajectories"
    check_memory(f"labelling {'all pairs of ' if all_pairs else ''}{what}",
                 pairs_bytes(count) * all_pairs + 8 * count * steps * shape[1],
                 "give fewer --segments-per-trajectory, or --pairs to label" if segment_length else "give --pairs to label")


def _label(args) -> None:
    # every setting before reading any data
    check_value("seed", args.seed)
    for flag, frac in (("--val-frac", args.val_frac), ("--test-frac", args.test_frac)):
        check(math.isfinite(frac) and 0 <= frac < 1, f"{flag} must lie in [0, 1); got {frac}")
    check(args.segments_per_trajectory >= 1, f"--segments-per-trajectory must be >= 1; got {args.segments_per_trajectory}")
    check(not args.out.is_dir(), f"--out {args.out} is a directory; give a file name for the dataset (e.g. {args.out / 'prefs.npz'})")
    check(args.export is None or not args.export.exists() or args.export.is_dir(), f"--export {args.export} is a file; give a directory")
    teachers.parse(args.teacher)
    trajectories, split, origin, offset = _inputs(args)
    check_label_memory(len(trajectories), trajectories.features.shape[1:], args.segment_length, args.segments_per_trajectory,
                       args.pairs is None)
    pairs = None
    if args.pairs is not None:
        pairs = load_array(args.pairs, "pairs")
        check(pairs.dtype.kind in "iu" and pairs.ndim == 2 and pairs.shape[1:] == (2,),
              f"--pairs must hold an integer array of shape (P, 2); got {pairs.dtype} {pairs.shape}")
    dataset, labelling = label_dataset(trajectories, args.teacher, args.seed, split, pairs, args.segment_length,
                                       args.segment_mode, args.segments_per_trajectory, origin, offset)
    dataset_file.save(dataset, args.out)
    result = {**dataset.stats(), **labelling.stats(), "out": str(args.out)}
    if args.export is not None:
        result["exported"] = {k: str(v) for k, v in dataset_file.export_arrays(dataset, args.export).items()}
    print_json(result)


def add_commands(sub) -> None:
    p = sub.add_parser("label", help="label all pairs of trajectories with a simulated teacher; write a dataset file",
                       description="Label all pairs within each split with a teacher spec such as "
                                   f"{EXAMPLE!r}, write a preference dataset file, print its statistics as JSON.")
    p.add_argument("--features", type=Path, help="(N, T, D) .npy of per-step features")
    p.add_argument("--rewards", type=Path, help="(N, T) .npy of per-step true rewards (zeros on padding)")
    p.add_argument("--dataset", type=Path, help="a preference dataset file or saved Trajectories .npz, in place of the arrays")
    p.add_argument("--teacher", default="oracle", help="teacher spec, e.g. stochastic:beta=1 or myopic:gamma=0.99+mistakes:eps=0.1")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and of a stochastic teacher (default 0)")
    p.add_argument("--out", type=Path, required=True, help="dataset file to write (.npz)")
    p.add_argument("--feature-names", type=Path, help="text file, one 'name' or 'name tag' (causal/distractor) per line")
    p.add_argument("--task", help="take feature names and tags from a task (e.g. reacher)")
    p.add_argument("--source", type=Path, help="(N,) .npy of each trajectory's noise ε")
    p.add_argument("--lengths", type=Path, help="(N,) .npy of real trajectory lengths (default: all T)")
    p.add_argument("--val-frac", type=float, default=0.0, help="fraction of trajectories held out as val (default 0)")
    p.add_argument("--test-frac", type=float, default=0.0, help="fraction held out as test (default 0)")
    p.add_argument("--pairs", type=Path, help="(P, 2) .npy of pairs to label instead of all within-split pairs")
    p.add_argument("--segment-length", type=int, help="compare segments of this many steps instead of whole trajectories")
    p.add_argument("--segment-mode", choices=MODES, default="random",
                   help="random: random start per segment; aligned: every non-overlapping window")
    p.add_argument("--segments-per-trajectory", type=int, default=1, help="random segments cut from each trajectory")
    p.add_argument("--export", type=Path, help="also write pairs.npy, labels.npy, ... into this directory")
    p.set_defaults(func=_label)
