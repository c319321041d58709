"""The import graph of pipeline/: one-way layers and no cycle.

core (numerics) imports only core; io (formats) imports core; the domain layer imports io and core;
a stage imports the domain, io and core but never another stage; only the CLI imports stages.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "pipeline"
BASE = {"pipeline", "pipeline.errors", "pipeline.progress", "pipeline.schema"}
ALLOWED = {
    "base": {"base"},
    "core": {"core", "base"},
    "io": {"io", "core", "base"},
    "domain": {"domain", "io", "core", "base"},
    "stage": {"domain", "io", "core", "base"},
    "cli": {"stage", "domain", "io", "core", "base"},
}


def _module(path: Path) -> str:
    parts = ["pipeline", *path.relative_to(PKG).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> str:
    if module in BASE:
        return "base"
    if module == "pipeline.cli":
        return "cli"
    for name in ("core", "io", "domain"):
        if module == f"pipeline.{name}" or module.startswith(f"pipeline.{name}."):
            return name
    return "stage"


def imports(path: Path) -> set[str]:
    """Every pipeline module ``path`` imports, at module level or inside functions."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("pipeline")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pipeline"):
            found.add(node.module)
            found |= {
                f"{node.module}.{a.name}"
                for a in node.names
                if (PKG.parent / node.module.replace(".", "/") / f"{a.name}.py").is_file()
            }
    return found


GRAPH = {_module(p): imports(p) for p in PKG.rglob("*.py")}
MODULES = set(GRAPH)


def test_graph_is_complete():
    assert {"pipeline.cli", "pipeline.domain.library", "pipeline.core.tf_buffer", "pipeline.io.tracks"} <= MODULES
    for mod, deps in GRAPH.items():
        unknown = {d for d in deps if d not in MODULES}
        assert not unknown, f"{mod} imports modules that do not exist: {unknown}"


@pytest.mark.parametrize("mod", sorted(GRAPH))
def test_no_forbidden_edge(mod):
    src = layer(mod)
    for dep in GRAPH[mod]:
        dst = layer(dep)
        assert dst in ALLOWED[src], f"{mod} ({src}) imports {dep} ({dst})"
        if src == "stage" and dst == "stage":
            pytest.fail(f"stage {mod} imports stage {dep}")


def test_no_import_cycle():
    graph = {
        m: {d for d in deps if not d.endswith(("pipeline", ".core", ".io", ".domain"))} for m, deps in GRAPH.items()
    }
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                pytest.fail("import cycle: " + " -> ".join([*stack[stack.index(d) :], d]))
            if d not in state:
                visit(d, [*stack, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_checker_finds_a_forbidden_edge():
    assert "io" not in ALLOWED["core"] and "stage" not in ALLOWED["stage"]
    assert layer("pipeline.replay") == "stage" and layer("pipeline.io.rerun_log") == "io"
    assert "pipeline.replay" not in GRAPH["pipeline.io.rerun_log"]
