"""Every exception class morphsim defines derives from morphsim.errors.MorphsimError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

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
