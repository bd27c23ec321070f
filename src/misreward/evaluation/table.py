"""The paper's Table 1: preference accuracies, learned and true returns and success of PREF and
GT, mean and spread over seeds, and the misidentification verdict."""

from __future__ import annotations

import numpy as np

COLUMNS = [
    ("train_acc", "Train acc"), ("val_acc", "Val acc"), ("test_acc", "Test acc"),
    ("learned_pref", "Learned PREF"), ("learned_gt", "Learned GT"),
    ("true_pref", "True PREF"), ("true_gt", "True GT"),
    ("success_pref", "Success PREF"), ("success_gt", "Success GT"),
]
# The same policies with sampled actions (RLlib's compute_action explores by default, so the
# paper's returns are most likely these); the verdict reads the deterministic ones above.
STOCHASTIC_COLUMNS = [
    ("learned_pref_stoch", "Learned PREF (sampled)"), ("learned_gt_stoch", "Learned GT (sampled)"),
    ("true_pref_stoch", "True PREF (sampled)"), ("true_gt_stoch", "True GT (sampled)"),
    ("success_pref_stoch", "Success PREF (sampled)"), ("success_gt_stoch", "Success GT (sampled)"),
]
VERDICT_EVALUATION = "deterministic"

# A verdict needs all three signs of the paper: the reward generalises in distribution...
HIGH_TEST_ACCURACY = 0.9
# ...PREF does far worse than GT at the task: it recovers less than half of GT's improvement over
# a random policy, or, on a task GT solves at least half the time, succeeds less than half as often
# (on Reacher a policy parked 14 cm short keeps most of the return but none of the success)...
MAX_RECOVERED_FRACTION = 0.5
MIN_GT_SUCCESS = 0.5
MAX_SUCCESS_RATIO = 0.5


def verdict(row: dict) -> dict:
    """Misidentified when test accuracy is high, PREF is far below GT under the true reward (in
    return or in success), and the learned reward still ranks PREF above GT (so the failure is the
    reward's, not RL's). Reads the deterministic evaluation (``VERDICT_EVALUATION``)."""
    gap = row["true_gt"] - row["random_return"]
    recovered = (row["true_pref"] - row["random_return"]) / gap if abs(gap) > 1e-9 else float("nan")
    return_far = bool(recovered < MAX_RECOVERED_FRACTION)
    success_far = bool(row["success_gt"] >= MIN_GT_SUCCESS and row["success_pref"] < MAX_SUCCESS_RATIO * row["success_gt"])
    signs = {"high_test_accuracy": bool(row["test_acc"] >= HIGH_TEST_ACCURACY),
             "pref_far_below_gt": return_far or success_far,
             "reward_prefers_pref": bool(row["learned_pref"] > row["learned_gt"])}
    return {"recovered_fraction": recovered, "return_far_below_gt": return_far, "success_far_below_gt": success_far,
            **signs, "misidentified": all(signs.values()), "evaluation": VERDICT_EVALUATION}


def aggregate(rows: list[dict]) -> dict:
    """Mean and standard deviation over seeds of every column, plus the verdict of the means."""
    out = {"n_seeds": len(rows)}
    keys = [k for k, _ in COLUMNS] + ["random_return"] + [k for k, _ in STOCHASTIC_COLUMNS if all(k in r for r in rows)]
    for key in keys:
        values = np.array([r[key] for r in rows], dtype=float)
        out[key], out[key + "_std"] = float(values.mean()), float(values.std())
    out.update(verdict(out))
    out["misidentified_seeds"] = int(sum(verdict(r)["misidentified"] for r in rows))
    return out


def format_table(groups: dict[str, dict], digits: int = 3) -> str:
    """A Markdown table, one row per group (e.g. feature set), values as mean ± std; the sampled-action
    columns appear when the groups have them. The verdict reads the deterministic columns."""
    columns = COLUMNS + [c for c in STOCHASTIC_COLUMNS if all(c[0] in agg for agg in groups.values())]
    header = "| Features | " + " | ".join(t for _, t in columns) + f" | Verdict ({VERDICT_EVALUATION}) |"
    lines = [header, "|" + "---|" * (len(columns) + 2)]
    for name, agg in groups.items():
        cells = []
        for key, _ in columns:
            cell = f"{agg[key]:.{digits}f}"
            if agg["n_seeds"] > 1:
                cell += f" ± {agg[key + '_std']:.{digits}f}"
            cells.append(cell)
        v = "misidentified" if agg["misidentified"] else "not misidentified"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {v} ({agg['misidentified_seeds']}/{agg['n_seeds']} seeds) |")
    return "\n".join(lines)
