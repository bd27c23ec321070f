"""The paper's Table 1: preference accuracies, learned and true returns and success of PREF and
GT, mean and spread over seeds, and the misidentification verdict."""

from __future__ import annotations

import numpy as np

from misreward.evaluation.rows import SAMPLED, TABLE1, RunRow
from misreward.evaluation.verdicts import run_verdict

# (key, label) of Table 1's columns and of the same policies with sampled actions, from RunRow's
# fields; the verdict reads the deterministic ones.
COLUMNS = [(c.name, c.label) for c in RunRow.metrics(TABLE1)]
STOCHASTIC_COLUMNS = [(c.name, c.label) for c in RunRow.metrics(SAMPLED)]
VERDICT_EVALUATION = "deterministic"


def verdict(row: dict) -> dict:
    """Misidentified when test accuracy is high, PREF is far below GT under the true reward (in
    return or in success), and the learned reward still ranks PREF above GT by a margin (so the
    failure is the reward's, not RL's): ``verdicts.run_verdict``, on the deterministic evaluation
    (``VERDICT_EVALUATION``)."""
    return {**run_verdict(row), "evaluation": VERDICT_EVALUATION}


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


def table_cells(groups: dict[str, dict], digits: int = 3, cell=None) -> tuple[list[str], list[list[str]]]:
    """Table 1 as a header and one row of cells per group (e.g. feature set): values as mean ± std,
    the sampled-action columns where the groups have them, the verdict (of the deterministic
    columns) last. ``cell(mean, std, key)`` writes column ``key``'s value (std None for one seed;
    default ``digits`` decimals). ``format_table`` writes it as Markdown; the reports with
    significant digits."""
    cell = cell or (lambda m, s, key: f"{m:.{digits}f}" + ("" if s is None else f" ± {s:.{digits}f}"))
    columns = COLUMNS + [c for c in STOCHASTIC_COLUMNS if all(c[0] in agg for agg in groups.values())]
    header = ["Features", *(t for _, t in columns), f"Verdict ({VERDICT_EVALUATION})"]
    rows = []
    for name, agg in groups.items():
        cells = [name]
        for key, _ in columns:
            cells.append(cell(agg[key], agg[key + "_std"] if agg["n_seeds"] > 1 else None, key))
        v = "misidentified" if agg["misidentified"] else "not misidentified"
        rows.append([*cells, f"{v} ({agg['misidentified_seeds']}/{agg['n_seeds']} seeds)"])
    return header, rows


def format_table(groups: dict[str, dict], digits: int = 3, cell=None) -> str:
    """``table_cells`` as a Markdown table."""
    header, rows = table_cells(groups, digits, cell)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
