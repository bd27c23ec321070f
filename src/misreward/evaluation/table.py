"""The paper's Table 1: preference accuracies, learned and true returns and success of PREF and
GT, mean and spread over seeds, and the misidentification verdict."""

from __future__ import annotations

import numpy as np

from misreward.evaluation.rows import SAMPLED, TABLE1, RunRow

# (key, label) of Table 1's columns and of the same policies with sampled actions, from RunRow's
# fields; the verdict reads the deterministic ones.
COLUMNS = [(c.name, c.label) for c in RunRow.metrics(TABLE1)]
STOCHASTIC_COLUMNS = [(c.name, c.label) for c in RunRow.metrics(SAMPLED)]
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
    # Accuracies that reward stages stored as float32 (before ``evaluate`` gave exact ratios) sit up
    # to 1e-7 below their fraction: 0.9 exactly must count as high.
    signs = {"high_test_accuracy": bool(row["test_acc"] >= HIGH_TEST_ACCURACY - 1e-6),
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


def table_cells(groups: dict[str, dict], digits: int = 3) -> tuple[list[str], list[list[str]]]:
    """Table 1 as a header and one row of cells per group (e.g. feature set): values as mean ± std,
    the sampled-action columns where the groups have them, the verdict (of the deterministic
    columns) last. ``format_table`` writes it as Markdown; the HTML report as a table."""
    columns = COLUMNS + [c for c in STOCHASTIC_COLUMNS if all(c[0] in agg for agg in groups.values())]
    header = ["Features", *(t for _, t in columns), f"Verdict ({VERDICT_EVALUATION})"]
    rows = []
    for name, agg in groups.items():
        cells = [name]
        for key, _ in columns:
            cells.append(f"{agg[key]:.{digits}f}" + (f" ± {agg[key + '_std']:.{digits}f}" if agg["n_seeds"] > 1 else ""))
        v = "misidentified" if agg["misidentified"] else "not misidentified"
        rows.append([*cells, f"{v} ({agg['misidentified_seeds']}/{agg['n_seeds']} seeds)"])
    return header, rows


def format_table(groups: dict[str, dict], digits: int = 3) -> str:
    """``table_cells`` as a Markdown table."""
    header, rows = table_cells(groups, digits)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
