"""The layering, read from the source: ``runtime`` may use ``planner``, ``planner`` never
imports ``runtime`` (not even inside a function), no module imports another's private name
across the packages, and the import graph has no cycle (imports inside functions count)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "runtime")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path):
    """Every import in the module, anywhere in it: ``(target module, imported name | None,
    line)``; ``from a import b`` where ``a.b`` is a module counts as an import of ``a.b``."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, path, node)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in MODULES:
                    yield sub, None, node.lineno
                else:
                    yield target, alias.name, node.lineno


def _project(target: str) -> str | None:
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


GRAPH = {m: sorted({t for raw, _, _ in _imports(m, p) if (t := _project(raw)) and t != m})
         for m, p in MODULES.items()}


def test_the_graph_covers_the_packages():
    assert len(MODULES) > 40
    assert "planner.model.statics" in GRAPH and "runtime.executor" in GRAPH
    assert "planner.constraints" in GRAPH["runtime.qp"]


def test_planner_never_imports_runtime():
    bad = [(m, raw, line) for m, p in MODULES.items() if m.startswith("planner")
           for raw, _, line in _imports(m, p) if raw.split(".")[0] == "runtime"]
    assert bad == []


def test_no_private_name_crosses_the_packages():
    bad = [(m, raw, name, line) for m, p in MODULES.items()
           for raw, name, line in _imports(m, p)
           if name and name.startswith("_") and not name.startswith("__")
           and raw.split(".")[0] in PACKAGES and raw.split(".")[0] != m.split(".")[0]]
    assert bad == []


def _cycles(graph: dict[str, list[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, []):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    assert _cycles(GRAPH) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]
    assert _cycles({"a": ["b"], "b": []}) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_every_module_has_a_docstring(package):
    missing = [m for m, p in MODULES.items() if m.startswith(package)
               and p.read_text().strip() and ast.get_docstring(ast.parse(p.read_text())) is None]
    assert missing == []
