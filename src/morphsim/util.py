"""Small helpers the whole package shares: grid interpolation, atomic writes, the process exit.

The FMUs carry a copy of part of morphsim, the *FMU core* (:data:`FMU_CORE`), under a package
name of their own; ``build_fmus.py`` bundles exactly these modules. They may import only the
standard library, numpy and each other, because an FMU runs inside a host that has nothing
else (tests/test_core_rule.py checks it). This module is one of them.
"""

from __future__ import annotations

import bisect
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "DEG",
    "FMU_CORE",
    "PREVIEW_REQUIREMENTS",
    "atomic_write",
    "bilinear",
    "bilinear_weights",
    "exit_now",
    "grid_position",
    "interpolate_table",
]

#: Radians per degree.
DEG = math.pi / 180.0

#: Modules (relative to the package) that the FMUs carry; numpy and the standard library only.
FMU_CORE = (
    "__init__.py",
    "checks.py",
    "errors.py",
    "numerics.py",
    "records.py",
    "util.py",
    "aircraft/__init__.py",
    "aircraft/aerodynamics.py",
    "aircraft/atmosphere.py",
    "aircraft/differentiation.py",
    "aircraft/dynamics.py",
    "aircraft/lpv_plant.py",
    "aircraft/parameters.py",
    "aircraft/stepper.py",
    "aircraft/trim.py",
    "control/__init__.py",
    "control/antiwindup.py",
    "control/base.py",
    "control/command.py",
    "control/data.py",
    "control/hinf.py",
    "control/ismc.py",
    "control/laws.py",
    "control/linalg.py",
    "control/reference.py",
    "control/registry.py",
    "control/schedule.py",
    "control/smc.py",
    "control/transition.py",
    "data/__init__.py",
    "data/aircraft_parameters.json",
    # the preview mode; its re-plan and its filter import scipy and Clarabel when they first
    # run (the preview mode's host requirements, docs/fmus.md)
    "preview/__init__.py",
    "preview/blocks.py",
    "preview/estimator.py",
    "preview/gains.py",
    "preview/law.py",
    "preview/observer.py",
    "preview/replan.py",
    "preview/weights.py",
)
#: What the preview mode needs besides numpy, imported only when it re-plans.
PREVIEW_REQUIREMENTS = ("scipy", "clarabel")


# Grid interpolation ------------------------------------------------------------------------------
def grid_position(grid: Sequence[float], value: float) -> tuple[int, float]:
    """Cell index and fraction of ``value`` on an increasing grid, clamped like ``np.interp``."""
    i = min(max(bisect.bisect_right(grid, value) - 1, 0), len(grid) - 2)
    t = (value - grid[i]) / (grid[i + 1] - grid[i])
    return i, min(max(t, 0.0), 1.0)


def bilinear(table: np.ndarray, i: int, s: float, j: int, t: float) -> np.ndarray:
    """``table[i.., j.., ...]`` interpolated at the cell fractions (s, t) of cell (i, j)."""
    return (1.0 - s) * ((1.0 - t) * table[i, j] + t * table[i, j + 1]) + s * (
        (1.0 - t) * table[i + 1, j] + t * table[i + 1, j + 1]
    )


def bilinear_weights(grid, values) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized :func:`grid_position`: cell indices and fractions of an array of values."""
    grid = np.asarray(grid, float)
    v = np.clip(np.asarray(values, float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, v, side="right") - 1, 0, grid.size - 2)
    return i, (v - grid[i]) / (grid[i + 1] - grid[i])


def interpolate_table(sweep_grid, span_grid, table, sweep_ratio, span_ratio) -> np.ndarray:
    """Bilinear interpolation of ``table[i, j, ...]`` at arrays of (lambda, xi), clamped; the
    same arithmetic as :func:`bilinear` at one point."""
    table = np.asarray(table, float)
    i, s = bilinear_weights(sweep_grid, sweep_ratio)
    j, t = bilinear_weights(span_grid, span_ratio)
    extra = (slice(None),) + (None,) * (table.ndim - 2)
    return bilinear(table, i, s[extra], j, t[extra])


# Files ------------------------------------------------------------------------------------------
def atomic_write(path: str | Path, data: str | bytes | Callable[[object], None]) -> Path:
    """Write ``path`` so that a reader sees the old file or the whole new one, never a part.

    ``data`` is text, bytes, or a function that writes to the binary file object it is given
    (e.g. ``lambda f: np.savez_compressed(f, **arrays)``). The temporary file sits beside the
    target (same file system, so the final rename is atomic) and is removed if writing fails.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# The process -------------------------------------------------------------------------------------
def exit_now(code: int) -> None:
    """Flush stdout and stderr and leave the process at once with ``code``.

    For a process that has loaded FMUs and written its results: an FMU that carries pythonfmu's
    prebuilt binary (any SSP may hold one; ours compile their own) corrupts the heap in its
    exit-time teardown and can abort the interpreter (docs/fmus.md), so such a process skips it.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
