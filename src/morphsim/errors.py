"""The exceptions morphsim raises, in one hierarchy (as python-control's ``exception.py``).

* :class:`MorphsimError`: the base; ``morphsim`` on the command line catches it and prints one
  line.
* :class:`InputError` (a ``ValueError``): something given to morphsim is wrong: an argument, a
  file, a setting, an FMU input. Its message names the value, its valid range and its place.
* :class:`ComputationError` (a ``RuntimeError``): the inputs were valid but a computation could
  not finish: a trim, a synthesis, a co-simulation, a closed loop.

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

__all__ = ["ComputationError", "InputError", "MorphsimError"]


class MorphsimError(Exception):
    """Base of every exception morphsim raises on purpose."""


class InputError(MorphsimError, ValueError):
    """A bad argument, file, setting or FMU input (the message names it and its valid range)."""


class ComputationError(MorphsimError, RuntimeError):
    """A computation on valid inputs that could not finish (trim, synthesis, co-simulation)."""
