"""The module layout (docs/layout.md): no import cycle between modules, no module too long.

The import graph is read from the source with :mod:`ast`, not from ``sys.modules``, so that
every import counts: at the top level, inside functions and under ``TYPE_CHECKING``. A package's
``__init__`` is a module of its own.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The longest a module may grow before it is split along its concepts.
MAX_LINES = 700


def _modules(src: Path, package: str) -> dict[str, tuple[Path, bool]]:
    """Every module of ``src/package`` by dotted name: its file and whether it is a package."""
    modules = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        modules[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return modules


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The dotted names an import statement may load: ``from pkg import name`` gives
    ``pkg.name`` (a module, or else a name in ``pkg``); relative imports are resolved."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        anchor = module.split(".") if is_package else module.split(".")[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join([*anchor, *([base] if base else [])])
    return [f"{base}.{alias.name}" for alias in node.names]


def _within(name: str, modules: dict) -> str | None:
    """The module ``name`` is (or is in): its longest prefix that is one of ``modules``."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(src: Path, package: str = "morphsim") -> dict[str, set[str]]:
    """Each module of the package and the modules of the package it imports, anywhere in it."""
    modules = _modules(src, package)
    graph = {}
    for module, (path, is_package) in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found.update(_within(n, modules) for n in _imported(node, module, is_package))
        graph[module] = found - {None, module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, with an
    explicit stack so that a deep graph cannot exhaust the recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, successors = work[-1]
            w = next(successors, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return sorted(found)


def test_no_import_cycle_between_modules():
    assert cycles(import_graph(ROOT / "src")) == []


def _write(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_the_cycle_check_sees_imports_in_functions_under_type_checking_and_relative(tmp_path):
    src = _write(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.top import f\n",
            "pkg/top.py": "def f():\n    from pkg.sub import low\n",
            "pkg/sub/__init__.py": "",
            "pkg/sub/low.py": "from typing import TYPE_CHECKING\n"
            "if TYPE_CHECKING:\n    from ..top import f\n",
            "pkg/a.py": "from . import b\n",
            "pkg/b.py": "import pkg.a\n",
            "pkg/c.py": "from pkg.sub import low\n",  # a module, not the package
        },
    )
    graph = import_graph(src, "pkg")
    assert graph["pkg.c"] == {"pkg.sub.low"} and graph["pkg"] == {"pkg.top"}
    assert cycles(graph) == [["pkg.a", "pkg.b"], ["pkg.sub.low", "pkg.top"]]


def _sources() -> list[str]:
    files = [
        *(ROOT / "src" / "morphsim").rglob("*.py"),
        *(ROOT / "fmus").rglob("*.py"),
        *ROOT.glob("*.py"),  # build_fmus.py
        *(ROOT / "bench").glob("*.py"),
        *(ROOT / "tools").glob("*.py"),
    ]
    return sorted(p.relative_to(ROOT).as_posix() for p in files)


@pytest.mark.parametrize(
    "rel",
    _sources(),
)
def test_no_module_is_over_the_line_limit(rel):
    lines = len((ROOT / rel).read_text("utf-8").splitlines())
    assert lines <= MAX_LINES, f"{rel}: {lines} lines; split it along its concepts"
