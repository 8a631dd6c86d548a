"""The control laws' small linear algebra on matrices given as rows and vectors as components.

The same code runs on Python floats (one run) and on lane arrays (a batch, :mod:`morphsim.numerics`
``ARRAY``): vectors are tuples of components, matrices tuples of rows, and the functions that need
a math namespace take it as ``ns``. The laws' matrices have two rows (one per input), so the 2 x n
case is written out: it runs several times a sample.

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

import math
import operator
from operator import mul

import numpy as np

from morphsim.errors import ComputationError

__all__ = [
    "MAX_CONDITION",
    "IllConditionedError",
    "checked_inverse",
    "matvec",
    "min_damping",
    "singular_values_2",
    "unit_rows",
]
#: Default bound on the condition number of E B and S B.
MAX_CONDITION = 1e8


class IllConditionedError(ComputationError, np.linalg.LinAlgError):
    """E B (ISMC, AISMC) or S B (SMC) is singular or too badly conditioned to invert."""


def matvec(M, x) -> tuple:
    """``M x`` for a matrix given as rows and a vector of components (the laws' matrices
    have two rows: that case avoids a generator, since it runs several times a sample)."""
    if len(M) == 2:
        if len(x) == 2:  # 2 x 2: the same sums as below (0 + a + b), without the calls
            (a, b), (c, d) = M
            return 0 + a * x[0] + b * x[1], 0 + c * x[0] + d * x[1]
        return sum(map(mul, M[0], x)), sum(map(mul, M[1], x))
    return tuple(sum(map(mul, row, x)) for row in M)


def singular_values_2(ns, M) -> tuple:
    """Largest and smallest singular value of a 2 x n (n >= 2) matrix given as two rows (of
    floats, or of lane arrays), from its 2x2 Gram matrix: closed form, much cheaper than an
    SVD."""
    g00, g11 = sum(map(mul, M[0], M[0])), sum(map(mul, M[1], M[1]))
    g01 = sum(map(mul, M[0], M[1]))
    tr, det = g00 + g11, g00 * g11 - g01 * g01
    big = 0.5 * tr + ns.sqrt(ns.maximum(0.25 * tr * tr - det, 0.0))
    positive = big > 0.0
    small = ns.sqrt(ns.maximum(det, 0.0) / ns.where(positive, big, 1.0))
    return ns.sqrt(big), ns.where(positive, small, 0.0)


def checked_inverse(ns, M, what: str, p, max_condition: float, faults: dict | None = None):
    """Inverse of a 2x2 matrix given as two rows (of floats, or of lane arrays).

    One run: :class:`IllConditionedError` naming the matrix, the shape p = (lambda, xi) and
    the condition number if that exceeds ``max_condition``. Lanes: each bad lane's message goes
    into ``faults`` (lane -> message; the first one kept) and the lane's inverse is NaN, so
    that the lane fails alone.
    """
    (a, b), (c, d) = M
    s_max, s_min = singular_values_2(ns, M)
    cond = ns.where(s_min > 0.0, s_max / ns.where(s_min > 0.0, s_min, 1.0), math.inf)
    if type(cond) is float and cond <= max_condition:  # one run, well conditioned (common)
        det = a * d - b * c
        return ((d / det, -b / det), (-c / det, a / det))
    bad = ~(np.asarray(cond) <= max_condition)
    if bad.any():
        lanes = np.flatnonzero(bad) if bad.ndim else [None]
        for k in lanes:
            pick = (lambda v: v) if k is None else (lambda v, k=k: v[k])
            matrix = [[float(pick(a)), float(pick(b))], [float(pick(c)), float(pick(d))]]
            lam, xi = (float(pick(np.asarray(v))) for v in p)
            message = (
                f"{what} = {matrix} at (lambda, xi) = ({lam:g}, {xi:g}) has condition "
                f"number {float(pick(cond)):.3g} > {max_condition:.3g}; the law cannot invert it"
            )
            if faults is None:
                raise IllConditionedError(message)
            faults.setdefault(int(k), message)
    det = ns.where(bad, math.nan, a * d - b * c) if faults is not None else a * d - b * c
    return ((d / det, -b / det), (-c / det, a / det))


def unit_rows(M: np.ndarray):
    """``M x`` as a picker of components where every row of ``M`` is a unit row (one 1, the
    rest 0: an output matrix that selects states) of two rows or more, else None. Exact:
    ``1 x_k`` plus zeros is ``x_k`` (to the sign of a zero)."""
    picks = []
    for row in np.asarray(M, float):
        ones = np.flatnonzero(row)
        if ones.size != 1 or row[ones[0]] != 1.0:
            return None
        picks.append(int(ones[0]))
    return operator.itemgetter(*picks) if len(picks) > 1 else None  # one row: a bare value


def min_damping(poles: np.ndarray) -> np.ndarray:
    """Smallest damping ratio ``-Re(s) / |s|`` over the last axis (1 for a pole at 0)."""
    mag = np.abs(poles)
    zeta = np.where(mag > 0, -poles.real / np.where(mag > 0, mag, 1.0), 1.0)
    return zeta.min(axis=-1)
