"""The results store: one Parquet file per finished cell under ``<out>/results/<study>/``, written
atomically (temp file + rename) so concurrently finishing cells never clash and a killed sweep
never leaves a half-written row. ``load_results(out)`` reads them all as one pandas table
(``CellRow``'s config and metric columns); ``summary`` aggregates it over seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from misreward.artifacts import atomic_file, read_json, write_json
from misreward.errors import MisrewardError, check
from misreward.evaluation.rows import CellRow
from misreward.studies.aggregate import summarize

RESULTS = "results"
MANIFEST = "study.json"
SCREEN = "screen"  # results/<study>/screen/<cell>.json


def results_dir(out) -> Path:
    return Path(out) / RESULTS


def cell_path(out, study: str, key: str) -> Path:
    return results_dir(out) / study / f"{key}.parquet"


def failure_path(out, study: str, key: str) -> Path:
    return results_dir(out) / study / f"{key}.failed.json"


def is_finished(out, study: str, key: str) -> bool:
    return cell_path(out, study, key).exists()


def write_row(out, study: str, key: str, row: CellRow) -> Path:
    """Write one cell's row atomically; clears an earlier failure record of the cell."""
    path = cell_path(out, study, key)
    with atomic_file(path) as tmp:
        pd.DataFrame([row.record()]).to_parquet(tmp, index=False)
    failure_path(out, study, key).unlink(missing_ok=True)
    return path


def screen_path(out, study: str, key: str) -> Path:
    """A cell's pre-RL screen (``misreward study --screen``): beside the rows, not one of them."""
    return results_dir(out) / study / SCREEN / f"{key}.json"


def write_screen(out, study: str, key: str, screen: dict) -> None:
    write_json(screen_path(out, study, key), screen)


def read_screen(out, study: str, key: str) -> dict | None:
    path = screen_path(out, study, key)
    return read_json(path) if path.exists() else None


def read_screens(out, study: str) -> list[dict]:
    """Every pre-RL screen written under ``study`` (one per cell and seed), in file-name order."""
    folder = results_dir(out) / study / SCREEN
    return [read_json(p) for p in sorted(folder.glob("*.json"))] if folder.is_dir() else []


def write_screen_table(out, study: str, screens: list[dict]) -> Path:
    """``results/<study>/screen.md``: the screens of a study's cells as one table."""
    from misreward.diagnostics.screen import markdown

    path = results_dir(out) / study / f"{SCREEN}.md"
    with atomic_file(path) as tmp:
        tmp.write_text(markdown(screens, study))
    return path


def write_failure(out, study: str, key: str, error: str, attempts: int) -> None:
    write_json(failure_path(out, study, key), {"cell": key, "error": error, "attempts": attempts})


def failures(out, study: str | None = None) -> list[dict]:
    """Failure records; each has ``stale`` True when its cell is not one of its study's current
    cells (``current_keys``): a failure of an earlier definition or budget, not of this one."""
    pattern = f"{study}/*.failed.json" if study else "*/*.failed.json"
    records, keys = [], {}
    for p in sorted(results_dir(out).glob(pattern)):
        name = p.parent.name
        if name not in keys:
            keys[name] = current_keys(out, name)
        records.append({**read_json(p), "stale": keys[name] is not None and p.name[:-len(".failed.json")] not in keys[name]})
    return records


def write_manifest(out, study: str, manifest: dict) -> None:
    """Record a run's cells as the study's current ones, keeping the earlier runs' cell groups that
    this run does not define: a run narrowed by ``--factor`` or made for another ``--task`` adds to
    the study, while a group it does define is replaced with all its seeds, so no group ever mixes
    two budgets. A group is (task, block, group); an entry without a task (written before tasks
    were recorded) counts as any task, so it is replaced rather than kept beside a new budget."""
    defined = {(c.get("task"), c["block"], c["group"]) for c in manifest["cells"]}
    tasks = {t for t, _, _ in defined}

    def redefined(c: dict) -> bool:
        return any((t, c["block"], c["group"]) in defined for t in ([c["task"]] if c.get("task") else tasks))

    kept = [c for c in read_manifest(out, study).get("cells", []) if not redefined(c)]
    write_json(results_dir(out) / study / MANIFEST, {**manifest, "cells": kept + manifest["cells"]})


def read_manifest(out, study: str) -> dict:
    path = results_dir(out) / study / MANIFEST
    return read_json(path) if path.exists() else {}


def current_keys(out, study: str) -> set[str] | None:
    """The cell keys of ``study`` as its last run defined them (its manifest); None without one."""
    cells = read_manifest(out, study).get("cells")
    return {c["key"] for c in cells} if cells is not None else None


def study_results(out, study: str) -> tuple[pd.DataFrame, int]:
    """The rows of ``study``'s current cells, and how many other rows its folder holds (cells of an
    earlier definition or budget, whose keys differ), which are left out rather than averaged in."""
    df, keys = load_results(out, study), current_keys(out, study)
    if keys is None or not len(df):
        return df, 0
    own = df["cell"].isin(keys)
    return df[own].reset_index(drop=True), int((~own).sum())


def studies(out) -> list[str]:
    d = results_dir(out)
    return sorted(p.name for p in d.iterdir() if p.is_dir() and (any(p.glob("*.parquet")) or (p / MANIFEST).exists()
                                                                  or any(p.glob(f"{SCREEN}/*.json")))) if d.exists() else []


def load_results(out, study: str | None = None) -> pd.DataFrame:
    """All finished cells of all studies under ``out`` (or of one study) as one table, one row per
    cell and seed, with every ``CellRow`` column: rows written before a column existed hold its
    default there (``CellRow.defaults``). An empty table (with those columns) when nothing has finished."""
    d = results_dir(out)
    check(Path(out).exists(), f"results root {out} does not exist")
    files = sorted(d.glob(f"{study}/*.parquet" if study else "*/*.parquet")) if d.exists() else []
    if not files:
        return pd.DataFrame(columns=CellRow.columns())
    frames = []
    for f in files:
        try:
            frames.append(pd.read_parquet(f))
        except Exception as e:  # noqa: BLE001 - a foreign or damaged file
            raise MisrewardError(f"cannot read result file {f} ({type(e).__name__}: {e}); delete it to rerun that cell") from None
    df = pd.concat(frames, ignore_index=True)
    for column, default in CellRow.defaults().items():
        if column not in df:
            df[column] = default
        elif pd.notna(default):
            df[column] = df[column].fillna(default)
    return df


def factor_columns(df: pd.DataFrame) -> list[str]:
    """The factor names a study crossed (from the ``factors`` JSON column), in first-seen order."""
    names: dict[str, None] = {}
    for text in df.get("factors", []):
        for k in json.loads(text):
            names[k] = None
    return list(names)


def summary(out, study: str, by: list[str] | None = None) -> pd.DataFrame:
    """A study's current cells (``study_results``) aggregated over seeds (mean, 95% bootstrap
    interval, IQM per metric)."""
    df, _ = study_results(out, study)
    check(len(df) > 0, f"no finished cells of study {study!r} under {out}")
    by = by or ["block", "group"]
    return summarize(df, by, [m for m in CellRow.metric_columns() if m != "seconds"])
