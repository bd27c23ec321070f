"""Every figure of the report pages, and the one place the reports set matplotlib's offscreen backend.

The studies' figures in the paper's form, from a seed-aggregated summary (``studies.aggregate``):
bars with 95% bootstrap intervals, sensitivity lines (distractors kept, KL penalty λ), grouped
noise / capacity bars; the online rounds of an iterative study; a run's returns per feature set."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from misreward.errors import check  # noqa: E402
from misreward.reports.rounds import GT_COLUMNS, METRICS, history_table  # noqa: E402

PREF, GT = "tab:red", "tab:blue"


def _err(s: pd.DataFrame, m: str) -> np.ndarray:
    return np.abs(np.stack([s[m] - s[m + "_low"], s[m + "_high"] - s[m]]).astype(float))


def pref_gt_bars(s: pd.DataFrame, labels: list[str], title: str = ""):
    """True return and success of PREF vs GT per group, with 95% bootstrap intervals over seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(max(7, 1.3 * len(s) + 3), 3.6))
    x = np.arange(len(s))
    for ax, metric, name in ((axes[0], "true", "True return"), (axes[1], "success", "Success")):
        for k, (who, color) in enumerate((("pref", PREF), ("gt", GT))):
            m = f"{metric}_{who}"
            ax.bar(x + (k - 0.5) * 0.38, s[m], 0.38, yerr=_err(s, m), color=color, capsize=3, label=who.upper())
        ax.set_xticks(x, labels, rotation=30 if len(s) > 3 else 0, ha="right" if len(s) > 3 else "center", fontsize=8)
        ax.set_title(name)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def grouped_bars(s: pd.DataFrame, x: str, hue: str, metrics=(("true_pref", "True return (PREF)"), ("success_pref", "Success (PREF)")),
                 title: str = ""):
    """PREF's metrics per ``x`` value (e.g. teacher), one bar per ``hue`` value (e.g. feature set),
    with the GT mean of each hue as a dashed line (the noise and capacity figures)."""
    xs, hues = list(dict.fromkeys(s[x])), list(dict.fromkeys(s[hue]))
    fig, axes = plt.subplots(1, len(metrics), figsize=(max(7, 1.1 * len(xs) * len(hues) + 3), 3.6))
    axes = np.atleast_1d(axes)
    width = 0.8 / len(hues)
    colors = plt.cm.tab10.colors
    for ax, (m, name) in zip(axes, metrics):
        for k, h in enumerate(hues):
            sub = s[s[hue] == h].set_index(x).reindex(xs)
            ax.bar(np.arange(len(xs)) + (k - (len(hues) - 1) / 2) * width, sub[m], width, yerr=_err(sub, m),
                   color=colors[k % 10], capsize=3, label=f"{hue}={h}")
            gt = m.replace("_pref", "_gt")
            if gt in sub and gt != m:
                ax.axhline(float(np.nanmean(sub[gt])), color=colors[k % 10], ls="--", lw=1)
        ax.set_xticks(np.arange(len(xs)), [str(v) for v in xs], rotation=20, ha="right", fontsize=8)
        ax.set_title(name + " (dashed: GT)")
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def sensitivity_line(s: pd.DataFrame, x: str = "distractors_kept", title: str = "",
                     xlabel: str = "distractor columns kept", xscale: str = "linear"):
    """True return and success of PREF against a numeric factor ``x`` (Fig. 3b: distractor columns
    kept; the KL-penalty figure: λ, on a ``symlog`` scale so λ = 0 shows), with the 95% interval
    as a band and GT as a dashed reference."""
    s = s.assign(**{x: s[x].astype(float)}).sort_values(x)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, metric, name in ((axes[0], "true", "True return"), (axes[1], "success", "Success")):
        xv = s[x]
        ax.plot(xv, s[f"{metric}_pref"], "o-", color=PREF, label="PREF")
        ax.fill_between(xv, s[f"{metric}_pref_low"], s[f"{metric}_pref_high"], color=PREF, alpha=0.2)
        ax.plot(xv, s[f"{metric}_gt"], "--", color=GT, label="GT")
        if xscale == "symlog":  # linear up to the smallest non-zero value, logarithmic beyond
            ax.set_xscale("symlog", linthresh=float(xv[xv > 0].min()) if (xv > 0).any() else 1.0)
        ax.set_xlabel(xlabel)
        ax.set_title(name)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    return fig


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


def returns_figure(groups: dict[str, dict]):
    """True return, learned return and success of PREF and GT per feature set (mean ± std over seeds)."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    names = list(groups)
    x = np.arange(len(names))
    for ax, (metric, title) in zip(axes, (("true", "True return"), ("learned", "Learned return"), ("success", "Success"))):
        for k, (who, color) in enumerate((("pref", PREF), ("gt", GT))):
            means = [groups[n][f"{metric}_{who}"] for n in names]
            stds = [groups[n][f"{metric}_{who}_std"] for n in names]
            ax.bar(x + (k - 0.5) * 0.38, means, 0.38, yerr=stds, color=color, label=who.upper(), capsize=3)
        ax.set_xticks(x, names)
        ax.set_title(title)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend()
    fig.tight_layout()
    return fig


def save(fig, path) -> str:
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name
