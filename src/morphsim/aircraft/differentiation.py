"""Complex-step differentiation.

``Im f(x + i h e_j) / h`` is the j-th column of the Jacobian to rounding, for any real-analytic f
and a tiny h (no subtractive cancellation). The model's functions are written to accept complex
arguments for this purpose.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["STEP", "complex_step_jacobian"]

STEP = 1e-30


def complex_step_jacobian(fun: Callable[[np.ndarray], np.ndarray], x) -> np.ndarray:
    """Jacobian of ``fun`` at the real point ``x``, one complex evaluation per column."""
    x = np.asarray(x, dtype=float)
    columns = []
    for j in range(x.size):
        xc = x.astype(complex)
        xc[j] += 1j * STEP
        columns.append(np.imag(fun(xc)) / STEP)
    return np.column_stack(columns)
