"""The report pages' primitives: the Jinja2 templates and the values they are filled with (``Table``,
``Link``, ``Figure``, never HTML strings; every value is escaped by the template engine), the media
directory beside the pages (PNGs, rollout GIFs), and how numbers and lists read in sentences and cells.

The pages (``run_report``, ``study_report``) build on this module and ``figures``; the site builder
(``html``) on the pages."""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from misreward.reports.rollouts import try_gif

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


# -- numbers and lists in sentences and cells ------------------------------------------------
def fmt(v, digits: int = 2) -> str:
    """A number for a sentence or a cell: a true minus sign, "n/a" for a metric not measured (NaN)."""
    return "n/a" if v is None or np.isnan(v) else f"{v:.{digits}f}".replace("-", "−")


def sig(v, like=None) -> str:
    """``v`` to 2–3 significant digits (3 from 0.1 on but at most 2 decimals, else 2: −18.9, 5.58,
    0.95, 0.040, 123), or to the decimals ``like`` gets (a spread beside its mean); as ``fmt`` otherwise."""
    ref = abs(float(v if like is None else like)) if v is not None and np.isfinite(v) else 0.0
    power = int(np.floor(np.log10(ref))) if ref > 0 else 0
    return fmt(v, 1 - power if 0 < ref < 0.1 else min(2, max(0, 2 - power)))


def join(parts: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
