"""Aggregation over seeds: mean and 95% percentile-bootstrap intervals (``scipy.stats.bootstrap``)
and the interquartile mean (rliable's: ``scipy.stats.trim_mean`` cutting a quarter at each end),
used by the results store and the report."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

CONFIDENCE = 0.95
N_BOOTSTRAP = 2000


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of values (rliable); the mean for < 4 values.
    NaNs are dropped (all NaN: NaN)."""
    x = np.asarray(values, dtype=float)
    x = x[~np.isnan(x)]
    return float(stats.trim_mean(x, 0.25)) if len(x) else float("nan")


def bootstrap_ci(values, statistic=np.mean, n_bootstrap: int = N_BOOTSTRAP, confidence: float = CONFIDENCE,
                 seed: int = 0) -> tuple[float, float, float]:
    """(statistic, low, high): the percentile bootstrap interval of ``statistic`` over resampled
    seeds. One value gives a zero-width interval; NaNs are dropped (all NaN: NaNs)."""
    x = np.asarray(values, dtype=float)
    x = x[~np.isnan(x)]
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    point = float(statistic(x))
    if len(x) == 1:  # scipy needs two observations; one seed has no spread to resample
        return point, point, point
    ci = stats.bootstrap((x,), statistic, n_resamples=n_bootstrap, confidence_level=confidence, method="percentile",
                         rng=np.random.default_rng(seed)).confidence_interval
    return point, float(ci.low), float(ci.high)


def summarize(df: pd.DataFrame, by: list[str], metrics: list[str], n_bootstrap: int = N_BOOTSTRAP,
              seed: int = 0) -> pd.DataFrame:
    """One row per group of ``by``: ``n_seeds`` and, per metric, ``<m>`` (mean), ``<m>_low``,
    ``<m>_high`` (95% bootstrap interval of the mean) and ``<m>_iqm``. Groups keep their first
    appearance order."""
    rows = []
    metrics = [m for m in metrics if m in df.columns]
    for key, g in df.groupby(by, sort=False, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(by, key))
        row["n_seeds"] = int(g["seed"].nunique()) if "seed" in g else len(g)
        for m in metrics:
            values = pd.to_numeric(g[m], errors="coerce").to_numpy(dtype=float)
            row[m], row[m + "_low"], row[m + "_high"] = bootstrap_ci(values, n_bootstrap=n_bootstrap, seed=seed)
            row[m + "_iqm"] = iqm(values)
        rows.append(row)
    return pd.DataFrame(rows)


def fmt_ci(row, metric: str, digits: int = 2) -> str:
    """``mean [low, high]`` (just the mean when the interval has zero width, e.g. one seed)."""
    m, lo, hi = row[metric], row[metric + "_low"], row[metric + "_high"]
    if m is None or (isinstance(m, float) and np.isnan(m)):
        return "n/a"
    if hi - lo < 10 ** -(digits + 1):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
