"""The package's layering, read from its import statements (no import is executed).

core imports no edge (io, nodes, sim, report, commands, bench, web, fleet); no node
imports another node (only the shared message layer); the offline path and the
benchmarks do not import nodes; there is no import cycle; no module is over 600 lines.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "bladevib_ros"
#: node modules every node may use: the thin ROS layer, not nodes
NODE_LAYER = {"common", "messages", "entry", "inbox", "telemetry_msgs", "points_topic", "view"}
EDGES = {"io", "nodes", "sim", "report", "commands", "bench", "web", "fleet", "pipeline", "graph", "cli"}


def _module_name(path: Path) -> str:
    parts = ("bladevib_ros",) + path.relative_to(PKG).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PKG.rglob("*.py")}


def _imports(name: str) -> set[str]:
    """Modules of the package that ``name`` imports (at any depth of its code)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name) for name in MODULES}


def _layer(name: str) -> str:
    return name.split(".")[1] if "." in name else ""


def test_core_imports_no_edge():
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == "core" for d in deps if _layer(d) in EDGES]
    assert bad == []


def test_no_node_imports_a_node():
    def is_node(m):
        return _layer(m) == "nodes" and m.rsplit(".", 1)[-1] not in NODE_LAYER | {"nodes"}

    bad = [(m, d) for m, deps in GRAPH.items() if is_node(m) for d in deps if is_node(d)]
    assert bad == []


@pytest.mark.parametrize("layer", ["pipeline", "bench", "core", "io", "report", "sim", "fleet"])
def test_offline_code_imports_no_node(layer):
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == layer for d in deps
           if _layer(d) == "nodes" and d.rsplit(".", 1)[-1] not in NODE_LAYER | {"nodes"}]
    assert bad == []


def test_no_import_cycle():
    """Tarjan's strongly connected components; a package's edge to its own __init__ counts too."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert cycles == []


def test_no_module_over_600_lines():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > 600}
    assert long == {}


def test_the_checks_see_a_known_edge():
    """Guards the parser itself: the offline pipeline imports the drift core."""
    assert "bladevib_ros.core.drift" in GRAPH["bladevib_ros.pipeline"]
