"""The math namespaces the model and law kernels are written over: one source, three modes.

A kernel (:mod:`morphsim.aircraft.kernels`, :mod:`morphsim.control.kernels`) takes a namespace
``ns`` as its first argument and calls ``ns.sin``, ``ns.where``, ... on its scalars:

* :data:`FLOAT`: ``math`` on Python floats, for one run (an FMU, the in-process loop), where a
  numpy call on a scalar would cost ten times the arithmetic;
* :data:`COMPLEX`: ``cmath`` on complex scalars, for complex-step derivatives;
* :data:`ARRAY`: numpy on arrays, elementwise: a batch of runs as vectorized lanes.

So each equation is written once and every mode runs the same arithmetic in the same order
(tests/test_kernels.py checks the modes against each other to 1e-12). This module is part of
the numpy-only FMU core (:data:`morphsim.util.FMU_CORE`).
"""

from __future__ import annotations

import cmath
import math
import operator
from types import SimpleNamespace

import numpy as np

__all__ = ["ARRAY", "COMPLEX", "FLOAT", "namespace_for"]


def _select(condition, if_true, if_false):
    return if_true if condition else if_false


def _clip(x, low, high):
    return min(max(x, low), high)  # NaN stays NaN, as with np.clip


def _branch(condition, if_true, if_false, *args):
    """``if_true(*args)`` where ``condition`` holds, else ``if_false(*args)``: a scalar evaluates
    one branch only (the other may overflow); a branch may return a tuple of values."""
    return if_true(*args) if condition else if_false(*args)


def _array_branch(condition, if_true, if_false, *args):
    if condition.all():  # every lane on one side: only that branch is evaluated
        return if_true(*args)
    if not condition.any():
        return if_false(*args)
    with np.errstate(all="ignore"):  # each lane keeps only its own branch's value
        a, b = if_true(*args), if_false(*args)
        if isinstance(a, tuple):
            return tuple(np.where(condition, u, v) for u, v in zip(a, b, strict=True))
        return np.where(condition, a, b)


#: Python floats: ``math``; ``where`` picks one of two already computed values.
FLOAT = SimpleNamespace(
    name="float",
    sin=math.sin,
    cos=math.cos,
    exp=math.exp,
    sqrt=math.sqrt,
    hypot=math.hypot,
    expm1=math.expm1,
    where=_select,
    branch=_branch,
    clip=_clip,
    maximum=max,
    minimum=min,
    logical_not=operator.not_,
    real=float,
)

#: Complex scalars (complex-step derivatives): ``cmath``; branches on the real part.
COMPLEX = SimpleNamespace(
    name="complex",
    sin=cmath.sin,
    cos=cmath.cos,
    exp=cmath.exp,
    sqrt=cmath.sqrt,
    hypot=None,  # not analytic: the complex step does not pass through a norm
    expm1=lambda z: cmath.exp(z) - 1.0,
    where=_select,
    branch=_branch,
    clip=None,  # not analytic
    maximum=None,
    minimum=None,
    logical_not=operator.not_,
    real=lambda z: z.real,
)

#: numpy arrays, elementwise (lanes of a batch); also complex arrays.
ARRAY = SimpleNamespace(
    name="array",
    sin=np.sin,
    cos=np.cos,
    exp=np.exp,
    sqrt=np.sqrt,
    hypot=np.hypot,
    expm1=np.expm1,
    where=np.where,
    branch=_array_branch,
    clip=np.clip,
    maximum=np.maximum,
    minimum=np.minimum,
    logical_not=np.logical_not,
    real=np.real,
)


def namespace_for(*values) -> SimpleNamespace:
    """The namespace for these operands: :data:`ARRAY` if any is an array (not a 0-d one),
    else :data:`COMPLEX` if any is complex, else :data:`FLOAT`."""
    kind = FLOAT
    for v in values:
        if isinstance(v, np.ndarray) and v.ndim > 0:
            return ARRAY
        if isinstance(v, (complex, np.complexfloating)) or (
            isinstance(v, np.ndarray) and np.iscomplexobj(v)
        ):
            kind = COMPLEX
    return kind
