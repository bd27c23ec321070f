"""``misreward report DIR``: static HTML pages (no server, no network, no scripts) for every study
and every run under a results root, figures as PNG and rollouts as GIF next to them.

Layout of ``DIR/report/``: ``index.html``, ``study_<name>.html`` per study, ``run_<name>.html`` per
run (``DIR/runs/**/results.json``), and ``media/`` with every PNG and GIF (relative links).

The site builder: it finds the runs and studies and writes a page for each (``run_report``,
``study_report``, filled from the templates with ``primitives``) and the index."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from misreward.artifacts import StageLoadError, atomic_dir, read_json
from misreward.errors import check
from misreward.reports.primitives import Media, slug, write_page
from misreward.reports.run_report import load_diagnostics, run_context
from misreward.reports.study_report import render_study
from misreward.studies import store

log = logging.getLogger("misreward")


# -- a run -------------------------------------------------------------------------------------
def render_run(run_dir: Path, report_dir: Path, media: Media, name: str, diagnose: bool = False) -> Path:
    results = read_json(run_dir / "results.json")
    context, _, _ = run_context(results, media, slug(name), load_diagnostics(run_dir, results, diagnose=diagnose))
    return write_page(report_dir / f"run_{slug(name)}.html", "run.html.j2", f"Run {name}", **context)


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
    final = Path(report_dir) if report_dir else root / "report"
    # built whole in a temporary sibling and swapped in (a kill leaves the previous report as it
    # was); the previous report's media come along, so its rendered GIFs are reused
    with atomic_dir(final, "index.html", "a misreward report") as report_dir:
        if (final / "media").is_dir():
            shutil.copytree(final / "media", report_dir / "media")
        _render_into(root, report_dir, run_dirs, names, study_names, gifs, diagnose)
    return final / "index.html"


def _render_into(root: Path, report_dir: Path, run_dirs: list, names: dict, study_names: list, gifs: bool,
                 diagnose: bool) -> None:
    media = Media(report_dir, gifs)
    run_pages = {}
    for d in run_dirs:
        try:
            run_pages[names[d]] = render_run(d, report_dir, media, names[d], diagnose).name
        except StageLoadError:  # a damaged stage (moved aside): say so, not that results.json is unreadable
            raise
        except (KeyError, ValueError, TypeError) as e:
            log.warning("skipping run %s: cannot read its results.json (%s: %s)", d, type(e).__name__, e)
    study_pages = {s: render_study(root, s, report_dir, media, run_pages).name for s in study_names}
    check(run_pages or study_pages, f"nothing readable to report under {root}: every results.json failed to load (see the "
                                    f"warnings above); rerun those runs or pass a directory that holds finished ones")
    write_page(report_dir / "index.html", "index.html.j2", f"misreward report: {root.resolve().name}", index=False,
               studies=list(study_pages.items()), runs=list(run_pages.items()))
