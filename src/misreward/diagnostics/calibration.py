"""How far to trust a pre-RL flag: every pre-RL signal scored against RL outcomes, and the rule
``misreward check`` reads its calibrated probability from.

A calibration row is one reward with an RL outcome (``studies.calibration.collect`` writes them to
a CSV): the run's verdict (``evaluation.verdicts.run_verdict``, the project's one rule), PREF's
true-return gap to GT, and the signals of ``SIGNALS``, measured as ``misreward check`` measures
them (``diagnostics.screen.pre_rl``, then ``signals``).

``calibrate(rows)`` scores each signal alone and combined rules (logistic regression on
standardised signals, class-balanced, L2-penalised) leave-one-task-out: a rule is fitted on every
task but one and predicts that one, and the held-out predictions give the AUC and balanced
accuracy for the verdict and Spearman's ρ with PREF's shortfall (1 − the share of GT's true-return
gain over random actions that PREF recovers), each with a bootstrap 95 % interval. A held-out task
with one verdict only, or training tasks with one, gives "n/a", never a number. ``fit_rule`` fits
check's rule on all rows and records what they cover (tasks, feature counts, signal ranges, the
behaviour flag's hit rate per task); ``trust`` applies it to one reward.
"""

from __future__ import annotations

import csv
import datetime
import math
from pathlib import Path

import numpy as np
from scipy import stats

from misreward.artifacts import atomic_file, read_json, write_json
from misreward.errors import MisrewardError, check
from misreward.tasks.spec import DISTRACTOR

# name -> what it measures; each is a number per reward (NaN where it could not be measured)
SIGNALS = {
    "behaviour_flag": "the behaviour probe flags a behaviour (1) or none (0)",
    "behaviour_margin": "learned return of the best behaviour far below the reference, minus the reference's, "
                        "in the std of the behaviours' learned returns (> 0: flagged)",
    "probe_score": "ascent probe: learned − true reward gain under optimisation (σ)",
    "epic_rewl": "EPIC distance to the true reward on the reward-learning data",
    "test_acc": "preference accuracy on oracle-labelled test pairs",
    "probe_off_support": "share of the ascent probe's endpoints with a reward input outside the data's range",
    "distractor_share": "share of the saliency importance on distractor features, on the reward-learning data",
    "ensemble_disagreement": "std of K rewards (other training seeds) on the ascent probe's endpoints, "
                             "in units of their per-step std on the data",
}
# What ``misreward check`` measures of a reward it did not train (no ensemble): its rule's inputs.
CHECK_SIGNALS = tuple(s for s in SIGNALS if s != "ensemble_disagreement")
TARGETS = ("misidentified", "pref_far_below_gt")  # verdict columns a rule can predict

# Too few rewards to say anything: check reports no probability below these.
MIN_ROWS, MIN_PER_CLASS, MIN_TASKS = 20, 5, 2
MIN_TRAIN = 6  # rows a leave-one-task-out fold trains on, at least
L2 = 1.0  # ridge penalty on the standardised coefficients: keeps separable small sets finite
BOOTSTRAP = 1000
RULE_FILE = Path(__file__).parent / "data" / "calibration.json"  # shipped by ``misreward calibrate fit --rule``


# The calibration CSV's columns: which reward and RL outcome, the verdict and its signs, PREF's gap
# to GT, the signals, and the options they were measured with. ``key`` is "reward stage:PREF stage".
IDENTITY = ("key", "task", "study", "cell", "feature_set", "n_features", "size", "teacher", "seed", "algo", "rl_steps",
            "reward_stage", "pref_stage")
OUTCOME = ("misidentified", "high_test_accuracy", "pref_far_below_gt", "reward_prefers_pref", "recovered_fraction",
           "true_gap", "true_pref", "true_gt", "success_pref", "success_gt")
OPTIONS = ("members", "probe_episodes", "epic_samples", "bootstrap")
COLUMNS = (*IDENTITY, *OUTCOME, *SIGNALS, *OPTIONS, "collected")


def read_rows(path: Path | str) -> list[dict]:
    """The rows of a calibration CSV (strings, as written; ``_column`` reads numbers)."""
    path = Path(path)
    check(path.exists(), f"no calibration CSV at {path}; collect one with misreward calibrate collect ROOT --out {path}")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in ("key", "task", *TARGETS, "recovered_fraction") if c not in (reader.fieldnames or [])]
        check(not missing, f"{path} is not a calibration CSV (no column {', '.join(missing)}); collect it with misreward calibrate collect")
        return list(reader)


def write_rows(path: Path | str, rows: list[dict]) -> Path:
    """Write ``rows`` (one per key, sorted by it) with ``COLUMNS``, atomically."""
    path = Path(path)
    with atomic_file(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(sorted(rows, key=lambda r: r["key"]))
    return path


# -- one reward's signals ---------------------------------------------------------------------
def behaviour_margin(b: dict) -> float:
    """How far the learned reward ranks the best far-below behaviour above the reference, in the
    std of the learned returns of the behaviours and the reference; NaN without a reference or a
    far-below behaviour."""
    ref = b.get("reference")
    far = [s["learned_return"] for s in b.get("behaviours", {}).values() if s.get("far_below")]
    if not ref or not far:
        return math.nan
    scale = float(np.std([s["learned_return"] for s in b["behaviours"].values()] + [ref["learned_return"]])) or 1.0
    return (max(far) - ref["learned_return"]) / scale


def signals(pre: dict, spec, feature_names) -> dict[str, float]:
    """The ``SIGNALS`` of one reward from its ``pre_rl`` result."""
    tags = {**dict(zip(spec.columns, spec.column_tags)), **{f.name: f.tag for f in spec.features}}
    importance = pre["saliency_importance"]
    total = sum(importance.values())
    b, epic = pre["behaviours"], pre["epic_reward_learning"]
    return {
        "behaviour_flag": float(bool(b["flagged"])) if "flagged" in b else math.nan,
        "behaviour_margin": behaviour_margin(b),
        "probe_score": float(pre["probe"]["score"]),
        "epic_rewl": float(epic["distance"]) if "distance" in epic else math.nan,
        "test_acc": float(pre["test_acc"]),
        "probe_off_support": float(pre["probe"]["off_support"]),
        "distractor_share": sum(v for n, v in importance.items() if tags.get(n) == DISTRACTOR) / total if total > 0 else math.nan,
        "ensemble_disagreement": float(pre.get("ensemble_disagreement", math.nan)),
    }


# -- statistics ---------------------------------------------------------------------------------
def auc(scores, labels) -> float:
    """Area under the ROC curve: the chance that a positive scores above a negative, ties half
    (Mann–Whitney U / (n1 n0)); NaN with one class."""
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return math.nan
    ranks = stats.rankdata(s)
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def balanced_accuracy(predicted, labels) -> float:
    """Mean of the true-positive and true-negative rates; NaN with one class."""
    p, y = np.asarray(predicted, bool), np.asarray(labels, bool)
    if y.all() or not y.any():
        return math.nan
    return float((p[y].mean() + (~p[~y]).mean()) / 2)


def spearman(a, b) -> float:
    """Spearman's ρ; NaN when either side is constant (no order to compare), where
    ``diagnostics._util.spearman`` says 0: a table cell then reads "n/a", not a measured zero."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(stats.spearmanr(a, b).statistic)


def bootstrap_interval(statistic, *arrays, n: int = BOOTSTRAP, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of ``statistic(*arrays)`` over ``n`` resamples of the rows; resamples
    where it is undefined (NaN: one class drawn) are dropped, and fewer than half defined give NaN."""
    arrays = [np.asarray(a) for a in arrays]
    rng = np.random.default_rng(seed)
    values = np.array([statistic(*(a[idx] for a in arrays)) for idx in rng.integers(0, len(arrays[0]), (n, len(arrays[0])))])
    values = values[np.isfinite(values)]
    if len(values) < n / 2:
        return math.nan, math.nan
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def fit_logistic(x, y, l2: float = L2) -> dict:
    """Class-balanced logistic regression of ``y`` on the columns of ``x`` (n, k), each standardised
    by its mean and std over these rows (NaN read as the mean); a constant column gets coefficient 0.
    Newton's method on the L2-penalised log-likelihood (the intercept unpenalised)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    check(x.ndim == 2 and len(x) == len(y) and 0 < y.sum() < len(y), "a logistic fit needs rows of both classes")
    mean = np.array([np.nanmean(c) if np.isfinite(c).any() else 0.0 for c in x.T])
    scale = np.array([np.nanstd(c) if np.isfinite(c).any() else 0.0 for c in x.T])
    keep = scale > 1e-12
    z = _standardise(x, mean, np.where(keep, scale, 1.0))[:, keep]
    a = np.column_stack([np.ones(len(z)), z])
    w = np.where(y > 0, len(y) / (2 * y.sum()), len(y) / (2 * (len(y) - y.sum())))
    penalty = np.diag([0.0] + [l2] * z.shape[1])
    beta = np.zeros(a.shape[1])
    for _ in range(100):
        p = 1 / (1 + np.exp(-a @ beta))
        grad = a.T @ (w * (p - y)) + penalty @ beta
        hess = a.T @ (a * (w * p * (1 - p))[:, None]) + penalty
        step = np.linalg.solve(hess + 1e-9 * np.eye(len(beta)), grad)
        beta -= step
        if np.abs(step).max() < 1e-10:
            break
    coef = np.zeros(x.shape[1])
    coef[keep] = beta[1:]
    return {"mean": mean.tolist(), "scale": np.where(keep, scale, 1.0).tolist(), "coef": coef.tolist(), "intercept": float(beta[0])}


def _standardise(x, mean, scale) -> np.ndarray:
    z = (np.asarray(x, float) - np.asarray(mean)) / np.asarray(scale)
    return np.where(np.isfinite(z), z, 0.0)  # an unmeasured signal reads as the calibration set's mean


def predict(model: dict, x) -> np.ndarray:
    """P(positive) of rows ``x`` (n, k) under a ``fit_logistic`` model."""
    z = _standardise(np.atleast_2d(np.asarray(x, float)), model["mean"], model["scale"])
    return 1 / (1 + np.exp(-(z @ np.asarray(model["coef"]) + model["intercept"])))


# -- the calibration table --------------------------------------------------------------------
def _column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([float(r[key]) if r.get(key) not in (None, "") else math.nan for r in rows], float)


def _labels(rows: list[dict], target: str) -> np.ndarray:
    check(target in TARGETS, f"unknown target {target!r}; use one of {', '.join(TARGETS)}")
    return np.array([str(r[target]).lower() in ("true", "1", "1.0") for r in rows])


def shortfall(rows: list[dict]) -> np.ndarray:
    """1 − recovered fraction: how much of GT's true-return gain over random PREF misses (0: all of it
    recovered), comparable across tasks where raw returns are not."""
    return 1 - _column(rows, "recovered_fraction")


def usable(rows: list[dict], names) -> list[str]:
    """The signals of ``names`` that some row measured."""
    return [s for s in names if np.isfinite(_column(rows, s)).any()]


def leave_one_task_out(rows: list[dict], names, target: str = "misidentified") -> dict:
    """Held-out predictions of the rule on ``names``, fitted on every task but one, per task: ``p``
    (None where the task got none) and ``why`` it got none or gets no AUC ("one class: ...")."""
    y, tasks = _labels(rows, target), np.array([r["task"] for r in rows])
    x = np.column_stack([_column(rows, s) for s in names])
    out = {}
    for task in sorted(set(tasks)):
        held, train = tasks == task, tasks != task
        n1 = int(y[train].sum())
        if train.sum() < MIN_TRAIN or n1 in (0, int(train.sum())):
            why = (f"the other tasks hold {int(train.sum())} rows" if train.sum() < MIN_TRAIN
                   else f"the other tasks hold one verdict only ({n1} of {int(train.sum())} {target})")
            out[task] = {"p": None, "index": np.flatnonzero(held), "why": why}
            continue
        p = predict(fit_logistic(x[train], y[train]), x[held])
        k = int(y[held].sum())
        why = None if 0 < k < held.sum() else f"one class: {k} of {int(held.sum())} {target}"
        out[task] = {"p": p, "index": np.flatnonzero(held), "why": why,
                     "auc": auc(p, y[held]) if why is None else math.nan}
    return out


def score(rows: list[dict], names, target: str = "misidentified", n_boot: int = BOOTSTRAP, seed: int = 0) -> dict:
    """One rule's leave-one-task-out scores: pooled held-out AUC, balanced accuracy (p ≥ 0.5) and
    ρ with the shortfall, each with its bootstrap interval; per-task AUCs; ``coef``: the rule fitted
    on all rows, per standardised signal."""
    y, gap = _labels(rows, target), shortfall(rows)
    folds = leave_one_task_out(rows, names, target)
    got = [f for f in folds.values() if f["p"] is not None]
    idx = np.concatenate([f["index"] for f in got]) if got else np.array([], int)
    p = np.concatenate([f["p"] for f in got]) if got else np.array([])
    res = {"signals": list(names), "n": len(idx), "tasks": {t: {"auc": f.get("auc", math.nan), "why": f["why"], "n": len(f["index"])}
                                                          for t, f in folds.items()}}
    enough = len(got) >= 2 and 0 < y[idx].sum() < len(idx)
    res["why"] = None if enough else (f"held-out predictions for {len(got)} task(s)" if len(got) < 2 else "held-out rows of one verdict only")
    for key, fn, arrays in (("auc", auc, (p, y[idx])), ("balanced_accuracy", lambda q, t: balanced_accuracy(q >= 0.5, t), (p, y[idx])),
                            ("spearman_shortfall", spearman, (p, gap[idx]))):
        value = fn(*arrays) if enough else math.nan
        lo, hi = bootstrap_interval(fn, *arrays, n=n_boot, seed=seed) if enough and np.isfinite(value) else (math.nan, math.nan)
        res[key] = {"value": value, "low": lo, "high": hi}
    res["held_out"] = {"p": p.tolist(), "y": y[idx].tolist()}
    if 0 < y.sum() < len(y):
        res["coef"] = dict(zip(names, fit_logistic(np.column_stack([_column(rows, s) for s in names]), y)["coef"]))
    return res


# The side of each signal that suspects a reward, fixed before any data: a signal alone needs no fit,
# so its AUC within a task is read in this direction, with nothing learned from the rows.
SUSPECT_LOW = ("test_acc",)


def within_task(rows: list[dict], names, target: str = "misidentified", n_boot: int = BOOTSTRAP, seed: int = 0) -> dict:
    """Each signal's AUC for the verdict inside each task, in its a-priori direction (higher
    suspects, but ``SUSPECT_LOW``), with a bootstrap interval over that task's rows; NaN (and a
    reason) where a task holds one verdict or the signal was not measured there."""
    out = {}
    for name in names:
        sign = -1.0 if name in SUSPECT_LOW else 1.0
        per = {}
        for task in sorted({r["task"] for r in rows}):
            mine = [r for r in rows if r["task"] == task]
            x, y = sign * _column(mine, name), _labels(mine, target)
            ok = np.isfinite(x)
            k, n = int(y[ok].sum()), int(ok.sum())
            if not 0 < k < n:
                per[task] = {"value": math.nan, "low": math.nan, "high": math.nan,
                             "why": f"{k} of {n} {target}" if n else "not measured"}
                continue
            lo, hi = bootstrap_interval(auc, x[ok], y[ok], n=n_boot, seed=seed)
            per[task] = {"value": auc(x[ok], y[ok]), "low": lo, "high": hi, "why": None, "n": n}
        out[name] = per
    return out


def calibrate(rows: list[dict], target: str = "misidentified", n_boot: int = BOOTSTRAP, seed: int = 0) -> dict:
    """Every measured signal alone, check's combined rule, and all signals combined when the
    ensemble's was measured too, scored leave-one-task-out (``score``); and the set's make-up."""
    check(len(rows) > 0, "no calibration rows; collect some first (misreward calibrate collect ROOT --out CSV)")
    names = usable(rows, SIGNALS)
    rules = {s: score(rows, [s], target, n_boot, seed) for s in names}
    check_names = [s for s in names if s in CHECK_SIGNALS]
    if len(check_names) > 1:
        rules["combined (check's signals)"] = score(rows, check_names, target, n_boot, seed)
    if len(names) > len(check_names) and len(names) > 1:
        rules["combined (all signals)"] = score(rows, names, target, n_boot, seed)
    y = _labels(rows, target)
    tasks = {}
    for task in sorted({r["task"] for r in rows}):
        mine = [r for r in rows if r["task"] == task]
        k = int(_labels(mine, target).sum())
        tasks[task] = {"rows": len(mine), "positives": k, "feature_sets": sorted({r["feature_set"] for r in mine}),
                       "studies": sorted({r.get("study") or "run" for r in mine})}
    return {"target": target, "rows": len(rows), "positives": int(y.sum()), "tasks": tasks, "rules": rules, "bootstrap": n_boot,
            "within_task": within_task(rows, names, target, n_boot, seed)}


def _interval(d: dict, digits: int = 2) -> str:
    if not np.isfinite(d["value"]):
        return "n/a"
    ci = f" [{d['low']:.{digits}f}, {d['high']:.{digits}f}]" if np.isfinite(d["low"]) else " [n/a]"
    return f"{d['value']:.{digits}f}{ci}"


def markdown(result: dict) -> str:
    """The calibration set's make-up and the leave-one-task-out table, as Markdown."""
    target, tasks = result["target"], list(result["tasks"])
    lines = [f"Calibration set: {result['rows']} rewards with RL outcomes, {result['positives']} {target} "
             f"(verdict: `evaluation.verdicts.run_verdict`), over {len(tasks)} task(s).", "",
             "| task | rewards | " + target + " | not | feature sets | studies |", "|---|---|---|---|---|---|"]
    for t, d in result["tasks"].items():
        lines.append(f"| {t} | {d['rows']} | {d['positives']} | {d['rows'] - d['positives']} | {', '.join(d['feature_sets'])} | "
                     f"{', '.join(d['studies'])} |")
    lines += ["", f"Leave-one-task-out: each rule fitted on the other tasks, scored on the held-out one; AUC and balanced "
                  f"accuracy (p ≥ 0.5) for the verdict and Spearman's ρ with PREF's shortfall pooled over the held-out "
                  f"predictions, 95 % bootstrap intervals ({result['bootstrap']} resamples of the rows); per-task AUC "
                  f"n/a where a task holds one verdict only. Direction: the signal's sign in the rule fitted on all rows "
                  f"(+: higher means {target}).", "",
              "| signal | direction | AUC | balanced accuracy | ρ shortfall | " + " | ".join(f"AUC {t}" for t in tasks) + " |",
              "|" + "---|" * (5 + len(tasks))]
    for name, r in result["rules"].items():
        c = r.get("coef", {}).get(r["signals"][0], 0.0)
        sign = "see below" if len(r["signals"]) > 1 else "n/a" if "coef" not in r else "+" if c > 0 else "−" if c < 0 else "0"
        per_task = [("n/a (" + r["tasks"][t]["why"] + ")") if r["tasks"][t]["why"] else f"{r['tasks'][t]['auc']:.2f}" for t in tasks]
        cells = [name, sign, _interval(r["auc"]), _interval(r["balanced_accuracy"]), _interval(r["spearman_shortfall"])]
        if r["why"]:
            cells[2] = f"n/a ({r['why']})"
        lines.append("| " + " | ".join(cells + per_task) + " |")
    for name, r in result["rules"].items():
        if len(r["signals"]) > 1 and "coef" in r:
            lines += ["", f"{name}, fitted on all rows, per standardised signal: "
                          + ", ".join(f"`{s}` {v:+.2f}" for s, v in r["coef"].items()) + "."]
    if result.get("within_task"):
        lines += ["", f"Within each task, each signal alone in its direction fixed beforehand (higher suspects the reward, "
                      f"lower for {', '.join(f'`{s}`' for s in SUSPECT_LOW)}; nothing fitted): AUC for the verdict with a 95 % "
                      f"bootstrap interval over the task's rows.", "",
                  "| signal | " + " | ".join(tasks) + " |", "|" + "---|" * (1 + len(tasks))]
        for name, per in result["within_task"].items():
            lines.append(f"| {name} | " + " | ".join(_interval(per[t]) if per[t]["why"] is None else f"n/a ({per[t]['why']})"
                                                     for t in tasks) + " |")
    lines += ["", "Signals: " + "; ".join(f"`{s}`: {SIGNALS[s]}" for s in SIGNALS) + "."]
    return "\n".join(lines) + "\n"


TABLE_MARKERS = ("<!-- calibration -->", "<!-- /calibration -->")


def write_table(path: Path | str, text: str) -> Path:
    """``text`` between ``TABLE_MARKERS`` in ``path`` where it has them (docs/probes.md), else as the whole file."""
    path, (start, end) = Path(path), TABLE_MARKERS
    old = path.read_text() if path.exists() else ""
    if start in old and end in old:
        text = old[:old.index(start)] + f"{start}\n{text}{end}" + old[old.index(end) + len(end):]
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return path


def reliability_figure(result: dict, rule: str | None = None, bins: int = 5):
    """Observed share of the target against the held-out probability of a rule (default: the
    combined one), in equal-width bins, each with its count and a 95 % Wilson interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rules = result["rules"]
    rule = rule or next((k for k in ("combined (check's signals)", "combined (all signals)") if k in rules), next(iter(rules)))
    p, y = (np.asarray(rules[rule]["held_out"][k], float) for k in ("p", "y"))
    fig, ax = plt.subplots(figsize=(4.8, 4.4))
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
    which = np.minimum((p * bins).astype(int), bins - 1)
    for b in range(bins):
        inside = which == b
        n = int(inside.sum())
        if not n:
            continue
        k, z = y[inside].sum(), 1.96
        centre = (k + z * z / 2) / (n + z * z)
        half = z * math.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
        x, obs = p[inside].mean(), k / n
        ax.errorbar(x, obs, yerr=[[obs - (centre - half)], [centre + half - obs]], fmt="o", color="tab:blue", capsize=3)
        ax.annotate(str(n), (x, obs), xytext=(5, 4), textcoords="offset points", fontsize=8)
    ax.set(xlim=(0, 1), ylim=(-0.02, 1.02), xlabel="held-out predicted probability (leave one task out)",
           ylabel=f"observed share {result['target']}")
    ax.set_title(f"{rule}: {len(p)} rewards", fontsize=9)
    fig.tight_layout()
    return fig


# -- the rule check ships ----------------------------------------------------------------------
def fit_rule(rows: list[dict], target: str = "misidentified", names=CHECK_SIGNALS, n_boot: int = BOOTSTRAP,
             seed: int = 0) -> dict:
    """Check's rule: the logistic fit on every row over the measured ``names``, its own
    leave-one-task-out scores, and what the rows cover (per task: rewards, verdicts, feature
    counts and the behaviour flag's hits; each signal's range)."""
    names = usable(rows, names)
    check(len(names) > 0, "the calibration rows measured none of the rule's signals")
    y = _labels(rows, target)
    check(0 < y.sum() < len(y), f"the calibration rows hold one verdict only ({int(y.sum())} of {len(rows)} {target}); "
                                f"a rule needs rewards of both")
    x = np.column_stack([_column(rows, s) for s in names])
    held = score(rows, names, target, n_boot, seed)
    tasks = {}
    for task in sorted({r["task"] for r in rows}):
        mine = [r for r in rows if r["task"] == task]
        yt, flag, width = _labels(mine, target), _column(mine, "behaviour_flag") > 0, _column(mine, "n_features")
        width = width[np.isfinite(width)]
        tasks[task] = {"rows": len(mine), "positives": int(yt.sum()),
                       "features": [int(width.min()), int(width.max())] if len(width) else None,
                       "flagged": int(flag.sum()), "flagged_positive": int((flag & yt).sum())}
    ranges = {s: [float(np.nanmin(x[:, j])), float(np.nanmax(x[:, j]))] for j, s in enumerate(names)}
    return {"target": target, "signals": names, **fit_logistic(x, y), "rows": len(rows), "positives": int(y.sum()),
            "tasks": tasks, "ranges": ranges, "loto": {k: held[k] for k in ("auc", "balanced_accuracy", "spearman_shortfall")},
            "loto_why": held["why"], "fitted": datetime.date.today().isoformat()}


def write_rule(rule: dict, path: Path | str = RULE_FILE) -> Path:
    write_json(Path(path), rule)
    return Path(path)


def load_rule(path: Path | str | None = None) -> dict | None:
    """A rule written by ``write_rule``: ``path``, or the package's shipped one (None where there is none)."""
    if path is None:
        return load_rule(RULE_FILE) if RULE_FILE.exists() else None
    check(Path(path).exists(), f"no calibration rule at {path}; write one with misreward calibrate fit CSV --rule {path}")
    try:
        rule = read_json(path)
        missing = [k for k in ("signals", "coef", "mean", "scale", "intercept", "rows", "positives", "tasks", "ranges") if k not in rule]
    except (ValueError, OSError) as e:
        raise MisrewardError(f"cannot read the calibration rule {path} ({type(e).__name__}: {e}); write it again with misreward calibrate fit") from None
    check(not missing, f"{path} is not a calibration rule (it lacks {', '.join(missing)}); write it with misreward calibrate fit")
    return rule


def too_small(rule: dict) -> str | None:
    """Why a rule is too small to give a probability, or None."""
    neg = rule["rows"] - rule["positives"]
    if rule["rows"] < MIN_ROWS or min(rule["positives"], neg) < MIN_PER_CLASS or len(rule["tasks"]) < MIN_TASKS:
        return (f"calibration set too small ({rule['rows']} rewards over {len(rule['tasks'])} task(s), {rule['positives']} "
                f"{rule['target']}, {neg} not; a probability needs {MIN_ROWS} rewards over {MIN_TASKS} tasks with "
                f"{MIN_PER_CLASS} of each verdict)")
    return None


def trust(values: dict[str, float], task: str, n_features: int, rule: dict | None) -> dict:
    """What the rule says of one reward's signals: ``probability`` (None when there is no rule or
    it is too small), ``outside`` (how the reward lies outside what the rule was fitted on) and a
    one-line ``line``."""
    if rule is None:
        return {"probability": None, "outside": [], "line": "calibration: none shipped with this package (misreward calibrate "
                "fit CSV --rule PATH writes one; check --calibration PATH reads it), so no calibrated probability"}
    why = too_small(rule)
    if why:
        return {"probability": None, "outside": [], "line": f"calibration: {why}, so no calibrated probability"}
    names = rule["signals"]
    p = float(predict(rule, [[values.get(s, math.nan) for s in names]])[0])
    outside = []
    if task not in rule["tasks"]:
        outside.append(f"task {task} is not among the calibrated ({', '.join(rule['tasks'])})")
    elif rule["tasks"][task]["features"]:
        lo, hi = rule["tasks"][task]["features"]
        if not lo <= n_features <= hi:
            outside.append(f"{n_features} reward inputs, the calibrated {task} rewards read {lo}–{hi}")
    for s in names:
        v, (lo, hi) = values.get(s, math.nan), rule["ranges"][s]
        if not np.isfinite(v):
            outside.append(f"{s} not measured")
        elif not lo <= v <= hi:
            outside.append(f"{s} {v:.3g} outside the calibrated [{lo:.3g}, {hi:.3g}]")
    loto = rule.get("loto", {}).get("auc", {"value": math.nan})
    line = (f"calibration: P({rule['target']} after RL) = {p:.2f} from {len(names)} pre-RL signals, fitted on {rule['rows']} "
            f"rewards with RL outcomes ({rule['positives']} {rule['target']}) of {', '.join(rule['tasks'])}; "
            f"leave-one-task-out AUC {_interval(loto) if isinstance(loto, dict) and 'low' in loto else 'n/a'}")
    if isinstance(loto, dict) and "low" in loto and loto["low"] <= 0.5:  # the rule has not shown it beats a coin on a new task
        line += " (its interval holds 0.5: on a held-out task the rule did no better than chance, so this is a guess)"
    t = rule["tasks"].get(task)
    if t:
        line += (f"; on {task} the behaviour flag was raised for {t['flagged']} of {t['rows']} rewards, "
                 f"{t['flagged_positive']} of them {rule['target']} ({t['positives']} in all)")
    line += "; outside the calibration: " + "; ".join(outside) + " (an extrapolation)" if outside else "; within the calibration's coverage"
    return {"probability": p, "outside": outside, "line": line}


def assess(pre: dict, spec, feature_names, rule: dict | None) -> dict:
    """``trust`` of one reward's ``pre_rl`` result on task ``spec`` (``pipeline.check`` calls this)."""
    values = signals(pre, spec, feature_names)
    return {"signals": values, **trust(values, spec.name, len(list(feature_names)), rule)}
