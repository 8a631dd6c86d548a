"""Input checks shared across the package: errors name the bad value."""

from __future__ import annotations

import math
from collections.abc import Sequence

from morphsim.errors import InputError

__all__ = ["choice_code", "choice_legend", "finite_number"]


def finite_number(name: str, value) -> float:
    """``float(value)``, or ``ValueError`` naming ``name`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} must be a finite number") from None
    if not math.isfinite(v):
        raise InputError(f"{name} = {v!r} must be a finite number")
    return v


def choice_code(name: str, choices: Sequence[str], value) -> int:
    """The FMI Integer code of ``value`` among ``choices``: 1 for the first, 2 for the next...

    ``value`` is a choice's name or its code. Engines that ignore ``ssv:String`` bindings
    still set an Integer, so a parameter that chooses travels as its code; the codes start at
    1, as a Modelica enumeration's do. Raises :class:`InputError` naming the valid values.
    """
    if isinstance(value, str) and value in choices:
        return choices.index(value) + 1
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= len(choices):
        return value
    raise InputError(f"{name} = {value!r} is not one of {choice_legend(choices)}")


def choice_legend(choices: Sequence[str]) -> str:
    """``"1 = quintic, 2 = cubic, 3 = linear"``: the codes of ``choices``, for messages and
    the FMUs' descriptions."""
    return ", ".join(f"{i} = {c}" for i, c in enumerate(choices, start=1))
