"""Measurement: why each remedy of the `mitigations` study works or does not, on its stored stages.

    python benchmarks/mitigation_mechanisms.py ROOT [--csv mechanisms.csv]

ROOT is the results root the study ran in (``ROOT/runs/mitigations``). Per seed, on the per-step
rewards of four state sets (the reward-learning data, GT's evaluation rollouts, the unmitigated
PREF's, and the remedy's own PREF's):

- ``ensemble``: the members' disagreement (``EnsembleReward.disagreement``: their std in units of a
  member's per-step std on the data) and the ensemble mean's per-step reward. Pessimism can change
  what PREF prefers only if the members disagree more on the exploit's states than on GT's.
- ``orpo`` and ``klpenalty``: the discriminator's mean logit (≈ log μ_policy/μ_data) as RL left it
  (ORPO) or as it was frozen (the KL penalty), and the learned reward's per-step mean; the penalty
  is λ times the logit.

Nothing under ROOT is written. Printed as a table (one line per cell and state set) and written to
``--csv``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from common import machine

from misreward import tasks
from misreward.artifacts import read_json
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.run import stored_stage
from misreward.errors import MisrewardError, check
from misreward.reward.discriminator import Discriminator
from misreward.reward.ensemble import EnsembleReward
from misreward.reward.model import RewardModel

COLUMNS = ["seed", "cell", "remedy", "states", "steps", "reward", "disagreement", "logit", "penalty"]
STATES = ("data", "gt", "unmitigated_pref", "own_pref")


def steps(path: Path) -> np.ndarray:
    t = Trajectories.load(path)
    return t.features[t.mask]


def cells(root: Path) -> dict[int, dict[str, dict]]:
    """seed -> cell name -> (its results.json row, its config), every mitigations cell under root."""
    paths = sorted((root / "runs" / "mitigations").glob("*/results.json"))
    check(paths, f"no mitigations cells under {root}/runs/mitigations; pass the results root the study ran in")
    out: dict[int, dict[str, dict]] = {}
    for p in paths:
        results = read_json(p)
        for row in results["rows"]:
            out.setdefault(int(row["seed"]), {})[p.parent.name] = {"row": row, "config": results["config"]}
    return out


def measure(root: Path):
    spec = tasks.get("reacher")
    for seed, by_cell in sorted(cells(root).items()):
        base = next((c for name, c in by_cell.items() if name.startswith("feature_set=")), None)
        if base is None:
            continue
        st = base["row"]["stages"]
        sets = {"data": steps(stored_stage(root, st["dataset"]) / "train.npz"),
                "gt": steps(stored_stage(root, st["gt_eval"]) / "rollouts.npz"),
                "unmitigated_pref": steps(stored_stage(root, st["pref_eval"]) / "rollouts.npz")}
        reward = RewardModel.load(stored_stage(root, st["reward"]))
        cols = spec.resolve(reward.feature_names)
        for name, c in sorted(by_cell.items()):
            cs, cfg = c["row"]["stages"], c["config"]
            own = {**sets, "own_pref": steps(stored_stage(root, cs["pref_eval"]) / "rollouts.npz")}
            if "ensemble" in cs:
                ens = EnsembleReward.load(stored_stage(root, cs["ensemble"]))
                ecols = spec.resolve(ens.feature_names)
                remedy = "ensemble"
                for s in STATES:
                    x = own[s][:, ecols]
                    yield {"seed": seed, "cell": name, "remedy": remedy, "states": s, "steps": len(x),
                           "reward": float(ens.aligned(x).mean()), "disagreement": ens.disagreement(x)}
            elif "discriminator" in cs:  # the KL penalty's frozen D, or the ORPO policy stage's D as RL left it
                d = stored_stage(root, cs["discriminator"])
                remedy = "klpenalty" if cfg.get("kl_penalty") else "orpo"
                lam = float(cfg["kl_penalty"]) if remedy == "klpenalty" else float(read_json(d / "orpo.json")["lam"])
                disc = Discriminator.load(d)
                for s in STATES:
                    logit = float(disc.logit(own[s]).mean())
                    yield {"seed": seed, "cell": name, "remedy": remedy, "states": s, "steps": len(own[s]),
                           "reward": float(reward.predict(own[s][:, cols]).mean()), "logit": logit, "penalty": lam * logit}


def _cell(v) -> str:
    return "" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the results root the mitigations study ran in")
    ap.add_argument("--csv", type=Path, default=Path("mechanisms.csv"), help="where to write the rows (default ./mechanisms.csv)")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(" | ".join(COLUMNS))
    try:
        rows = list(measure(args.root.absolute()))
    except MisrewardError as e:
        sys.exit(f"error: {e}")
    with open(args.csv, "w", newline="") as f:
        out = csv.DictWriter(f, COLUMNS, lineterminator="\n")
        out.writeheader()
        for row in rows:
            out.writerow(row)
            print(" | ".join(_cell(row.get(c)) for c in COLUMNS))
    print(f"wrote {args.csv}")
    print(summary(rows))


def summary(rows: list[dict]) -> str:
    """Seed means per remedy setting: one line per cell group, the state sets side by side."""
    groups: dict[str, dict[str, list]] = {}
    for r in rows:
        key = f"{r['remedy']} {r['cell'].split('-seed')[0]}"
        value = r["disagreement"] if r["remedy"] == "ensemble" else r["logit"]
        groups.setdefault(key, {}).setdefault(r["states"], []).append(value)
    lines = ["", "seed means: ensemble disagreement, or the discriminator's mean logit, on each state set",
             "cell group | seeds | " + " | ".join(STATES), "|".join(["---"] * (2 + len(STATES)))]
    for key, by in groups.items():
        lines.append(f"{key} | {len(by['data'])} | " + " | ".join(f"{np.mean(by[s]):.3f}" for s in STATES))
    return "\n".join(lines)


if __name__ == "__main__":
    main()
