"""The package's layers hold: every module's imports (read with ``ast``, inside functions too) go to
its own layer or one below it, and no modules import one another round a circle. The layers and
any exception are the ones docs/architecture.md lists (between its ``<!-- layers -->`` and
``<!-- layer exceptions -->`` markers), so the page and the code cannot drift apart."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
ARCHITECTURE = ROOT / "docs" / "architecture.md"


def modules(src: Path, package: str) -> dict[str, Path]:
    """Dotted name -> file of every module of ``package`` under ``src`` (a package by its ``__init__``)."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(src: Path, package: str) -> dict[str, list[tuple[str, int]]]:
    """Each module's imports of the package's own modules: (module, line), wherever they stand.
    ``from a import b`` reads as an import of ``a.b`` when that is a module, else of ``a``."""
    mods = modules(src, package)
    edges = {}
    for name, path in mods.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        found = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's own package, one level up per extra dot
                    base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [base, *subs]
            else:
                continue
            for target in targets:
                while target and target not in mods:  # a.b.name -> the module a.b that defines name
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.append((target, node.lineno))
        edges[name] = found
    return edges


def read_layers(text: str) -> tuple[list[set[str]], set[tuple[str, str]]]:
    """The layers (lowest first, each the set of the top-level names before its line's colon) and
    the allowed imports (``a`` → ``b``, with a reason) that docs/architecture.md lists between its markers."""
    layers_block = re.search(r"<!-- layers -->(.*?)<!-- /layers -->", text, re.S)
    exceptions_block = re.search(r"<!-- layer exceptions -->(.*?)<!-- /layer exceptions -->", text, re.S)
    assert layers_block and exceptions_block, "docs/architecture.md must list the layers and their exceptions between markers"
    layers = [set(re.findall(r"`(\w+)`", line.partition(":")[0]))  # "3. `a`, `b`: what they hold"
              for line in layers_block.group(1).splitlines() if re.match(r"\s*\d+\.", line)]
    allowed = set(re.findall(r"`(\w[\w.]*)` → `(\w[\w.]*)`", exceptions_block.group(1)))
    return layers, allowed


def layer_of(module: str, layers: list[set[str]]) -> int:
    """A module's layer, by its top-level name under the package (the package's own ``__init__``: the lowest)."""
    top = module.split(".")[1] if "." in module else None
    if top is None:
        return 0
    for i, names in enumerate(layers):
        if top in names:
            return i
    raise AssertionError(f"{module}: {top!r} is in no layer; add it to the layers of docs/architecture.md")


def upward(edges: dict, layers: list[set[str]]) -> list[tuple[str, str, int]]:
    """Imports from a lower layer to a higher one: (module, imported module, line)."""
    return [(m, t, line) for m, found in edges.items() for t, line in found if layer_of(t, layers) > layer_of(m, layers)]


def circles(edges: dict) -> list[list[str]]:
    """The modules that import one another round a circle, one sorted list per circle (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w, _ in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                out.append(sorted(component))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def violations(src: Path, package: str, layers: list[set[str]], allowed: set[tuple[str, str]]) -> list[str]:
    edges = imports(src, package)
    for module in edges:  # every module has a layer, whatever it imports
        layer_of(module, layers)
    kept = {m: [(t, line) for t, line in found if (m, t) not in allowed] for m, found in edges.items()}
    return ([f"{m} (line {line}) imports {t}, a higher layer" for m, t, line in upward(kept, layers)]
            + [f"an import circle: {', '.join(c)}" for c in circles(kept)])


def test_the_package_keeps_its_layers_and_has_no_import_circle():
    layers, allowed = read_layers(ARCHITECTURE.read_text())
    assert len(layers) >= 10 and {"tasks", "cli"} <= set().union(*layers)
    assert violations(SRC, "misreward", layers, allowed) == []
    edges = imports(SRC, "misreward")  # an exception the code no longer needs is struck from the page
    stale = [f"{a} → {b}" for a, b in allowed if all(t != b for t, _ in edges.get(a, ()))]
    assert stale == [], f"docs/architecture.md allows imports that no longer exist: {stale}"


@pytest.fixture
def planted(tmp_path):
    """A tiny package of two layers, ``low`` below ``high``, to plant imports in."""
    pkg = tmp_path / "pkg"
    for sub in ("low", "high"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "high" / "page.py").write_text("from pkg.low import base\n")
    (pkg / "low" / "base.py").write_text("import json\n")
    return tmp_path, [{"low"}, {"high"}]


def test_a_planted_upward_import_inside_a_function_is_caught(planted):
    src, layers = planted
    assert violations(src, "pkg", layers, set()) == []
    (src / "pkg" / "low" / "base.py").write_text("def f():\n    from ..high.page import g\n    return g\n")
    found = violations(src, "pkg", layers, set())
    assert "pkg.low.base (line 2) imports pkg.high.page, a higher layer" in found
    assert "an import circle: pkg.high.page, pkg.low.base" in found  # page imports base at the top
    assert violations(src, "pkg", layers, {("pkg.low.base", "pkg.high.page")}) == []  # unless the page allows it


def test_a_planted_circle_within_a_layer_and_an_unplaced_package_are_caught(planted):
    src, layers = planted
    (src / "pkg" / "low" / "other.py").write_text("from pkg.low.base import x\n")
    (src / "pkg" / "low" / "base.py").write_text("import pkg.low.other\n")
    assert violations(src, "pkg", layers, set()) == ["an import circle: pkg.low.base, pkg.low.other"]
    (src / "pkg" / "extra.py").write_text("")
    with pytest.raises(AssertionError, match="'extra' is in no layer"):
        violations(src, "pkg", layers, set())


def test_the_layers_are_read_from_the_page():
    text = ("<!-- layers -->\n1. `errors`, `artifacts`: utilities\n2. `tasks`: specs (`spec`)\n\nnot a layer: `data`\n<!-- /layers -->\n"
            "<!-- layer exceptions -->\n- `misreward.tasks.a` → `misreward.cli`: a reason\n<!-- /layer exceptions -->")
    assert read_layers(text) == ([{"errors", "artifacts"}, {"tasks"}], {("misreward.tasks.a", "misreward.cli")})
