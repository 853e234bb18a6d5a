"""The core's import graph, built from the source: no cycles, with or without function-level
imports, between modules or between subpackages; and the core imports no ROS."""

from __future__ import annotations

import ast
from pathlib import Path

import urplanner_core

ROOT = Path(urplanner_core.__file__).parent
PACKAGE = "urplanner_core"


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = (PACKAGE, *path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _edges(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the core modules it imports (anywhere in the file, functions included).

    ``from pkg import name`` depends on ``pkg.name`` when that is a module, else on
    ``pkg`` itself.
    """
    edges: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module.split(".")[0] != PACKAGE:
                    continue
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    deps.add(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.split(".")[0] == PACKAGE)
        edges[name] = {d for d in deps if d in modules and d != name}
    return edges


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _subpackage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(root)"


def test_no_module_cycles():
    modules = _modules()
    edges = _edges(modules)
    # A package's __init__ re-exporting its own modules is not a cycle between modules.
    graph = {
        m: {d for d in ds if not (m in modules and modules[m].name == "__init__.py"
                                  and d.startswith(m + "."))}
        for m, ds in edges.items()
    }
    assert _cycles(graph) == []


def test_no_subpackage_cycles():
    edges = _edges(_modules())
    graph: dict[str, set[str]] = {}
    for m, ds in edges.items():
        for d in ds:
            a, b = _subpackage(m), _subpackage(d)
            # Top-level modules (cli, verify, ...) count as subpackages of their own; the
            # package __init__ only holds the version.
            if a != b and "(root)" not in (a, b):
                graph.setdefault(a, set()).add(b)
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_cycles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_core_imports_no_ros():
    for path in _modules().values():
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                top = name.split(".")[0]
                assert top not in {"rclpy", "rosidl_runtime_py", "urplanner_msgs_py"}, path
                assert not top.endswith("_msgs"), path
