"""The online loop over its rounds (the paper's "Training the reward and policy together
iteratively" figure): test accuracy, true return, success and learned return per round, from the
``history`` column of an iterative study's rows (``studies.load_results``), mean over seeds per
feature set, with GT's true return and success as dashed lines."""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from misreward.errors import check  # noqa: E402

METRICS = {"test_accuracy": "Test accuracy", "true_return": "True return", "success": "Success",
           "learned_return": "Learned return"}
GT_COLUMNS = {"true_return": "true_gt", "success": "success_gt"}


def history_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per cell and round (round 0 is the offline reward and PREF policy); cells without
    online rounds contribute none."""
    rows = [{"feature_set": r.feature_set, "seed": r.seed, "round": h["round"], **{m: h[m] for m in METRICS}}
            for r in df.itertuples() for h in json.loads(r.history)]
    return pd.DataFrame(rows, columns=["feature_set", "seed", "round", *METRICS])


def rounds_figure(df: pd.DataFrame, title: str = ""):
    """The per-round curves of a study's rows; one line per feature set."""
    table = history_table(df)
    check(len(table) > 0, "no cell has online rounds (iterations > 0) to draw")
    means = table.groupby(["feature_set", "round"], as_index=False)[list(METRICS)].mean()
    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.6 * len(METRICS), 3.2))
    for ax, (metric, name) in zip(axes, METRICS.items()):
        for fs, g in means.groupby("feature_set"):
            ax.plot(g["round"], g[metric], marker="o", label=fs)
        if metric in GT_COLUMNS:  # one GT policy per seed, whatever the feature set
            ax.axhline(df[GT_COLUMNS[metric]].mean(), ls="--", lw=1, color="k", label="GT")
        ax.set_title(name)
        ax.set_xlabel("round")
    axes[1].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
