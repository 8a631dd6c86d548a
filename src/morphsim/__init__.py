"""morphsim: a morphing-aircraft flight-control design as reusable FMI co-simulation units."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("morphsim")
except PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
