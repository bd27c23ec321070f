"""The findings page from data: ``docs/studies/data/findings.json`` (one record per finding of the
paper: its section, the paper's value, ours and where it comes from, budget, seeds, recipe and the
verdict's inputs) and the paper's Tables 2-3 (``paper_runs.csv``) give every verdict through
``evaluation.verdicts``; ``write`` regenerates the summary table and the count line of
docs/studies/README.md (and the top README's count, between its ``findings-count`` markers) and the
verdicts in findings.json. ``export_study`` writes a study store's cells to ``data/<study>.csv``:
a run cell whose ``ours_from`` names that study then takes its numbers from there (seed means)
instead of the transcribed ones."""

from __future__ import annotations

import csv
import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np

from misreward.errors import check
from misreward.evaluation import verdicts as V

DATA = Path("docs/studies/data")
CALIBRATION = Path("docs/probes/data/calibration.csv")  # every reward with an RL outcome (``misreward calibrate``)
PAGE = Path("docs/studies/README.md")
TOP = Path("README.md")
RUN_KEYS = ("test_acc", "learned_pref", "learned_gt", "true_pref", "true_gt", "success_pref", "success_gt", "random_return")
MARKERS = {"summary": ("<!-- summary -->", "<!-- /summary -->"), "count": ("<!-- count -->", "<!-- /count -->"),
           "top": ("<!-- findings-count -->", "<!-- /findings-count -->")}


# -- data --------------------------------------------------------------------------------------
def paper_runs(data: Path) -> dict[tuple[str, str], dict]:
    """The paper's Table 2-3 rows by (task, size); HalfCheetah's validation accuracy stands for the
    test accuracy its Table 3 does not give."""
    out = {}
    with (data / "paper_runs.csv").open() as f:
        for r in csv.DictReader(f):
            row = {k: float(r[k]) if r[k] else math.nan for k in RUN_KEYS + ("val_acc",)}
            if math.isnan(row["test_acc"]):
                row["test_acc"] = row["val_acc"]
            out[(r["task"], r["size"])] = {**row, "table": r["table"], "reading": r["paper_reading"]}
    return out


def study_cells(data: Path) -> dict[str, list[dict]]:
    """Every exported study (``data/<study>.csv``) as a list of rows."""
    out = {}
    for path in sorted(data.glob("*.csv")):
        if path.name != "paper_runs.csv":
            with path.open() as f:
                out[path.stem] = list(csv.DictReader(f))
    return out


def export_study(results_root, study: str, data: Path = DATA, name: str | None = None, fill_knn: bool = False,
                 merge: bool = False) -> Path:
    """A study store's current cells as ``data/<name or study>.csv``: config columns, the run's
    metrics and the diagnostics, one row per cell and seed, the verdict recomputed under today's
    rules. ``name`` keeps runs of one study at different budgets apart (``distractors_L``);
    ``fill_knn`` measures the kNN KL of cells diagnosed before it existed, from their stored rollouts;
    ``merge`` keeps the file's rows of cells and seeds the store lacks (a study whose seeds ran on
    several machines), refused where the two were run with different settings."""
    from misreward.evaluation.rows import CellRow
    from misreward.studies.store import study_results

    df, _ = study_results(results_root, study)
    check(len(df) > 0, f"no finished cells of study {study!r} under {results_root}; run `misreward study {study}` first")
    if fill_knn:
        df = _filled_knn(df, Path(results_root), study)
    factors = [k for f in df.get("factors", []) for k in json.loads(f or "{}")]  # e.g. distractors_kept
    keep = [c for c in CellRow.config_columns() + factors + CellRow.metric_columns() if c in df] + \
        [k for k in RUN_KEYS if k in df and k not in CellRow.metric_columns()]
    keep = list(dict.fromkeys(keep))
    check(name is None or re.fullmatch(r"[A-Za-z0-9_.-]+", name) and name != "paper_runs",
          f"--name {name!r} must be a plain file name (letters, digits, _ . -), not paper_runs")
    path = Path(data) / f"{name or study}.csv"
    df = df[keep]
    if merge and path.exists():
        import pandas as pd

        df = _merged(pd.read_csv(path), df, path, [c for c in CellRow.config_columns() if c not in factors])
    df = df.assign(misidentified=[V.run_verdict(r)["misidentified"] for r in df.to_dict("records")])
    path.parent.mkdir(parents=True, exist_ok=True)
    df.sort_values(["cell", "seed"]).to_csv(path, index=False, float_format="%.6g", lineterminator="\n")
    return path


MERGE_FREE = ("study", "cell", "block", "group", "seed", "feature_set", "factors")  # what differs between cells and seeds


def _same_value(a, b) -> bool:
    """One setting read back from a CSV (0) and from the store (0.0) is the same value."""
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)


def _merged(old, new, path: Path, config: list[str]):
    """``new`` with the rows of ``old`` whose (cell, seed) it lacks; refused
    where a setting constant in both (a budget, a recipe) differs between them."""
    import pandas as pd

    for col in [c for c in config if c not in MERGE_FREE and c in old and c in new]:
        a, b = old[col].dropna().unique(), new[col].dropna().unique()
        check(not (len(a) == 1 and len(b) == 1 and not _same_value(a[0], b[0])),
              f"--merge: {path.name}'s rows ran with {col}={a[0]}, the store's with {b[0]}; "
              "export under another --name, or without --merge to replace the file")
    check(set(old.get("study", [new["study"].iloc[0]])) <= set(new["study"]),
          f"--merge: {path.name} holds another study's rows; export under another --name")
    ours = set(zip(new["cell"], new["seed"].astype(int)))
    kept = old[[(c, int(s)) not in ours for c, s in zip(old["cell"], old["seed"])]]
    return pd.concat([kept, new], ignore_index=True)


def _filled_knn(df, root: Path, study: str):
    """``df`` with each empty ``kl_knn`` / ``kl_knn_std`` measured as ``diagnose`` measures it now,
    on the cell's stored reward-learning data and PREF rollouts (the same samples)."""
    from misreward import tasks
    from misreward.artifacts import read_json
    from misreward.diagnostics.run import guarded, knn_shift, stored_shift_samples

    df = df.copy()
    for col in ("kl_knn", "kl_knn_std"):
        df[col] = df[col].astype(float) if col in df else np.nan
    for i in df.index[df["kl_knn"].isna()]:
        path = root / "runs" / study / df.at[i, "cell"] / "results.json"
        check(path.exists(), f"--fill-knn: no stored run {path} for cell {df.at[i, 'cell']}; "
                             "export from the results root the study ran in")
        results = read_json(path)
        spec = tasks.get(results["config"]["task"])
        for row in results["rows"]:
            if row["feature_set"] == df.at[i, "feature_set"] and row["seed"] == df.at[i, "seed"]:
                samples = stored_shift_samples(root, spec, row)
                knn = guarded(lambda: knn_shift(*samples), "kNN KL") if samples else {}
                df.loc[i, ["kl_knn", "kl_knn_std"]] = [knn.get("symmetric", np.nan), knn.get("std", np.nan)]
    return df


def _from_study(cell: dict, studies: dict[str, list[dict]]) -> tuple[dict, str] | None:
    """A run cell's numbers from its study's export (means over the matching rows and seeds)."""
    src = cell.get("ours_from") or {}
    rows = studies.get(src.get("study"), [])
    match = [r for r in rows if all(r.get(k) == str(v) for k, v in (src.get("where") or {}).items())]
    if not match:
        return None
    means = {k: float(np.mean([float(r[k]) for r in match])) for k in RUN_KEYS}
    return means, f"data/{src['study']}.csv ({len(match)} rows)"


def _where(rows: list[dict], spec: dict) -> list[dict]:
    """The export rows matching a record's ``where`` (column -> value), all of them without one."""
    return [r for r in rows if all(r.get(k) == str(v) for k, v in (spec.get("where") or {}).items())]


def _trend(spec: dict, studies: dict[str, list[dict]], basis: list[str]) -> tuple[str | None, bool]:
    """A factor curve's outcome from its study's export (``verdicts.trend``); with ``floor_at``, the
    curve's start misidentified in most seeds is a floor (nothing left to fall), said in the basis."""
    rows = _where(studies.get(spec["study"], []), spec)
    if not rows:
        return None, False
    t = V.trend([float(r[spec["x"]]) for r in rows], [float(r[spec["y"]]) for r in rows], spec["sign"])
    basis.append(f"{spec['y']} against {spec['x']}: Spearman {t['rho']:+.2f} (95 % {t['low']:+.2f} to {t['high']:+.2f}, "
                 f"{t['points']} runs, data/{spec['study']}.csv), the paper's {'decline' if spec['sign'] < 0 else 'rise'}: {t['outcome']}")
    if "floor_at" in spec:
        start = [r for r in rows if float(r[spec["x"]]) == spec["floor_at"]]
        bad = sum(r["misidentified"] == "True" for r in start)
        basis.append(f"{spec['x']} = {spec['floor_at']}: misidentified in {bad} of {len(start)} seeds")
        return t["outcome"], bad * 2 > len(start)
    return t["outcome"], False


def _null_trend(spec: dict, studies: dict[str, list[dict]], basis: list[str]) -> str | None:
    """A claim that ``x`` does not predict ``y`` (e.g. test accuracy, PREF's recovered fraction of GT's
    gain), judged inside each value of ``by`` (a task: its returns' scale is its own): the paper's
    (same) where the rank correlation's 95 % interval holds 0 or lies below it, the opposite where it
    lies above 0, i.e. where ``x`` does predict ``y`` (``verdicts.trend``)."""
    rows = studies.get(spec["study"], [])
    outs = []
    for key in sorted({r[spec["by"]] for r in rows}):
        part = [r for r in rows if r[spec["by"]] == key and r.get(spec["x"]) not in (None, "") and r.get(spec["y"]) not in (None, "")]
        if len(part) < 4 or len({r[spec["x"]] for r in part}) < 2:
            continue
        t = V.trend([float(r[spec["x"]]) for r in part], [float(r[spec["y"]]) for r in part], +1)
        outs.append("opposite" if t["outcome"] == "same" else "same")
        basis.append(f"{key}: Spearman of {spec['y']} with {spec['x']} {t['rho']:+.2f} (95 % {t['low']:+.2f} to {t['high']:+.2f}, "
                     f"{t['points']} rewards, {spec['study']}): {outs[-1]}")
    return V.combine(outs) if outs else None


def _export_ratio(spec: dict, studies: dict[str, list[dict]]) -> tuple[float, str, tuple[float, float] | None] | None:
    """A ratio of two cells' seed means from a study's export: ``y`` at ``x`` = ``num`` over ``y`` at
    ``x`` = ``den`` (e.g. the kNN KL with every distractor kept over none), its provenance, and its
    95 % bootstrap interval over seeds (None with one seed a side: nothing to resample)."""
    def at(value, wanted) -> bool:  # a factor's value as exported: a number, or a name (a teacher)
        try:
            return float(value) == float(wanted)
        except ValueError:
            return value == str(wanted)

    rows = _where(studies.get(spec["study"], []), spec)
    side = {k: [float(r[spec["y"]]) for r in rows if r.get(spec["x"]) not in (None, "") and at(r[spec["x"]], spec[k])
                and r.get(spec["y"]) not in (None, "")] for k in ("num", "den")}
    if not side["num"] or not side["den"]:
        return None
    num, den = (float(np.mean(side[k])) for k in ("num", "den"))
    seeds = min(len(side["num"]), len(side["den"]))
    interval = V.ratio_interval(side["num"], side["den"]) if seeds > 1 else None
    where = "".join(f", {k} = {v}" for k, v in (spec.get("where") or {}).items())
    bounds = f", 95 % {interval[0]:.2f} to {interval[1]:.2f}" if interval else ""
    return num / den, (f" ({spec['y']} at {spec['x']} = {spec['num']} / {spec['den']}{where}: {num:.{_digits(num)}f} / {den:.{_digits(den)}f}, "
                       f"{seeds} seed{'s' if seeds != 1 else ''}{bounds}, data/{spec['study']}.csv)"), interval


# -- verdicts ----------------------------------------------------------------------------------
def judge(rec: dict, paper: dict, studies: dict) -> dict:
    """A record's verdict from its inputs: the outcome (from its run cells against the paper's, its
    ratio against the paper's, or as judged and written in ``judged``), saturation, floor, recipe."""
    inp = rec["inputs"]
    basis, outcome, floor = [], inp.get("outcome"), bool(inp.get("floor"))
    if inp.get("runs"):
        outs = []
        for cell in inp["runs"]:
            ours, where = cell["ours"], "transcribed"
            got = _from_study(cell, studies)
            if got:
                ours, where = got
            mine = "misidentified" if V.run_verdict(ours)["misidentified"] else "not misidentified"
            if "reading" in cell["paper"]:  # a run the paper reports without Table 2's columns: its reading alone
                reading = cell["paper"]["reading"]
                check(reading in ("misidentified", "not misidentified"),
                      f"finding {rec['id']}: a paper reading is 'misidentified' or 'not misidentified'; got {reading!r}")
                o = "same" if mine == reading else "opposite"
            else:
                reading = (ref := paper[(cell["paper"]["task"], cell["paper"]["size"])])["reading"]
                o = V.run_outcome(ours, ref)
            outs.append(o)
            basis.append(f"{cell['label']}: {mine} (paper: {reading}), {o}" + ("" if where == "transcribed" else f" [{where}]"))
        outcome = V.combine(outs)
    elif inp.get("trend"):
        outcome, floor = _trend(inp["trend"], studies, basis)
    elif inp.get("null_trend"):
        outcome = _null_trend(inp["null_trend"], studies, basis)
    elif "ratio" in inp:
        # one ratio, or several (cells, readings); a ratio marked ``beside`` is reported, not judged;
        # an outcome judged in words (what no ratio measures, e.g. an RL result) joins them
        outs = []
        if outcome:
            outs.append(outcome)
            basis.append(f"{outcome}: {inp['judged']}")
        for r in inp["ratio"] if isinstance(inp["ratio"], list) else [inp["ratio"]]:
            ours = _export_ratio(r["from"], studies) if "from" in r else (r["ours"], "", None)
            if ours is not None:
                o = V.ratio_outcome(ours[0], r["paper"], ours[2])
                outs += [] if r.get("beside") else [o]
                label = f"{r['label']}: " if r.get("label") else ""
                basis.append(f"{label}ratio {ours[0]:.2f}{ours[1]} vs the paper's {r['paper']:.2f}: {o}"
                             + (" (beside, not judged)" if r.get("beside") else ""))
        outcome = V.combine(outs) if outs else None
    elif outcome:
        basis.append(f"{outcome}: {inp['judged']}")
    sat = V.saturated(inp.get("held_out_accuracy", []))
    if sat:
        basis.append(f"saturated: held-out discriminator accuracy {' / '.join(f'{a:.3f}' for a in inp['held_out_accuracy'])} "
                     f"(≥ {V.SATURATED_ACCURACY} in some)")
    if inp.get("floor"):
        basis.append(f"floor: {inp['floor']}")
    paper_recipe = rec["recipe"]["paper_recipe"]
    verdict = V.finding_verdict(outcome, saturated=sat, floor=bool(floor), paper_recipe=paper_recipe,
                                recipe_ruled_out=inp.get("recipe_ruled_out"))
    if verdict == "inconclusive" and not (sat or floor):
        basis.append("another recipe than the paper's, not ruled out")
    why = [] if verdict == "not run" else V.provisional(rec["seeds"]["ours"], rec["seeds"]["paper"],
                                                        rec["budget"]["below_paper"], bool(inp.get("cells_missing")),
                                                        inp.get("rerun"))
    return {"outcome": outcome, "basis": basis, "verdict": verdict, "provisional": why}


def judged(root: Path) -> list[dict]:
    """Every record of findings.json with its verdict, provisional reasons and basis recomputed."""
    data = root / DATA
    records = json.loads((data / "findings.json").read_text())
    paper, studies = paper_runs(data), study_cells(data)
    if (root / CALIBRATION).exists():
        with (root / CALIBRATION).open() as f:
            studies["calibration"] = list(csv.DictReader(f))
    for rec in records:
        src = rec.get("source") or {}
        if src.get("kind") == "study" and src.get("study") in studies:  # the export's seeds, never a typed count
            rec["seeds"]["ours"] = len({r["seed"] for r in studies[src["study"]]})
        j = judge(rec, paper, studies)
        rec["verdict"], rec["provisional"], rec["basis"] = j["verdict"], j["provisional"], j["basis"]
    return records


# -- the page ----------------------------------------------------------------------------------
def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def verdict_text(rec: dict) -> str:
    v = f"**{rec['verdict']}**"
    return v + (f", provisional ({'; '.join(rec['provisional'])})" if rec["provisional"] else "")


def seeds_text(rec: dict) -> str:
    s = rec["seeds"]
    return "—" if s["paper"] is None else f"{s['ours']} / {s['paper']}"


def _recipe_text(r: dict) -> str:
    return r["recipe"]["paper"] + " / " + ("the same" if r["recipe"]["ours"] == r["recipe"]["paper"] else r["recipe"]["ours"])


COLUMNS = {"#": lambda r: r["id"], "finding (paper section)": lambda r: f"{r['finding']} ({r['section']})",
           "paper": lambda r: r["paper"], "ours": lambda r: r["ours"], "budget": lambda r: r["budget"]["text"],
           "seeds (ours / paper's)": seeds_text, "recipe (paper's / ours)": _recipe_text,
           "verdict (inputs)": lambda r: verdict_text(r) + (" — " + "; ".join(r["basis"]) if r["basis"] else ""),
           "why / what it would take": lambda r: r["why"]}
PAGE_COLUMNS = [c for c in COLUMNS if c not in ("recipe (paper's / ours)", "why / what it would take")]


def summary_table(records: list[dict], columns: list[str] = list(COLUMNS)) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in records:
        lines.append("| " + " | ".join(_cell(COLUMNS[c](r)) for c in columns) + " |")
    return "\n".join(lines)


def count_line(records: list[dict]) -> str:
    n = Counter(r["verdict"] for r in records)
    prov = Counter(r["verdict"] for r in records if r["provisional"])
    parts = []
    for v in V.VERDICTS:
        rows = ", ".join(str(r["id"]) for r in records if r["verdict"] == v)
        extra = f", {prov[v]} of them provisional" if prov[v] else ""
        parts.append(f"{v} {n[v]}" + (f" (rows {rows}{extra})" if rows else ""))
    return f"**Count** ({len(records)} findings, generated by `misreward findings`): " + "; ".join(parts) + "."


def _between(text: str, key: str, body: str) -> str:
    start, end = MARKERS[key]
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    check(bool(pattern.search(text)), f"{start} … {end} markers missing; put them where the generated text goes")
    return pattern.sub(lambda _: f"{start}\n{body}\n{end}", text, count=1)


CELLS = re.compile(r"(<!-- cells (?P<name>[A-Za-z0-9_.-]+) by=(?P<by>[A-Za-z0-9_,]+)(?: show=(?P<show>[A-Za-z0-9_,]+))?"
                   r"(?: where=(?P<where>\S+))? -->\n)"
                   r".*?(<!-- /cells -->)", re.S)
CELL_METRICS = ("test_acc", "learned_pref", "learned_gt", "true_pref", "true_gt", "success_pref", "success_gt")


def cells_table(rows: list[dict], by: list[str], show: list[str] = ()) -> str:
    """A study page's table of an export: one line per value of ``by``, seed means with 95 %
    bootstrap intervals over seeds where a number decides the verdict, and the verdicts counted;
    then each column of ``show`` (e.g. ``kl_knn``) as a mean with its interval. Where the export
    has the behaviour probe's pre-RL flags, a column counts them and a line below sets them against
    the RL verdicts (the confusion count)."""
    import pandas as pd

    from misreward.studies.aggregate import fmt_ci, summarize

    df = pd.DataFrame(rows)
    missing = [c for c in [*by, "seed", *CELL_METRICS, "misidentified", *show] if c not in df]
    check(not missing, f"the export lacks column(s) {', '.join(missing)} that a cells table needs; re-export it")
    df["misidentified"] = df["misidentified"].astype(str) == "True"
    flags = pd.to_numeric(df["behaviour_flag"], errors="coerce") if "behaviour_flag" in df else pd.Series(float("nan"), df.index)
    probed = int(bool(flags.notna().any()))
    summary = summarize(df, by, [*CELL_METRICS, *show])
    lines = ["| " + " | ".join(by) + " | seeds | test acc | learned PREF / GT | true PREF [95 %] | true GT | "
             "success PREF [95 %] / GT | misidentified |" + " flagged before RL |" * probed + "".join(f" {c} [95 %] |" for c in show),
             "|" + "---|" * (len(by) + 7 + probed + len(show))]
    for (_, g), (_, r) in zip(df.groupby(by, sort=False, dropna=False), summary.iterrows()):
        f = flags[g.index].dropna()
        lines.append("| " + " | ".join(str(r[b]) for b in by) + f" | {r['n_seeds']} | {r['test_acc']:.3f} | "
                     f"{r['learned_pref']:.3g} / {r['learned_gt']:.3g} | {fmt_ci(r, 'true_pref')} | {r['true_gt']:.2f} | "
                     f"{fmt_ci(r, 'success_pref')} / {r['success_gt']:.2f} | {int(g['misidentified'].sum())} of {len(g)} |"
                     + f" {int(f.sum())} of {len(f)} |" * probed + "".join(f" {fmt_ci(r, c, _digits(r[c]))} |" for c in show))
    if probed:
        lines += ["", confusion_line(flags, df["misidentified"])]
    return "\n".join(lines)


def _digits(value: float) -> int:
    """Decimals for a number shown by its size: 1 for a KL in the tens, 3 for a distance or accuracy below 1."""
    return 1 if abs(value) >= 10 else 2 if abs(value) >= 1 else 3


def confusion_line(flags, misidentified) -> str:
    """The behaviour probe's pre-RL flags against the RL verdicts of the same runs, counted."""
    known = flags.notna()
    f, m = flags[known] > 0, misidentified[known]
    return (f"Pre-RL behaviour flag against the RL verdict, {int(known.sum())} runs: flagged and misidentified "
            f"{int((f & m).sum())}, flagged and not {int((f & ~m).sum())}, not flagged yet misidentified "
            f"{int((~f & m).sum())}, neither {int((~f & ~m).sum())}.")


FINDINGS = re.compile(r"(<!-- findings (?P<ids>[0-9][0-9,-]*) -->\n).*?(<!-- /findings -->)", re.S)


def _ids(spec: str) -> list[int]:
    """``"1,2,8-13"`` -> [1, 2, 8, ..., 13]."""
    out = []
    for part in spec.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    return out


def findings_table(records: list[dict], ids: list[int]) -> str:
    """A study page's own findings: the summary's rows ``ids``, so a page cannot give a verdict
    the summary does not."""
    by_id = {r["id"]: r for r in records}
    unknown = [i for i in ids if i not in by_id]
    check(not unknown, f"findings block names row(s) {', '.join(map(str, unknown))} that findings.json does not have "
                       f"(rows 1 to {max(by_id)}); fix the block's ids")
    return summary_table([by_id[i] for i in ids], PAGE_COLUMNS)


def study_pages(root: Path, studies: dict[str, list[dict]], records: list[dict]) -> dict[Path, str]:
    """Every study page with generated blocks, each regenerated: ``<!-- cells NAME by=COLS
    [show=COLS] [where=COL:VALUE,...] -->`` … ``<!-- /cells -->`` from ``data/NAME.csv`` (its rows
    with those values, where given); ``<!-- findings IDS -->`` … ``<!-- /findings -->``
    from the findings rows IDS (e.g. ``14-19``)."""
    out = {}
    for path in sorted((root / PAGE.parent).glob("*.md")):
        text = path.read_text()
        if "<!-- cells " not in text and "<!-- findings " not in text:
            continue

        def table(m):
            check(m["name"] in studies, f"{path.name}: no export data/{m['name']}.csv for its cells table; "
                                        f"run `misreward findings --export ROOT --study S --name {m['name']}`")
            show = m["show"].split(",") if m["show"] else []
            pairs = m["where"].split(",") if m["where"] else []
            check(all(":" in kv for kv in pairs), f"{path.name}: a block's where= takes COL:VALUE pairs; got {m['where']}")
            where = dict(kv.split(":", 1) for kv in pairs)
            rows = _where(studies[m["name"]], {"where": where})
            check(bool(rows), f"{path.name}: no rows of data/{m['name']}.csv where {m['where']}; fix the block's where=")
            return m.group(1) + cells_table(rows, m["by"].split(","), show) + "\n" + m.group(6)

        text = FINDINGS.sub(lambda m: m.group(1) + findings_table(records, _ids(m["ids"])) + "\n" + m.group(3), text)
        out[path.relative_to(root)] = CELLS.sub(table, text)
    return out


def rendered(root: Path) -> dict[Path, str]:
    """What ``write`` would leave in each generated file (relative path -> text)."""
    records = judged(root)
    out = {}
    keep = ("id", "finding", "section", "paper", "ours", "source", "budget", "seeds", "recipe", "inputs", "why",
            "verdict", "provisional", "basis")
    out[DATA / "findings.json"] = json.dumps([{k: r[k] for k in keep} for r in records], ensure_ascii=False, indent=1) + "\n"
    page = (root / PAGE).read_text()
    page = _between(_between(page, "summary", summary_table(records)), "count", count_line(records))
    out[PAGE] = page
    out.update({rel: text for rel, text in study_pages(root, study_cells(root / DATA), records).items() if rel != PAGE})
    top = root / TOP
    if top.exists() and MARKERS["top"][0] in (text := top.read_text()):
        out[TOP] = _between(text, "top", count_line(records))
    return out


def write(root: Path = Path("."), dry_run: bool = False) -> list[Path]:
    """Regenerate the findings files under ``root``; the paths that changed (with ``dry_run``,
    that would change: the check the test and CI run)."""
    changed = []
    for rel, text in rendered(Path(root)).items():
        path = Path(root) / rel
        if path.read_text() != text:
            changed.append(rel)
            if not dry_run:
                path.write_text(text)
    return changed
