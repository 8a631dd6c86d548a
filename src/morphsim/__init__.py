"""morphsim: a morphing-aircraft flight-control design as reusable FMI co-simulation units.

The names below are the ones a first script needs; each lives in its module (loaded on first
use, so ``import morphsim`` stays cheap):

>>> from morphsim import linearize, load_parameters, trim
>>> params = load_parameters()                            # the calibrated parameter set
>>> point = trim(params, sweep_ratio=0.0, span_ratio=0.8)  # level flight at V0, h0
>>> model = linearize(params, 0.0, 0.8)                   # the 7-state LPV model there
>>> model.A.shape, model.B.shape, model.C.shape
((7, 7), (7, 2), (5, 7))

The command line (``morphsim --help``) runs the whole pipeline; README.md maps the packages.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("morphsim")
except PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"

#: Re-exported name -> the module that defines it.
_EXPORTS = {
    "load_parameters": "morphsim.aircraft.parameters",
    "trim": "morphsim.aircraft.trim",
    "linearize": "morphsim.aircraft.linearize",
    "MorphingSchedule": "morphsim.control.schedule",
    "ControllerData": "morphsim.control.data",
    "LAWS": "morphsim.control.registry",
    "make_law": "morphsim.control.registry",
    "run_closed_loop": "morphsim.control.closed_loop",
    "MorphsimError": "morphsim.errors",
    "InputError": "morphsim.errors",
    "ComputationError": "morphsim.errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'morphsim' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
