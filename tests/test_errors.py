"""Every exception class morphsim defines derives from morphsim.errors.MorphsimError."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import morphsim
from morphsim.errors import ComputationError, InputError, MorphsimError


def _modules():
    for info in pkgutil.walk_packages(morphsim.__path__, "morphsim."):
        if info.name != "morphsim.__main__":
            yield importlib.import_module(info.name)


def test_every_exception_class_derives_from_the_base():
    defined = {
        f"{m.__name__}.{name}": cls
        for m in _modules()
        for name, cls in vars(m).items()
        if inspect.isclass(cls) and issubclass(cls, BaseException) and cls.__module__ == m.__name__
    }
    assert len(defined) >= 10
    outside = [name for name, cls in defined.items() if not issubclass(cls, MorphsimError)]
    assert outside == []
    # The two branches keep the standard bases, so `except ValueError` keeps working.
    assert issubclass(InputError, ValueError) and issubclass(ComputationError, RuntimeError)


def test_the_package_example_runs_and_its_exports_resolve():
    import doctest

    assert doctest.testmod(morphsim).failed == 0
    for name in morphsim.__all__:
        assert getattr(morphsim, name) is not None


def test_morphsim_raises_its_own_errors_not_bare_builtins():
    """Bad input raises an InputError, a failed computation a ComputationError: a caller (and
    ``morphsim``'s one-line error) can catch MorphsimError for everything the package raises."""
    root = Path(__file__).resolve().parents[1]
    bare = []
    for path in sorted([*root.glob("src/**/*.py"), *root.glob("fmus/**/*.py")]):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
                name = getattr(node.exc.func, "id", None)
                if name in ("ValueError", "RuntimeError"):
                    bare.append(f"{path.relative_to(root)}:{node.lineno} {name}")
    assert bare == []
