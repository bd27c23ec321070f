"""``misreward report DIR``: static HTML pages (no server, no network, no scripts) for every study
and every run under a results root, figures as PNG and rollouts as GIF next to them.

Layout of ``DIR/report/``: ``index.html``, ``study_<name>.html`` per study, ``run_<name>.html`` per
run (``DIR/runs/**/results.json``), and ``media/`` with every PNG and GIF (relative links)."""

from __future__ import annotations

import html
import json
import logging
import re
import shutil
from pathlib import Path

import pandas as pd

from misreward.artifacts import read_json
from misreward.errors import check
from misreward.evaluation.table import COLUMNS
from misreward.reports import figures
from misreward.reports.rounds import rounds_figure
from misreward.reports.rollouts import try_gif
from misreward.studies import store
from misreward.studies.aggregate import fmt_ci, summarize

log = logging.getLogger("misreward")
STYLE = """body{font-family:sans-serif;margin:1.5em;max-width:1400px}table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #bbb;padding:3px 7px;text-align:right;font-size:13px}th{background:#eee}td.l,th.l{text-align:left}
img{max-width:100%}.gifs img{margin:4px}.bad{color:#b00}.ok{color:#070}figure{display:inline-block;margin:6px}
figcaption{font-size:12px;color:#444}.lead p{font-size:15px;max-width:62em;line-height:1.4}"""


def esc(x) -> str:
    return html.escape(str(x))


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_")[:120] or "x"


def page(title: str, body: str, index: bool = True) -> str:
    link = '<p><a href="index.html">all studies and runs</a></p>' if index else ""
    return (f'<!doctype html><html><head><meta charset="utf-8"><title>{esc(title)}</title><style>{STYLE}</style>'
            f'</head><body>{link}<h1>{esc(title)}</h1>{body}</body></html>\n')


def table(header: list[str], rows: list[list], left: int = 1) -> str:
    th = "".join(f'<th class="{"l" if i < left else ""}">{esc(h)}</th>' for i, h in enumerate(header))
    trs = "".join("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{c}</td>' for i, c in enumerate(r)) + "</tr>"
                  for r in rows)
    return f"<table><tr>{th}</tr>{trs}</table>"


def img(src: str, caption: str = "") -> str:
    return f'<figure><img src="media/{esc(src)}" alt="{esc(caption or src)}"><figcaption>{esc(caption)}</figcaption></figure>'


class Media:
    def __init__(self, report_dir: Path, gifs: bool = True):
        self.dir = Path(report_dir) / "media"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.gifs = gifs

    def copy(self, src: Path, name: str) -> str | None:
        if not Path(src).exists():
            return None
        shutil.copyfile(src, self.dir / name)
        return name

    def rollout(self, task: str, stages: dict, seed: int = 0) -> dict | None:
        """The PREF | GT rollout GIF of a row (cached by its stage directories): its file ``name``
        and per-episode figures (``rollouts.try_gif``)."""
        if not self.gifs:
            return None
        name = f"rollout_{Path(stages['pref']).name}_{Path(stages['gt']).name}.gif"
        out = try_gif(task, stages, self.dir / name, seed)
        return out and {**out, "name": name}

    def gif(self, task: str, stages: dict, seed: int = 0) -> str | None:
        clip = self.rollout(task, stages, seed)
        return clip and clip["name"]


# -- a run -------------------------------------------------------------------------------------
def render_run(run_dir: Path, report_dir: Path, media: Media, name: str, diagnose: bool = False) -> Path:
    from misreward.reports.run_report import load_diagnostics, run_body  # it builds on this module

    results = read_json(run_dir / "results.json")
    body, _, _ = run_body(results, media, slug(name), load_diagnostics(run_dir, results, diagnose=diagnose))
    path = report_dir / f"run_{slug(name)}.html"
    path.write_text(page(f"Run {name}", body))
    return path


# -- a study -------------------------------------------------------------------------------------
METRICS = [k for k, _ in COLUMNS] + ["epic_rewl", "epic_rl", "kl", "probe_score", "misidentified"]


def study_summary(df: pd.DataFrame) -> pd.DataFrame:
    """Seed-aggregated rows per (block, group), with the cells' factor values attached."""
    df = df.copy()
    df["misidentified"] = df["misidentified"].astype(float)
    s = summarize(df, ["block", "group"], METRICS)
    factors = df.drop_duplicates("group").set_index("group")
    for name in store.factor_columns(df):
        col = df[name] if name in df else None
        if col is not None:
            s[name] = s["group"].map(factors[name])
    return s


# The numeric factors a "sensitivity" figure draws as a line: (x label, x scale, title).
SENSITIVITY_X = {"distractors_kept": ("distractor columns kept", "linear", "distractor sensitivity"),
                 "kl_penalty": ("λ (KL penalty)", "symlog", "PREF on r̂ − λ·logit_D")}


def study_figure(s: pd.DataFrame, kind: str, study: str, media: Media) -> list[str]:
    out = []
    x = next((c for c in SENSITIVITY_X if c in s), None)  # s carries only the study's factor columns
    if kind == "sensitivity" and x:
        on_line = s["block"] == "sensitivity"  # the distractors study: its sensitivity block, beside bars
        if not on_line.any():  # a study of one block (klpenalty) is all line
            on_line[:] = True
        bars, line = s[~on_line], s[on_line]
        if len(bars):
            out.append(figures.save(figures.pref_gt_bars(bars, list(bars["group"]), "with (full) vs without (causal) distractors"),
                                    media.dir / f"study_{study}_bars.png"))
        if len(line):
            xlabel, xscale, title = SENSITIVITY_X[x]
            out.append(figures.save(figures.sensitivity_line(line, x, title, xlabel, xscale),
                                    media.dir / f"study_{study}_sensitivity.png"))
        return out
    pairs = {"noise": ("teacher", "feature_set"), "capacity": ("hidden", "size")}
    if kind in pairs and all(c in s for c in pairs[kind]):
        x, hue = pairs[kind]
        out.append(figures.save(figures.grouped_bars(s, x, hue, title=study), media.dir / f"study_{study}_{kind}.png"))
    out.append(figures.save(figures.pref_gt_bars(s, list(s["group"]), study), media.dir / f"study_{study}_bars.png"))
    return out


def render_study(out: Path, study: str, report_dir: Path, media: Media, run_pages: dict[str, str]) -> Path:
    df, ignored = store.study_results(out, study)  # only the current definition's cells: budgets are never mixed
    manifest = store.read_manifest(out, study)
    order = {c["key"]: i for i, c in enumerate(manifest.get("cells", []))}
    if len(df):  # the study's own cell order (blocks, then factor values), not file-name order
        df = df.assign(_order=df["cell"].map(order).fillna(len(order))).sort_values(["_order", "seed"]).drop(columns="_order")
    body = [f"<p>{esc(manifest.get('description', ''))}</p>"]
    total = len(manifest.get("cells", [])) or len(df)
    fails = store.failures(out, study)
    current = sum(not f["stale"] for f in fails)
    body.append(f"<p>{len(df)} of {total} cells finished" + (f', <span class="bad">{current} failed</span>' if current else "") +
                (f"; {ignored} rows of other cells (an earlier definition or budget) ignored" if ignored else "") +
                ". Values: mean over seeds [95% percentile-bootstrap interval].</p>")
    if fails:
        body.append(table(["cell", "error"], [[esc(f["cell"]) + (" (stale: not a current cell)" if f["stale"] else ""),
                                               esc(f["error"])] for f in fails]))
    if len(df) == 0:
        path = report_dir / f"study_{slug(study)}.html"
        path.write_text(page(f"Study {study}", "\n".join(body)))
        return path
    s = study_summary(df)
    heads = ["group", "seeds"] + [t for _, t in COLUMNS] + ["misidentified"]
    rows = [[esc(r["group"]), r["n_seeds"]] + [fmt_ci(r, k) for k, _ in COLUMNS] +
            [f"{r['misidentified'] * r['n_seeds']:.0f}/{r['n_seeds']}"] for _, r in s.iterrows()]
    body += ["<h2>Table 1 per cell group</h2>", table(heads, rows)]
    body += ["<h2>Figure</h2>"] + [img(f, study) for f in study_figure(s, manifest.get("figure", "bars"), study, media)]
    if "history" in df and (df["history"].fillna("[]") != "[]").any():  # the online loop, round by round
        body.append(img(figures.save(rounds_figure(df, study), media.dir / f"study_{slug(study)}_rounds.png"),
                        "online rounds: mean over seeds per feature set"))
    body += ["<h2>EPIC and KL</h2><p>EPIC to the true reward on the reward-learning distribution (RewL) and on PREF "
             "rollouts (RL); symmetric KL between the two state-action distributions; pre-RL probe score.</p>",
             table(["group", "EPIC RewL", "EPIC RL", "sym. KL", "probe"],
                   [[esc(r["group"]), fmt_ci(r, "epic_rewl", 3), fmt_ci(r, "epic_rl", 3), fmt_ci(r, "kl"), fmt_ci(r, "probe_score")]
                    for _, r in s.iterrows()])]
    body.append("<h2>Per group (first seed): rollouts and diagnostics</h2>")
    for group, g in df.groupby("group", sort=False):
        first = g.sort_values("seed").iloc[0]
        run_name = f"{study}/{first['cell']}"
        link = run_pages.get(run_name)
        body.append(f"<h3>{esc(group)}</h3>" + (f'<p><a href="{esc(link)}">run page</a></p>' if link else ""))
        stages = json.loads(first["stages"])
        gif = media.gif(first["task"], stages, int(first["seed"]))
        parts = [img(gif, "PREF (left) vs GT (right)")] if gif else []
        diag_dir = Path(first["run_dir"]) / "diagnostics"
        if (diag_dir / "diagnostics.json").exists():
            figs = read_json(diag_dir / "diagnostics.json")["rows"][0]["figures"]
            for key in ("saliency_pref", "spread", "scatter"):
                copied = media.copy(diag_dir / figs[key], f"{slug(run_name)}_{figs[key]}")
                if copied:
                    parts.append(img(copied, key.replace("_", " ")))
        body.append('<div class="gifs">' + "".join(parts) + "</div>")
    path = report_dir / f"study_{slug(study)}.html"
    path.write_text(page(f"Study {study}", "\n".join(body)))
    return path


# -- everything under a root ---------------------------------------------------------------------
def render(root, report_dir=None, gifs: bool = True, diagnose: bool = False) -> Path:
    """Pages for every study (``root/results``) and run (``root/runs/**/results.json``) under
    ``root``; ``root`` may also be one run directory. Returns ``index.html``."""
    root = Path(root)
    check(root.exists(), f"{root} does not exist; pass a results root (misreward_runs) or a run directory")
    if (root / "results.json").exists() and not (root / "results").is_dir():
        run_dirs, names = [root], {root: root.name}
    else:
        run_dirs = sorted(p.parent for p in (root / "runs").rglob("results.json")) if (root / "runs").exists() else []
        names = {d: d.relative_to(root / "runs").as_posix() for d in run_dirs}
    study_names = store.studies(root) if (root / "results").is_dir() else []
    check(run_dirs or study_names, f"nothing to report under {root}: no runs/**/results.json and no results/<study>/")
    report_dir = Path(report_dir) if report_dir else root / "report"
    report_dir.mkdir(parents=True, exist_ok=True)
    media = Media(report_dir, gifs)
    run_pages = {}
    for d in run_dirs:
        try:
            run_pages[names[d]] = render_run(d, report_dir, media, names[d], diagnose).name
        except (KeyError, ValueError, TypeError) as e:
            log.warning("skipping run %s: cannot read its results.json (%s: %s)", d, type(e).__name__, e)
    study_pages = {s: render_study(root, s, report_dir, media, run_pages).name for s in study_names}
    body = ["<h2>Studies</h2><ul>"] + [f'<li><a href="{esc(p)}">{esc(s)}</a></li>' for s, p in study_pages.items()]
    body += ["</ul><h2>Runs</h2><ul>"] + [f'<li><a href="{esc(p)}">{esc(n)}</a></li>' for n, p in run_pages.items()] + ["</ul>"]
    index = report_dir / "index.html"
    index.write_text(page(f"misreward report: {root.resolve().name}", "\n".join(body)))
    return index
