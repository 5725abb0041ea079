"""Package layering and size limits, from the source (``ast``, nothing imported).

* The imports between the package's parts form no cycle. A part is a sub-package
  (``mlla_graph.sim``, ``.detect``, ``.world``, ``.data``, ``.mlla``, ``.estimators``,
  ``.eval``, ``.cli``; ``estimators.ekf`` and ``estimators.graph`` count as parts of their
  own) or a top-level module (``config``, ``types``, ``geometry``, ``camera``, ...; the
  package's ``__init__`` is the part ``mlla_graph``). Every import counts: at module level,
  inside functions, and under ``if TYPE_CHECKING``.
* No function (or method) is longer than 80 lines, no file longer than 600.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "mlla_graph"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE
OWN_NODES = {"mlla_graph.estimators.ekf", "mlla_graph.estimators.graph"}
MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 600


def _files() -> list[Path]:
    return sorted(ROOT.rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in _files()}


def _node(module: str) -> str:
    """The part a module of the package belongs to."""
    for own in OWN_NODES:
        if module == own or module.startswith(own + "."):
            return own
    return ".".join(module.split(".")[:2])


def _imported_modules(path: Path) -> list[tuple[str, int]]:
    """(module of the package, line) of every import in the file."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:  # `from pkg import submodule` imports the submodule
                sub = f"{source}.{alias.name}"
                out.append((sub if sub in MODULES else source, node.lineno))
    return [(m, line) for m, line in out if m == PACKAGE or m.startswith(PACKAGE + ".")]


def import_graph() -> dict[str, dict[str, list[str]]]:
    """part -> imported part -> the import sites ("module:line")."""
    graph: dict[str, dict[str, list[str]]] = {}
    for module, path in MODULES.items():
        src = _node(module)
        graph.setdefault(src, {})
        for target, line in _imported_modules(path):
            dst = _node(target)
            if dst != src:
                graph[src].setdefault(dst, []).append(f"{module}:{line}")
    return graph


def find_cycle(graph: dict[str, dict[str, list[str]]]) -> list[str] | None:
    """One cycle as [a, b, ..., a], or None (depth-first search, parts in sorted order)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, {})):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (cycle := visit(w)):
                return cycle
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (cycle := visit(v)):
            return cycle
    return None


def test_the_graph_sees_known_imports():
    graph = import_graph()
    assert "mlla_graph.config" in graph["mlla_graph.estimators.ekf"]
    assert "mlla_graph.estimators" in graph["mlla_graph.estimators.graph"]  # base, sources, alignment
    assert "mlla_graph.types" in graph["mlla_graph.sim"]
    assert "mlla_graph.detect" in graph["mlla_graph.sim"]  # sim/rendered.py; never the other way
    assert find_cycle({"a": {"b": []}, "b": {"c": []}, "c": {"a": []}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": []}, "b": {}}) is None


def test_no_import_cycle_between_parts():
    graph = import_graph()
    cycle = find_cycle(graph)
    if cycle is not None:
        steps = [f"  {a} -> {b}: {', '.join(dict.fromkeys(graph[a][b]))}" for a, b in zip(cycle, cycle[1:])]
        raise AssertionError("import cycle " + " -> ".join(cycle) + "\n" + "\n".join(steps))


def test_no_function_over_80_lines():
    long = []
    for path in _files():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name}: {n} lines")
    assert not long, "functions over 80 lines:\n" + "\n".join(long)


def test_no_file_over_600_lines():
    long = [
        f"{path.relative_to(ROOT.parent)}: {n} lines"
        for path in _files()
        if (n := len(path.read_text().splitlines())) > MAX_FILE_LINES
    ]
    assert not long, "files over 600 lines:\n" + "\n".join(long)
