"""Aerodynamic coefficients of the morphing aircraft, eq. (17) of the reference paper.

The polynomials are DATCOM fits in the sweep ratio lambda and span ratio xi. Their slopes are per
degree: alpha and the elevator deflection enter in degrees (a check of Table 3's first column
gives a trimmed C_M of -0.0004 only with degrees).

Each coefficient is a table of ``(lambda_power, xi_power): value`` terms.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "CD_0",
    "CD_ALPHA",
    "CL_0",
    "CL_ALPHA",
    "CL_ELEVATOR",
    "CM_0",
    "CM_ALPHA",
    "CM_ELEVATOR",
    "AeroDerivatives",
    "Polynomial",
    "coefficients",
    "degrees",
    "derivatives",
    "evaluate",
]

Polynomial = dict[tuple[int, int], float]

CD_0: Polynomial = {(0, 0): 0.0257, (0, 1): -0.0069, (1, 0): -0.0036}
CD_ALPHA: Polynomial = {(0, 0): 0.0014, (0, 1): -0.0002, (1, 0): -0.0008}
CL_0: Polynomial = {
    (0, 0): 0.1417,
    (0, 1): 0.0642,
    (1, 0): 0.0209,
    (0, 2): -0.0291,
    (1, 1): -0.0336,
    (2, 0): -0.1527,
    (1, 2): 0.0159,
    (2, 1): -0.0025,
    (3, 0): 0.0565,
}
CL_ALPHA: Polynomial = {
    (0, 0): 0.0979,
    (0, 1): 0.0051,
    (1, 0): -0.0148,
    (1, 1): 0.0342,
    (2, 0): -0.0632,
    (2, 1): -0.1548,
    (3, 0): -0.1925,
    (3, 1): 0.1164,
    (4, 0): 0.0992,
}
CL_ELEVATOR: Polynomial = {(0, 0): 0.0038, (0, 1): -0.0027, (0, 2): 0.0012}
CM_0: Polynomial = {
    (0, 0): 0.0357,
    (0, 1): -0.0912,
    (1, 0): -0.1026,
    (0, 2): 0.0702,
    (1, 1): -0.2233,
    (2, 0): 0.0674,
    (0, 3): -0.0264,
    (1, 2): -0.0192,
    (2, 1): 0.1672,
}
CM_ALPHA: Polynomial = {
    (0, 0): -0.0293,
    (0, 1): -0.0024,
    (1, 0): -0.0245,
    (0, 2): 0.0083,
    (1, 1): -0.0649,
    (2, 0): -0.0758,
    (1, 2): -0.0932,
    (2, 1): -0.1684,
    (3, 0): 0.2344,
    (2, 2): -0.3587,
    (3, 1): 0.1852,
    (4, 0): -0.1849,
    (3, 2): -0.3052,
    (4, 1): 0.0346,
    (5, 0): 0.0401,
}
CM_ELEVATOR: Polynomial = {
    (0, 0): -0.0142,
    (0, 1): 0.0083,
    (1, 0): 0.0032,
    (0, 2): -0.0028,
    (1, 1): -0.001,
}


def evaluate(poly: Polynomial, sweep_ratio, span_ratio):
    """Value of a coefficient polynomial at (lambda, xi); works on scalars and arrays."""
    return sum(c * sweep_ratio**i * span_ratio**j for (i, j), c in poly.items())


class AeroDerivatives(NamedTuple):
    """The eq. (17) coefficients at one shape; slopes per degree (scalars, or arrays of lanes)."""

    CD_0: float
    CD_alpha: float
    CL_0: float
    CL_alpha: float
    CL_elevator: float
    CM_0: float
    CM_alpha: float
    CM_elevator: float


_POLYNOMIALS = (CD_0, CD_ALPHA, CL_0, CL_ALPHA, CL_ELEVATOR, CM_0, CM_ALPHA, CM_ELEVATOR)
#: Every (lambda power, xi power) the polynomials use, and their coefficients as one matrix,
#: so that a shape costs one power table and one product, not a sum per polynomial.
_MONOMIALS = tuple(sorted({term for poly in _POLYNOMIALS for term in poly}))
_COEFFICIENTS = np.array([[poly.get(m, 0.0) for m in _MONOMIALS] for poly in _POLYNOMIALS])
_MAX_POWERS = (max(i for i, _ in _MONOMIALS), max(j for _, j in _MONOMIALS))


def _powers(x, n: int) -> list:
    out = [1.0 + 0.0 * x, x]
    for _ in range(n - 1):
        out.append(out[-1] * x)
    return out


def derivatives(sweep_ratio, span_ratio) -> AeroDerivatives:
    """All eq. (17) coefficients at a shape (lambda, xi); scalars, complex numbers or arrays
    of lanes. Equals :func:`evaluate` of each polynomial (tested)."""
    lp, xp = _powers(sweep_ratio, _MAX_POWERS[0]), _powers(span_ratio, _MAX_POWERS[1])
    monomials = np.array([lp[i] * xp[j] for i, j in _MONOMIALS])
    values = _COEFFICIENTS @ monomials
    if values.ndim == 1:
        return AeroDerivatives(*values.tolist())
    return AeroDerivatives(*values)


def coefficients(d: AeroDerivatives, alpha_deg, elevator_deg):
    """Drag, lift and pitching-moment coefficients (C_D, C_L, C_M) for angles in degrees."""
    cd = d.CD_0 + d.CD_alpha * alpha_deg
    cl = d.CL_0 + d.CL_alpha * alpha_deg + d.CL_elevator * elevator_deg
    cm = d.CM_0 + d.CM_alpha * alpha_deg + d.CM_elevator * elevator_deg
    return cd, cl, cm


#: Degrees per radian (the coefficients of eq. (17) take angles in degrees).
DEG_PER_RAD = 180.0 / np.pi


def degrees(angle_rad):
    """Radians to degrees; complex-step safe."""
    return angle_rad * DEG_PER_RAD
