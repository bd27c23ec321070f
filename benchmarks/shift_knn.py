"""The distribution shift of every stored run, by the discriminator and by k-nearest neighbours.

    python benchmarks/shift_knn.py ROOT [ROOT ...] [--csv shift_knn.csv] [--discriminator]

For every run under each results root (``ROOT/runs/**/results.json``: plain runs and study cells)
and each of its (feature set, seed) rows with reward-learning data and PREF rollouts: the
discriminator's symmetric KL and held-out accuracy as ``diagnose`` recorded them
(``diagnostics/diagnostics.json``; saturated at accuracy ≥ 0.997, where that KL measures the
classifier's confidence, not the shift), beside the kNN KL (``diagnostics.knn_kl``: mean, std and
5–95 % range over its subsamples) on the very trajectories the discriminator read (``--trajectories``
and ``--seed`` as ``diagnose`` ran: 50 and 0 unless told otherwise). Printed as a table and written
to ``--csv``. Nothing under ROOT is written. Rows ``diagnose`` never measured get their
discriminator KL fitted here, as ``diagnose`` would, with ``--discriminator``; empty otherwise.
A root moved since its runs were made still reads: stage paths fall back to ``ROOT/stages/<kind>/<hash>``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
from pathlib import Path

from common import machine

from misreward import tasks
from misreward.artifacts import read_json
from misreward.diagnostics.kl import symmetric_kl
from misreward.diagnostics.run import guarded, knn_shift, stored_shift_samples
from misreward.errors import MisrewardError, check
from misreward.evaluation.verdicts import SATURATED_ACCURACY
from misreward.threads import torch_threads

COLUMNS = ["task", "run", "feature_set", "seed", "kl", "kl_accuracy", "saturated", "kl_knn", "kl_knn_std", "kl_knn_low",
           "kl_knn_high", "kl_knn_pq", "kl_knn_qp", "knn_steps", "knn_dims", "discriminator_from", "seconds"]


def recorded_kl(run_dir: Path) -> dict:
    """(feature set, seed) → the discriminator KL ``diagnose`` wrote for that row."""
    path = run_dir / "diagnostics" / "diagnostics.json"
    if not path.exists():
        return {}
    return {(r["feature_set"], r["seed"]): r.get("kl", {}) for r in read_json(path)["rows"]}


def shift_rows(root: Path, trajectories: int = 50, seed: int = 0, discriminator: bool = False):
    """One row (``COLUMNS``) per (feature set, seed) of every run under ``root``, as each is measured."""
    paths = sorted((root / "runs").rglob("results.json"))
    check(paths, f"no runs under {root}/runs; pass a results root (the directory holding runs/ and stages/)")
    for path in paths:
        results = read_json(path)
        run_dir, task = path.parent, results["config"]["task"]
        spec, known = tasks.get(task), recorded_kl(run_dir)
        for row in results["rows"]:
            t = time.perf_counter()
            samples = stored_shift_samples(root, spec, row, trajectories, seed)
            if samples is None:
                continue
            p, q = samples
            kl, source = known.get((row["feature_set"], row["seed"]), {}), "diagnose"
            if "symmetric" not in kl and discriminator:
                with torch_threads(1):
                    kl = guarded(lambda: symmetric_kl(p.features, q.features, p.lengths, q.lengths, seed=seed).to_dict(), "KL")
                source = "fitted here"
            knn = guarded(lambda: knn_shift(p, q, seed), "kNN KL")
            acc = kl.get("accuracy")
            yield {"task": task, "run": str(run_dir.relative_to(root / "runs")), "feature_set": row["feature_set"],
                   "seed": row["seed"], "kl": kl.get("symmetric"), "kl_accuracy": acc,
                   "saturated": None if acc is None else acc >= SATURATED_ACCURACY, "kl_knn": knn.get("symmetric"),
                   "kl_knn_std": knn.get("std"), "kl_knn_low": knn.get("low"), "kl_knn_high": knn.get("high"),
                   "kl_knn_pq": knn.get("kl_pq"), "kl_knn_qp": knn.get("kl_qp"), "knn_steps": knn.get("n"),
                   "knn_dims": knn.get("dims"), "discriminator_from": source if "symmetric" in kl else "",
                   "seconds": round(time.perf_counter() - t, 2)}


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path, help="results roots (each holds runs/ and stages/)")
    ap.add_argument("--csv", type=Path, default=Path("shift_knn.csv"), help="where to write the rows (default ./shift_knn.csv)")
    ap.add_argument("--trajectories", type=int, default=50, help="trajectories a side, as diagnose's --kl-trajectories (default 50)")
    ap.add_argument("--seed", type=int, default=0, help="the diagnostics' seed, as diagnose's --seed (default 0)")
    ap.add_argument("--discriminator", action="store_true", help="fit the discriminator KL of rows diagnose never measured")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(" | ".join(COLUMNS))
    rows = (row for root in args.roots for row in shift_rows(root.absolute(), args.trajectories, args.seed, args.discriminator))
    try:
        first = next(rows, None)  # a first root without runs fails here, before the CSV is opened
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            out = csv.DictWriter(f, COLUMNS, lineterminator="\n")
            out.writeheader()
            for row in itertools.chain([] if first is None else [first], rows):
                out.writerow(row)
                f.flush()
                print(" | ".join(_cell(row[c]) for c in COLUMNS), flush=True)
    except MisrewardError as e:
        sys.exit(f"error: {e}")
    print(f"wrote {args.csv}")


if __name__ == "__main__":
    main()
