"""The FMU core (morphsim.util.FMU_CORE) imports only the standard library, numpy and itself."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import morphsim
from morphsim.util import FMU_CORE

PACKAGE = Path(morphsim.__file__).parent
CORE = {p for p in FMU_CORE if p.endswith(".py")}


def _module_of(rel: str) -> str:
    parts = rel[: -len(".py")].split("/")
    return ".".join(["morphsim", *parts[:-1]] if parts[-1] == "__init__" else ["morphsim", *parts])


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.parametrize("rel", sorted(CORE))
def test_core_module_imports_only_stdlib_numpy_and_core(rel):
    core_modules = {_module_of(r) for r in CORE}
    for name in _imports(PACKAGE / rel):
        top = name.split(".")[0]
        if top == "morphsim":
            # a package's own __init__ is fine; anything else must be core too
            assert name in core_modules, f"{rel} imports {name}, which the FMUs do not carry"
        else:
            assert top in sys.stdlib_module_names or top == "numpy", f"{rel} imports {name}"


def test_every_core_file_exists():
    for rel in FMU_CORE:
        assert (PACKAGE / rel).is_file(), rel
