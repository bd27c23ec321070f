"""A run's report: the Table-1 table and a returns plot, as Markdown and as a static HTML page."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from misreward.evaluation.table import format_table  # noqa: E402


def returns_figure(groups: dict[str, dict]):
    """True return and learned return of PREF and GT per feature set, with the spread over seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    names = list(groups)
    x = range(len(names))
    for ax, (metric, title) in zip(axes, (("true", "True return"), ("learned", "Learned return"))):
        for k, (who, color) in enumerate((("pref", "tab:red"), ("gt", "tab:blue"))):
            means = [groups[n][f"{metric}_{who}"] for n in names]
            stds = [groups[n][f"{metric}_{who}_std"] for n in names]
            ax.bar([i + (k - 0.5) * 0.38 for i in x], means, 0.38, yerr=stds, color=color, label=who.upper(), capsize=3)
        ax.set_xticks(list(x), names)
        ax.set_title(title)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend()
    fig.tight_layout()
    return fig


def write_report(results: dict, directory: Path) -> Path:
    """Write report.md, report.html and returns.png next to results.json; return the HTML path."""
    directory = Path(directory)
    groups = results["groups"]
    fig = returns_figure(groups)
    fig.savefig(directory / "returns.png", dpi=110)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    cfg = results["config"]
    cfg = cfg if isinstance(cfg, dict) else cfg.__dict__
    table = format_table(groups)
    expert = results["expert"]
    text = (f"# {results['name']}: {cfg['task']}, size {cfg['size']}\n\n"
            f"Expert: true return {expert['true_return']:.2f}, success {expert['success']:.2f}.\n\n"
            f"{table}\n\n![returns](returns.png)\n")
    (directory / "report.md").write_text(text)
    rows = [line.strip("|").split("|") for line in table.splitlines() if not line.startswith("|---")]
    cells = lambda r, tag: "".join(f"<{tag}>{html.escape(c.strip())}</{tag}>" for c in r)
    table_html = "<table><tr>" + cells(rows[0], "th") + "</tr>" + "".join(f"<tr>{cells(r, 'td')}</tr>" for r in rows[1:]) + "</table>"
    png = base64.b64encode(buf.getvalue()).decode()
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(results['name'])}</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:4px 8px;text-align:right}}</style>
</head><body><h1>{html.escape(results['name'])}: {html.escape(cfg['task'])}, size {html.escape(str(cfg['size']))}</h1>
<p>Expert: true return {expert['true_return']:.2f}, success {expert['success']:.2f}.</p>
{table_html}<p><img alt="returns" src="data:image/png;base64,{png}"></p></body></html>"""
    path = directory / "report.html"
    path.write_text(page)
    return path
