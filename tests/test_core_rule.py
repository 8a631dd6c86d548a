"""The FMU core (morphsim.util.FMU_CORE) imports only the standard library, numpy and itself."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import morphsim
from morphsim.util import FMU_CORE, PREVIEW_REQUIREMENTS

PACKAGE = Path(morphsim.__file__).parent
CORE = {p for p in FMU_CORE if p.endswith(".py")}


def _module_of(rel: str) -> str:
    parts = rel[: -len(".py")].split("/")
    return ".".join(["morphsim", *parts[:-1]] if parts[-1] == "__init__" else ["morphsim", *parts])


def _imports(path: Path, lazy: bool = True):
    """The modules ``path`` imports; ``lazy`` False: those at module level only."""
    tree = ast.parse(path.read_text())
    nodes = ast.walk(tree) if lazy else tree.body
    for node in nodes:
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.parametrize("rel", sorted(CORE))
def test_core_module_imports_only_stdlib_numpy_and_core(rel):
    core_modules = {_module_of(r) for r in CORE}
    top_level = {n.split(".")[0] for n in _imports(PACKAGE / rel, lazy=False)}
    for name in _imports(PACKAGE / rel):
        top = name.split(".")[0]
        if rel.startswith("preview/") and top in PREVIEW_REQUIREMENTS:
            # the preview mode's host requirements, imported where it re-plans, never at load
            assert top not in top_level, f"{rel} imports {name} at module level"
        elif top == "morphsim":
            # a package's own __init__ is fine; anything else must be core too
            assert name in core_modules, f"{rel} imports {name}, which the FMUs do not carry"
        else:
            assert top in sys.stdlib_module_names or top == "numpy", f"{rel} imports {name}"


def test_every_core_file_exists():
    for rel in FMU_CORE:
        assert (PACKAGE / rel).is_file(), rel


def _layout_entries() -> dict[str, bool]:
    """docs/layout.md's tree as ``{path: marked as FMU core}``, rebuilt from the indentation."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "layout.md").read_text("utf-8")
    tree = text.split("```text\n", 1)[1].split("```", 1)[0]
    stack: list[str] = []
    entries = {}
    for line in tree.splitlines():
        name = line.lstrip("│ ├└─").split(" ", 1)[0]
        depth = (len(line) - len(line.lstrip("│ ├└─"))) // 4
        del stack[depth:]
        path = "".join(stack) + name
        if name.endswith("/"):
            stack.append(name)
        entries[path] = "◆" in line.split("  ", 1)[0] or line.split(name, 1)[1].startswith(" ◆")
    return entries


def _defines_code(path: Path) -> bool:
    """A package ``__init__`` that holds functions or classes, not only re-exports."""
    tree = ast.parse(path.read_text("utf-8"))
    return any(isinstance(n, (ast.FunctionDef, ast.ClassDef)) for n in tree.body)


def test_the_layout_doc_names_every_module_and_marks_the_fmu_core():
    root = Path(__file__).resolve().parents[1]
    entries = _layout_entries()
    modules = {
        p.relative_to(root).as_posix()
        for p in [*root.glob("src/morphsim/**/*.py"), *root.glob("fmus/**/*.py")]
        if p.name != "__init__.py" or _defines_code(p)
    }
    listed = {p for p in entries if p.endswith(".py") and p != "build_fmus.py"}
    assert sorted(modules - listed) == [] and sorted(listed - modules) == []
    marked = {p.removeprefix("src/morphsim/") for p, core in entries.items() if core}
    assert marked == {p for p in CORE if not p.endswith("__init__.py")}
