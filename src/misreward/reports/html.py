"""``misreward report DIR``: static HTML pages (no server, no network, no scripts) for every study
and every run under a results root, figures as PNG and rollouts as GIF next to them.

Layout of ``DIR/report/``: ``index.html``, ``study_<name>.html`` per study, ``run_<name>.html`` per
run (``DIR/runs/**/results.json``), and ``media/`` with every PNG and GIF (relative links).

Pages are Jinja2 templates (``reports/templates``) filled with data: tables are ``Table`` objects
built from the numbers, never HTML strings, and every value is escaped by the template engine."""

from __future__ import annotations

import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import jinja2

from misreward.artifacts import StageLoadError, atomic_dir, read_json
from misreward.errors import check
from misreward.reports.rollouts import try_gif
from misreward.studies import store

log = logging.getLogger("misreward")
TEMPLATES = jinja2.Environment(loader=jinja2.PackageLoader("misreward.reports", "templates"), autoescape=True,
                               undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_")[:120] or "x"


@dataclass
class Link:
    text: str
    href: str


@dataclass
class Table:
    header: list[str]
    rows: list[list]  # cells: text (escaped) or a Link
    left: int = 1  # the first columns are labels, aligned left; numbers align right
    classes: list[str] | None = None  # a CSS class per row ("bad": a misidentified row)
    caption: str = ""


@dataclass
class Figure:
    src: str  # a file name in media/
    caption: str = ""


def write_page(path: Path, template: str, title: str, index: bool = True, **context) -> Path:
    """Fill ``template`` (its ``title``, a link to ``index.html`` when ``index``) and write it to ``path``."""
    path.write_text(TEMPLATES.get_template(template).render(title=title, index=index, **context))
    return path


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

    def rollout(self, task: str, stages: dict) -> dict | None:
        """The PREF | GT rollout GIF of a row (cached by its stage directories): its file ``name``,
        its still's, and per-episode figures (``rollouts.try_gif``)."""
        if not self.gifs:
            return None
        name = f"rollout_{Path(stages['pref']).name}_{Path(stages['gt']).name}.gif"
        out = try_gif(task, stages, self.dir / name)
        return out and {**out, "name": name, "still_name": Path(name).with_suffix(".png").name}


# -- a run -------------------------------------------------------------------------------------
def render_run(run_dir: Path, report_dir: Path, media: Media, name: str, diagnose: bool = False) -> Path:
    from misreward.reports.run_report import load_diagnostics, run_context  # they build on this module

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
    from misreward.reports.study_report import render_study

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
