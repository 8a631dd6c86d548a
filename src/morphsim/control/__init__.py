"""Closed-loop control of the morphing aircraft: morphing schedule, control laws, simulation.

The registry of the four laws (:mod:`morphsim.control.registry`) is re-exported here, imported
at the first use of one of its names: the schedule alone (what the schedule FMU carries) then
does not import the laws and the design data.
"""

from importlib import import_module


def __getattr__(name: str):
    registry = import_module("morphsim.control.registry")
    if name == "__all__":
        return list(registry.__all__)
    if name in registry.__all__:
        return getattr(registry, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *import_module("morphsim.control.registry").__all__})
