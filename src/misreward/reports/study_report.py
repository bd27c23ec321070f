"""A study's page, read at a glance as a run's: a verdict line per cell group, Table 1 per cell
group, the factor figure with bootstrap intervals, the PREF | GT animations of the most and least
confused cells, EPIC and KL, every cell with a link to its run page, the pre-RL screens beside the
verdicts, then sentences made from the numbers (the budget against the paper's, which cell groups
are misidentified, where PREF does best and worst, the factor's trend, whether EPIC ranks the
rewards differently on the two distributions)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from misreward.artifacts import read_json
from misreward.diagnostics.run import knn_text
from misreward.diagnostics.screen import SCREEN_COLUMNS, SCREEN_NOTE, screen_cells
from misreward.evaluation.table import COLUMNS, verdict
from misreward.evaluation.verdicts import HIGH_TEST_ACCURACY, MIN_PREFERENCE_MARGIN
from misreward.reports import figures
from misreward.reports.primitives import Figure, Link, Media, Table, fmt, join, sig, slug, write_page
from misreward.reports.run_report import DIAGNOSTIC_FIGURES, animation_sentence, clip_view, verdict_line
from misreward.studies import store
from misreward.studies.aggregate import fmt_ci, summarize

METRICS = [k for k, _ in COLUMNS] + ["random_return", "recovered_fraction", "epic_rewl", "epic_rl", "kl", "kl_knn",
                                     "probe_score", "misidentified"]
# The paper's budget (Appendix A): every PREF and GT policy trained for 1M RL steps, 3 seeds, and
# 50 online rounds in the iterative study. A study below it says so above its table.
PAPER_RL_STEPS, PAPER_SEEDS, PAPER_ROUNDS = 1_000_000, 3, 50


def study_summary(df: pd.DataFrame) -> pd.DataFrame:
    """Seed-aggregated rows per (block, group), with the cells' factor values attached."""
    df = df.copy()
    df["misidentified"] = df["misidentified"].astype(float)
    s = summarize(df, ["block", "group"], METRICS)
    factors = df.drop_duplicates("group").set_index("group")
    for name in store.factor_columns(df):
        if name in df:
            s[name] = s["group"].map(factors[name])
    return s


# The numeric factors a "sensitivity" figure draws as a line: (x label, x scale, title).
SENSITIVITY_X = {"distractors_kept": ("distractor columns kept", "linear", "distractor sensitivity"),
                 "kl_penalty": ("λ (KL penalty)", "symlog", "PREF on r̂ − λ·logit_D")}
# The factor pairs a grouped-bars figure draws: (x, hue).
GROUPED = {"noise": ("teacher", "feature_set"), "capacity": ("hidden", "size")}


def _line_block(s: pd.DataFrame) -> pd.Series:
    """Which groups a sensitivity figure draws as its line: the distractors study's sensitivity
    block beside its bars, or the whole of a one-block study (klpenalty)."""
    on_line = s["block"] == "sensitivity"
    return on_line if on_line.any() else pd.Series(True, index=s.index)


INTERVALS = "bars and bands: 95% percentile-bootstrap intervals over seeds"


def study_figure(s: pd.DataFrame, kind: str, study: str, media: Media) -> list[Figure]:
    """The study's figures in the paper's form (``figure`` of its definition), saved to ``media``."""
    def save(fig, name: str, caption: str) -> Figure:
        return Figure(figures.save(fig, media.dir / f"study_{study}_{name}.png"), f"{caption}; {INTERVALS}")

    bars = "True return and success of PREF (red) and GT (blue) per cell group"
    x = next((c for c in SENSITIVITY_X if c in s), None)  # s carries only the study's factor columns
    if kind == "sensitivity" and x:
        on_line = _line_block(s)
        out = []
        if (~on_line).any():
            out.append(save(figures.pref_gt_bars(s[~on_line], list(s[~on_line]["group"]), "with (full) vs without (causal) distractors"),
                            "bars", bars))
        xlabel, xscale, title = SENSITIVITY_X[x]
        return out + [save(figures.sensitivity_line(s[on_line], x, title, xlabel, xscale), "sensitivity",
                           f"PREF's true return and success against {xlabel} (GT dashed)")]
    out = []
    if kind in GROUPED and all(c in s for c in GROUPED[kind]):
        x, hue = GROUPED[kind]
        out.append(save(figures.grouped_bars(s, x, hue, title=study), kind,
                        f"PREF's true return and success per {x}, one bar per {hue} (GT dashed)"))
    return out + [save(figures.pref_gt_bars(s, group_labels(s), study), "bars", bars)]


def group_labels(s: pd.DataFrame) -> list[str]:
    """Each cell group's label on a figure: its group, prefixed by its block where the study has
    several labelled blocks (the mitigations' "1 · full" is a drop, a KL λ or an ORPO λ)."""
    if "block" in s and s["block"].fillna("").astype(str).str.len().gt(0).all() and s["block"].nunique() > 1:
        return [f"{b}: {g}" for b, g in zip(s["block"], s["group"])]
    return list(s["group"])


# -- the sentences ----------------------------------------------------------------------------
def _values(df: pd.DataFrame, column: str) -> str:
    values = list(dict.fromkeys(str(v) for v in df[column])) if column in df else []
    return ", ".join(values) or "n/a"


def budget_note(df: pd.DataFrame) -> str:
    """Where the study's budget is below the paper's (RL steps, seeds, online rounds), in words;
    empty when it is not."""
    short = []
    steps = sorted({int(v) for v in df["rl_steps"]})
    if steps and steps[0] < PAPER_RL_STEPS:
        short.append(f"RL {' / '.join(f'{v:,}' for v in steps)} steps per policy (paper {PAPER_RL_STEPS:,})")
    seeds = df.groupby("group")["seed"].nunique().min()
    if seeds < PAPER_SEEDS:
        short.append(f"{seeds} seed{'s' if seeds != 1 else ''} per cell group (paper {PAPER_SEEDS})")
    rounds = [int(v) for v in pd.to_numeric(df.get("iterations", pd.Series(dtype=float))).fillna(0) if v > 0]
    if rounds and max(rounds) < PAPER_ROUNDS:
        short.append(f"{max(rounds)} online rounds (paper {PAPER_ROUNDS})")
    return "Budget below the paper's: " + "; ".join(short) + "." if short else ""


def budget_sentence(df: pd.DataFrame) -> str:
    algos = "; ".join(f"{t}: {g['algo'].iloc[0].upper()} {int(g['rl_steps'].iloc[0]):,} steps"
                      for t, g in df.groupby("task", sort=False))
    return (f"Task {_values(df, 'task')}, dataset size {_values(df, 'size')}, teacher {_values(df, 'teacher')}, "
            f"reward hidden layers {_values(df, 'hidden')}, RL per PREF and GT policy ({algos}), "
            f"{df['seed'].nunique()} seed{'s' if df['seed'].nunique() != 1 else ''}, "
            f"{int(df['eval_episodes'].iloc[0])} evaluation episodes. " + budget_note(df)).strip()


def _group_numbers(r) -> str:
    return (f"true return {fmt_ci(r, 'true_pref').replace('-', '−')} against GT's "
            f"{fmt(r['true_gt'])}, success {fmt(r['success_pref'])} against {fmt(r['success_gt'])}")


def trend_sentence(s: pd.DataFrame) -> str | None:
    """PREF along a numeric factor (distractor columns kept, λ): its ends and the correlation."""
    x = next((c for c in SENSITIVITY_X if c in s), None)
    if x is None:
        return None
    line = s[_line_block(s)].assign(_x=lambda d: d[x].astype(float)).sort_values("_x")
    if len(line) < 2:
        return None
    lo, hi = line.iloc[0], line.iloc[-1]
    text = (f"Along {SENSITIVITY_X[x][0]} ({lo['_x']:g} → {hi['_x']:g}), PREF's true return goes from "
            f"{fmt(lo['true_pref'])} to {fmt(hi['true_pref'])} and its success from {fmt(lo['success_pref'])} to {fmt(hi['success_pref'])}")
    if len(line) >= 3 and line["true_pref"].std() > 0:
        text += f" (Pearson r of true return with {x}: {np.corrcoef(line['_x'], line['true_pref'])[0, 1]:+.2f} over {len(line)} points)"
    return text + "."


def epic_sentence(s: pd.DataFrame) -> str | None:
    """Which group's reward EPIC puts closest to the true one on each distribution, and whether
    that ranking flips between them (the paper's capacity and noise tables)."""
    e = s.dropna(subset=["epic_rewl", "epic_rl"])
    if len(e) < 2:
        return None
    a, b = e.loc[e["epic_rewl"].idxmin()], e.loc[e["epic_rl"].idxmin()]
    text = (f"EPIC puts {a['group']}'s reward closest to the true one on the reward-learning data "
            f"({fmt(a['epic_rewl'], 3)}; on PREF's rollouts {fmt(a['epic_rl'], 3)})")
    if a["group"] == b["group"]:
        return text + ", and on PREF's rollouts as well: the two distributions rank the rewards alike."
    return (text + f", but {b['group']}'s on PREF's rollouts ({fmt(b['epic_rl'], 3)}; on the reward-learning data "
            f"{fmt(b['epic_rewl'], 3)}): a reward can mimic the truth on its data and not where RL takes it.")


def failing_groups(df: pd.DataFrame) -> list[tuple[str, str]]:
    """The cell groups never misidentified whose PREF still fell far below GT in some seed, each
    with the sign it lacked: test accuracy under the verdict's bar (the reward is visibly poor), or
    the learned reward not ranking PREF clearly above GT (RL fell short of what its reward asks)."""
    out = []
    for group, cells in df.groupby("group", sort=False):
        signs = [verdict(r.to_dict()) for _, r in cells.iterrows()]
        failed = [v for v in signs if v["pref_far_below_gt"]]
        if failed and not any(v["misidentified"] for v in signs):
            why = [text for key, text in (("high_test_accuracy", f"test accuracy below {HIGH_TEST_ACCURACY}"),
                                          ("reward_prefers_pref", f"the learned reward does not rank PREF "
                                                                  f"{100 * MIN_PREFERENCE_MARGIN:.0f}% above GT"))
                   if not all(v[key] for v in failed)]
            out.append((group, " and ".join(why)))
    return out


def study_sentences(df: pd.DataFrame, s: pd.DataFrame) -> list[str]:
    """The page's lead: the budget, the verdicts, the best and worst PREF, the trend, EPIC."""
    bad = s[s["misidentified"] > 0]
    out = [budget_sentence(df),
           f"{len(bad)} of {len(s)} cell group{'s' if len(s) != 1 else ''} misidentified in at least one seed"
           + (f" ({join([f'{g} {m * n:.0f}/{n}' for g, m, n in zip(bad['group'], bad['misidentified'], bad['n_seeds'])])})"
              if len(bad) else "")
           + ": high test accuracy, PREF far below GT under the true reward, and the learned reward ranking PREF above GT."]
    if short := failing_groups(df):
        out.append(f"{len(short)} more cell group{'s' if len(short) != 1 else ''} failed without the verdict, PREF far below GT "
                   f"in at least one seed but a sign missing: {join([f'{g} ({why})' for g, why in short])}.")
    if len(s) > 1:
        worst, best = s.loc[s["true_pref"].idxmin()], s.loc[s["true_pref"].idxmax()]
        out.append(f"PREF does worst with {worst['group']} ({_group_numbers(worst)}) and best with {best['group']} "
                   f"({_group_numbers(best)}).")
    return out + [t for t in (trend_sentence(s), epic_sentence(s)) if t]


# -- the animated cells -----------------------------------------------------------------------
def confusion_order(df: pd.DataFrame) -> pd.DataFrame:
    """The cells from most to least confused: misidentified ones first, then by the share of GT's
    true-return gain PREF loses, then by the success it loses."""
    return df.assign(_m=df["misidentified"].astype(bool), _lost=1 - df["recovered_fraction"].astype(float),
                     _gap=df["success_gt"] - df["success_pref"]).sort_values(
        ["_m", "_lost", "_gap"], ascending=False).drop(columns=["_m", "_lost", "_gap"])


def _percent(v) -> str:
    return "n/a" if np.isnan(v) else f"{100 * v:.0f}%"


def _cell_sentence(r) -> str:
    verdict = "misidentified" if r["misidentified"] else "not misidentified"
    return (f"{r['group']}, seed {int(r['seed'])}: {verdict}; test accuracy {fmt(r['test_acc'], 3)}, PREF keeps "
            f"{_percent(r['recovered_fraction'])} of GT's true-return gain over a random policy (true return "
            f"{fmt(r['true_pref'])} vs {fmt(r['true_gt'])}, success {fmt(r['success_pref'])} vs {fmt(r['success_gt'])}) and the "
            f"learned reward scores PREF {fmt(r['learned_pref'])} against GT's {fmt(r['learned_gt'])}.")


def animations(df: pd.DataFrame, study: str, media: Media, run_pages: dict[str, str]) -> tuple[list[dict], str | None]:
    """The most and least confused cells (one when the study has one): GIF, numbers, diagnostics
    figures, run page; and a sentence of what their animations show."""
    ranked = confusion_order(df)
    picks = [("Most confused", ranked.iloc[0])] + ([("Least confused", ranked.iloc[-1])] if len(ranked) > 1 else [])
    out, clips = [], {}
    for title, r in picks:
        clip = media.rollout(r["task"], json.loads(r["stages"]))
        label = f"{title.lower()} ({r['group']}, seed {int(r['seed'])})"
        clips[label] = clip
        run = run_pages.get(f"{study}/{r['cell']}")
        diag_dir = Path(r["run_dir"]) / "diagnostics"
        figs = []
        if (diag_dir / "diagnostics.json").exists():
            files = read_json(diag_dir / "diagnostics.json")["rows"][0]["figures"]
            figs = [Figure(copied, caption) for key, caption in DIAGNOSTIC_FIGURES if key in files and key != "saliency_gt"
                    if (copied := media.copy(diag_dir / files[key], f"{slug(study)}_{slug(r['cell'])}_{files[key]}"))]
        out.append({"title": f"{title}: {r['group']}, seed {int(r['seed'])}", "sentence": _cell_sentence(r), "link": run,
                    "clip": clip_view(f"{r['group']}, seed {int(r['seed'])}", clip), "figures": figs})
    tasks = set(df["task"])  # what to look for only where every cell is of one task
    return out, animation_sentence(tasks.pop() if len(tasks) == 1 else "", clips)


# -- the tables -------------------------------------------------------------------------------
def _classes(frame: pd.DataFrame) -> list[str]:
    return ["bad" if m > 0 else "" for m in frame["misidentified"]]


def sig_ci(r, metric: str) -> str:
    """``mean [low, high]`` to ``sig``'s digits (just the mean for an interval of zero width, e.g. one seed)."""
    m, lo, hi = r[metric], r[metric + "_low"], r[metric + "_high"]
    return sig(m) if np.isnan(m) or np.isclose(lo, hi, rtol=0, atol=1e-9) else f"{sig(m)} [{sig(lo, m)}, {sig(hi, m)}]"


def group_verdicts(s: pd.DataFrame) -> list[tuple[str, bool]]:
    """A verdict line per cell group (``run_report.verdict_line``): misidentified in any seed, the
    signs and numbers of its means."""
    out = []
    for _, r in s.iterrows():
        means = {k: r[k] for k in [c for c, _ in COLUMNS] + ["random_return"] if k in r}
        seeds = round(r["misidentified"] * r["n_seeds"])
        agg = {**means, **verdict(means), "n_seeds": int(r["n_seeds"]), "misidentified_seeds": int(seeds)}
        out.append((verdict_line(r["group"], agg, seeds > 0), seeds > 0))
    return out


def group_table(s: pd.DataFrame, note: str) -> Table:
    return Table(["group", "seeds"] + [t for _, t in COLUMNS] + ["recovered", "misidentified"],
                 [[r["group"], r["n_seeds"], *(sig_ci(r, k) for k, _ in COLUMNS), sig_ci(r, "recovered_fraction"),
                   f"{r['misidentified'] * r['n_seeds']:.0f}/{r['n_seeds']}"] for _, r in s.iterrows()],
                 classes=_classes(s), caption=note)


def epic_table(s: pd.DataFrame) -> Table:
    return Table(["group", "EPIC RewL", "EPIC RL", "sym. KL", "kNN KL", "probe"],
                 [[r["group"], fmt_ci(r, "epic_rewl", 3), fmt_ci(r, "epic_rl", 3), fmt_ci(r, "kl"), fmt_ci(r, "kl_knn"),
                   fmt_ci(r, "probe_score")]
                  for _, r in s.iterrows()])


def cell_table(df: pd.DataFrame, study: str, run_pages: dict[str, str]) -> Table:
    def run(r):
        page = run_pages.get(f"{study}/{r['cell']}")
        return Link("run page", page) if page else ""

    return Table(["group", "seed", "test acc", "learned PREF / GT", "true PREF / GT", "success PREF / GT", "recovered",
                  "EPIC RewL → RL", "sym. KL (acc)", "kNN KL", "flagged before RL", "verdict", "run"],
                 [[r["group"], int(r["seed"]), fmt(r["test_acc"], 3), f"{fmt(r['learned_pref'])} / {fmt(r['learned_gt'])}",
                   f"{fmt(r['true_pref'])} / {fmt(r['true_gt'])}", f"{fmt(r['success_pref'])} / {fmt(r['success_gt'])}",
                   _percent(r["recovered_fraction"]), f"{fmt(r['epic_rewl'], 3)} → {fmt(r['epic_rl'], 3)}",
                   f"{fmt(r['kl'])} ({fmt(r['kl_accuracy'], 3)})", knn_text({"symmetric": r["kl_knn"], "std": r["kl_knn_std"]}),
                   _flag_text(r.get("behaviour_flag")), "misidentified" if r["misidentified"] else "not misidentified", run(r)] for _, r in df.iterrows()],
                 classes=_classes(df))


def _flag_text(flag) -> str:
    """The behaviour probe's pre-RL flag of a cell ("" where it did not run, or before the store kept it)."""
    return "" if flag is None or pd.isna(flag) else "flagged" if flag else "no flag"


def _after_rl(r) -> tuple[bool, str]:
    """Whether RL on the cell's reward failed (PREF far below GT: the verdict's second sign, what a
    screen warns of), and the cell's outcome in words."""
    v = verdict(r.to_dict())
    return v["pref_far_below_gt"], ("misidentified" if v["misidentified"] else
                                    "PREF far below GT, not misidentified" if v["pref_far_below_gt"] else "not misidentified")


def screen_section(screens: list[dict], df: pd.DataFrame) -> tuple[Table, str]:
    """The cells' pre-RL screens (``misreward study --screen``) beside what RL later showed, and a
    sentence scoring the behaviour probe's flags against the cells whose PREF failed."""
    after = {(r["cell"], int(r["seed"])): _after_rl(r) for _, r in df.iterrows()}
    flagged = [bool(sc["behaviours"]["flagged"]) for sc in screens]
    outcome = [after.get((sc["cell"], int(sc["seed"]))) for sc in screens]
    rows = [screen_cells(sc) + ["no RL yet" if o is None else o[1]] for sc, o in zip(screens, outcome)]
    text = f"Before any RL the screen flagged {sum(flagged)} of {len(screens)} rewards."
    if ran := [(f, o[0]) for f, o in zip(flagged, outcome) if o is not None]:
        bad, good = [f for f, failed in ran if failed], [f for f, failed in ran if not failed]
        were = lambda n: "was" if n == 1 else "were"  # noqa: E731
        text += (f" Of the {len(ran)} with RL since, PREF fell far below GT on {len(bad)}, {sum(bad)} of them flagged; "
                 f"{sum(good)} of the {len(good)} others {were(sum(good))} flagged.")
    return Table(SCREEN_COLUMNS + ["after RL"], rows, classes=["bad" if f else "" for f in flagged], caption=SCREEN_NOTE), text


# -- the page ---------------------------------------------------------------------------------
def study_rows(out: Path, study: str) -> tuple[pd.DataFrame, int, dict]:
    """The study's current cells (``store.study_results``: budgets are never mixed) in the study's
    own order (blocks, then factor values; ties in the sentences go to the first), how many other
    rows were left out, and its manifest."""
    df, ignored = store.study_results(out, study)
    manifest = store.read_manifest(out, study)
    order = {c["key"]: i for i, c in enumerate(manifest.get("cells", []))}
    if len(df):
        df = df.assign(_order=df["cell"].map(order).fillna(len(order))).sort_values(["_order", "seed"]).drop(columns="_order")
    return df.reset_index(drop=True), ignored, manifest


def render_study(out: Path, study: str, report_dir: Path, media: Media, run_pages: dict[str, str]) -> Path:
    df, ignored, manifest = study_rows(out, study)
    fails = store.failures(out, study)
    context = {"description": manifest.get("description", ""), "finished": len(df), "total": len(manifest.get("cells", [])) or len(df),
               "failed": sum(not f["stale"] for f in fails), "ignored": ignored, "groups": None, "screen": None,
               "failures": fails and Table(["cell", "error"], [[f["cell"] + (" (stale: not a current cell)" if f["stale"] else ""),
                                                                f["error"]] for f in fails])}
    if screens := store.read_screens(out, study):
        order = {c["key"]: i for i, c in enumerate(manifest.get("cells", []))}  # the study's own order, as its tables
        screens.sort(key=lambda sc: (order.get(sc["cell"], len(order)), sc["seed"]))
        context["screen"], context["screen_sentence"] = screen_section(screens, df)
    if len(df):
        s = study_summary(df)
        shown, sentence = animations(df, study, media, run_pages)
        figs = study_figure(s, manifest.get("figure", "bars"), study, media)
        if "history" in df and (df["history"].fillna("[]") != "[]").any():  # the online loop, round by round
            figs.append(Figure(figures.save(figures.rounds_figure(df, study), media.dir / f"study_{slug(study)}_rounds.png"),
                               "online rounds: mean over seeds per feature set"))
        context.update(lead=study_sentences(df, s) + ([sentence] if sentence else []), figures=figs, verdicts=group_verdicts(s),
                       groups=group_table(s, budget_note(df)), epic=epic_table(s), animations=shown,
                       cells=cell_table(df, study, run_pages))
    return write_page(report_dir / f"study_{slug(study)}.html", "study.html.j2", f"Study {study}", **context)
