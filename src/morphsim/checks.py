"""Input checks shared across the package: errors name the bad value."""

from __future__ import annotations

import math

from morphsim.errors import InputError

__all__ = ["finite_number"]


def finite_number(name: str, value) -> float:
    """``float(value)``, or ``ValueError`` naming ``name`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} must be a finite number") from None
    if not math.isfinite(v):
        raise InputError(f"{name} = {v!r} must be a finite number")
    return v
