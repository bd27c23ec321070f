"""The README leads and its commands run; every relative link in README.md and docs/ resolves.

Each ``misreward ...`` command the README shows (code blocks and inline code) runs here: the
stage-building ones with ``--plan`` (they would train for minutes to hours), the quick ones as
they are, and ``check`` is the guide's worked example, which tests/test_check.py runs at tiny size.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from misreward import cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PLANNED = ("demo", "run", "study")  # build stages: shown with --plan here


def readme_commands() -> list[list[str]]:
    """Every ``misreward`` command in the README's code, argv without the program name, in order."""
    code = re.findall(r"```bash\n(.*?)```", README, re.S) + re.findall(r"`(misreward [^`]+)`", README)
    found = []
    for text in code:
        for line in text.splitlines():
            line = line.split("  #")[0]
            for part in re.split(r"&&", line):
                argv = shlex.split(part)
                if argv[:1] == ["misreward"]:
                    found.append(argv[1:])
    return found


def test_readme_is_short_and_leads_with_the_two_commands():
    lines = README.splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines; keep it to 150 and move the rest to docs/"
    quick = README[README.index("## Quick start"):]
    blocks = re.findall(r"```bash\n(.*?)```", quick, re.S)[:2]
    setup = "python3 -m venv .venv && . .venv/bin/activate && pip install -q torch==2.13.0 && pip install -q -e '.[test]'"
    test = f"{setup} && pytest -q -n 2 --dist loadfile"
    assert [b.strip().splitlines()[-1] for b in blocks] == [f"{setup} && misreward demo", test]
    ci = (ROOT / ".ci" / "run").read_text()
    assert test + "\n" in ci  # CI runs exactly the README's test command


def test_readme_counts_its_findings_between_markers():
    count = re.search(r"<!-- findings-count -->\n(.+)\n<!-- /findings-count -->", README)
    assert count and re.search(r"\d+", count.group(1))


def test_every_readme_command_runs(tmp_path, capsys, monkeypatch):
    from test_check import example_commands  # the worked example, run at tiny size there

    monkeypatch.chdir(ROOT)
    commands = readme_commands()
    assert ["demo"] in commands and any(c[:2] == ["run", "--paper"] for c in commands)
    for argv in commands:
        if argv[0] == "check":
            assert argv in example_commands(), f"README's {argv} is not a worked-example command run by test_check.py"
            continue
        if argv[0] in PLANNED and argv[:2] != ["study", "list"]:
            argv = [*argv, "--plan"]
        if argv == ["findings"]:  # it rewrites the docs: here it only checks that they are up to date
            argv = ["findings", "--check"]
        assert argv[0] in (*PLANNED, "tasks", "findings"), f"README shows `misreward {' '.join(argv)}`: say here how to run it"
        assert cli.main([*argv, "--out", str(tmp_path)] if argv[0] in PLANNED else argv) == 0, argv
        printed = capsys.readouterr().out
        assert printed.strip() or argv[0] == "findings", argv
        if "--plan" in argv:
            assert "to train" in printed and not list(tmp_path.rglob("config.json")), argv  # priced, nothing built


def test_study_list_names_every_study(capsys):
    from misreward.studies.definitions import STUDIES

    assert cli.main(["study", "list"]) == 0
    assert [line.split()[0] for line in capsys.readouterr().out.splitlines()] == list(STUDIES)


# -- links --------------------------------------------------------------------------------------
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, markup and punctuation dropped, spaces to '-'."""
    text = re.sub(r"[`*_]|<[^>]+>", "", heading.strip().lower().replace("_", "\0")).replace("\0", "_")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    seen, out = {}, set(re.findall(r'<a id="([^"]+)"', text))
    for heading in re.findall(r"^#{1,6} (.+)$", text, re.M):
        slug = _slug(heading)
        out.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return out


def broken_links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    broken = []
    for groups in LINK.findall(text):
        target = groups[0] or groups[1]
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target} (no such heading)")
    return broken


PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    assert broken_links(page) == []


def test_broken_links_are_found(tmp_path):
    (tmp_path / "a.md").write_text("# Top `x` (y)\n\n[ok](#top-x-y) [missing](b.md) [bad](a.md#nowhere) "
                                   "![pic](p.png) `[in code](zzz.md)` [web](https://example.org)\n")
    assert broken_links(tmp_path / "a.md") == ["b.md (no such file)", "a.md#nowhere (no such heading)", "p.png (no such file)"]


def test_cli_reference_generator_runs_as_a_module(tmp_path):
    out = tmp_path / "cli.md"
    subprocess.run([sys.executable, "-m", "misreward.cli_reference", str(out)], check=True, cwd=ROOT, capture_output=True)
    assert out.read_text() == (ROOT / "docs" / "guide" / "cli.md").read_text()
