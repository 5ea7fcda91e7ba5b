"""The strategy interface (planner.strategies): the strategies are registered by name behind
one interface, and no strategy module is imported by a module it imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from planner.errors import ParameterError
from planner.planning import STRATEGIES, Planner
from planner.strategies import PlanContext
from planner.strategies.optimal import OptimalStrategy
from planner.strategies.thesis import ThesisStrategy
from planner.tasks import Task

PLANNER = Path(__file__).resolve().parents[3] / "planner"


def test_strategies_are_registered_by_name():
    assert set(STRATEGIES) == {"optimal", "thesis"}
    assert isinstance(STRATEGIES["optimal"], OptimalStrategy)
    assert isinstance(STRATEGIES["thesis"], ThesisStrategy)
    for name, strategy in STRATEGIES.items():
        assert strategy.name == name and callable(strategy.plan)


def test_the_planner_hands_its_context_to_the_strategies():
    planner = Planner(n_intervals=10)
    assert isinstance(planner.context, PlanContext)
    assert planner.model is planner.context.model and planner.stage is planner.context.stage
    seen = []
    planner.progress = seen.append
    planner.context.progress("x")
    assert seen == ["x"]
    with pytest.raises(ParameterError):
        planner.plan(Task(), strategy="fastest")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PLANNER.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The planner modules ``path`` imports anywhere (also inside functions), resolved."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}
    return {m for m in out if m.split(".")[0] == "planner"}


def test_no_import_cycle_through_a_strategy():
    modules = {_module_name(p): p for p in PLANNER.rglob("*.py")}
    graph = {m: {i for i in _imports(p) if i in modules and i != m} for m, p in modules.items()}

    def reachable(start):
        seen, todo = set(), [start]
        while todo:
            for nxt in graph[todo.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    for strategy in ("planner.strategies.optimal", "planner.strategies.thesis"):
        assert strategy not in reachable(strategy), f"{strategy} imports itself back"
    assert "planner.planning" not in reachable("planner.strategies.optimal")
    assert not {"planner.strategies.optimal", "planner.strategies.thesis"} & reachable(
        "planner.strategies")
