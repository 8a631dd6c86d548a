"""The CasADi math namespace: the kernels of :mod:`morphsim.numerics` over symbolic scalars.

A kernel takes a namespace ``ns`` and calls ``ns.sin``, ``ns.where``, ``ns.branch``, ... on its
scalars (:mod:`morphsim.numerics` has the float, array and complex ones). Over :data:`CASADI`
the same call builds a CasADi expression (``SX`` or ``MX``), so an optimal-control problem
integrates the very arithmetic an FMU runs. A branch has no Python truth value here: both sides
are built and :func:`casadi.if_else` picks one, which is exact wherever the chosen side is
finite (the ISA's troposphere and stratosphere are both finite at every altitude of the
model's domain).
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca

__all__ = ["CASADI"]


def _branch(condition, if_true, if_false, *args):
    a, b = if_true(*args), if_false(*args)
    if isinstance(a, tuple):
        return tuple(ca.if_else(condition, u, v) for u, v in zip(a, b, strict=True))
    return ca.if_else(condition, a, b)


def _clip(x, low, high):
    return ca.fmin(ca.fmax(x, low), high)


#: CasADi symbols (SX or MX): ``where`` and ``branch`` become ``if_else``.
CASADI = SimpleNamespace(
    name="casadi",
    sin=ca.sin,
    cos=ca.cos,
    exp=ca.exp,
    sqrt=ca.sqrt,
    hypot=lambda a, b: ca.sqrt(a * a + b * b),
    expm1=ca.expm1 if hasattr(ca, "expm1") else (lambda z: ca.exp(z) - 1.0),
    where=ca.if_else,
    branch=_branch,
    clip=_clip,
    maximum=ca.fmax,
    minimum=ca.fmin,
    logical_not=ca.logic_not,
    real=lambda x: x,  # real symbols: the branch condition is the value itself
)
