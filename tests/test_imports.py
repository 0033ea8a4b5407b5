"""The package's modules do not import each other in a cycle.

Every import statement counts, wherever it is: at the top, inside a function, or under
``if TYPE_CHECKING``. A cycle hidden in a function still ties the two modules together.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "src" / "netmorl"


def module_names() -> dict[str, Path]:
    """``{"netmorl.envs.base": path, ...}``, packages by their ``__init__.py``."""
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def import_graph(names: dict[str, Path]) -> dict[str, set[str]]:
    """``{module: modules of the package it imports}``. ``from a import b`` imports ``a.b``
    when that is a module, else ``a``; a name outside the package is dropped."""

    def resolve(name: str) -> str | None:
        while name and name not in names:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in names.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets |= {resolve(alias.name) for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in node.names:
                    full = f"{base}.{alias.name}"
                    targets.add(full if full in names else resolve(base))
        graph[module] = {t for t in targets if t is not None and t != module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_cycle_through_a_function_level_import() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_import_graph_sees_local_and_type_checking_imports() -> None:
    graph = import_graph(module_names())
    # A function-level import (netmorl.envs.robot_paths renders through render) and a
    # top-level one (render's TYPE_CHECKING import of base) are both edges.
    assert "netmorl.envs.render" in graph["netmorl.envs.robot_paths"]
    assert "netmorl.envs.base" in graph["netmorl.envs.render"]
    assert "netmorl.envs.pettingzoo" in graph["netmorl.envs.base"]


def test_no_import_cycles() -> None:
    assert cycles(import_graph(module_names())) == []


#: The longest a module may be: past it, a file holds more than one topic.
MAX_LINES = 600


def test_no_module_is_longer_than_the_limit():
    """Every module of the package and of ``benchmarks/`` has at most :data:`MAX_LINES`
    lines."""
    roots = [PACKAGE, PACKAGE.parent.parent / "benchmarks"]
    lengths = {str(path.relative_to(root.parent)): len(path.read_text(encoding="utf-8")
                                                        .splitlines())
               for root in roots for path in root.rglob("*.py")}
    assert len(lengths) > 50
    assert {name: n for name, n in lengths.items() if n > MAX_LINES} == {}
