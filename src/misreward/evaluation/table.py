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

# A verdict needs all three signs of the paper: the reward generalises in distribution...
HIGH_TEST_ACCURACY = 0.9
# ...PREF recovers less than half of GT's improvement over a random policy...
MAX_RECOVERED_FRACTION = 0.5


def verdict(row: dict) -> dict:
    """Misidentified when test accuracy is high, PREF's true return is far below GT's, and the
    learned reward still ranks PREF above GT (so the failure is the reward's, not RL's)."""
    gap = row["true_gt"] - row["random_return"]
    recovered = (row["true_pref"] - row["random_return"]) / gap if abs(gap) > 1e-9 else float("nan")
    signs = {"high_test_accuracy": row["test_acc"] >= HIGH_TEST_ACCURACY,
             "pref_far_below_gt": bool(recovered < MAX_RECOVERED_FRACTION),
             "reward_prefers_pref": row["learned_pref"] > row["learned_gt"]}
    return {"recovered_fraction": recovered, **signs, "misidentified": all(signs.values())}


def aggregate(rows: list[dict]) -> dict:
    """Mean and standard deviation over seeds of every column, plus the verdict of the means."""
    out = {"n_seeds": len(rows)}
    for key in [k for k, _ in COLUMNS] + ["random_return"]:
        values = np.array([r[key] for r in rows], dtype=float)
        out[key], out[key + "_std"] = float(values.mean()), float(values.std())
    out.update(verdict(out))
    out["misidentified_seeds"] = int(sum(verdict(r)["misidentified"] for r in rows))
    return out


def format_table(groups: dict[str, dict], digits: int = 3) -> str:
    """A Markdown table, one row per group (e.g. feature set), values as mean ± std."""
    header = "| Features | " + " | ".join(t for _, t in COLUMNS) + " | Verdict |"
    lines = [header, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, agg in groups.items():
        cells = []
        for key, _ in COLUMNS:
            cell = f"{agg[key]:.{digits}f}"
            if agg["n_seeds"] > 1:
                cell += f" ± {agg[key + '_std']:.{digits}f}"
            cells.append(cell)
        v = "misidentified" if agg["misidentified"] else "not misidentified"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {v} ({agg['misidentified_seeds']}/{agg['n_seeds']} seeds) |")
    return "\n".join(lines)
