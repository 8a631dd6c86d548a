"""Value equality for records that hold arrays.

A dataclass's generated ``==`` compares its fields as a tuple, and a NumPy array's ``==`` is an
array: two records holding equal arrays that are not the same object raise "the truth value of
an array ... is ambiguous" (on every Python; since 3.13 the generated method compares field by
field, so even a record compared with an equal copy of itself raises). :func:`value_equality`
gives such a record the equality its values have: arrays element by element, containers item
by item. It is part of the FMU core: numpy and the standard library only.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

import numpy as np

__all__ = ["Snapshots", "value_equality", "values_equal"]

T = TypeVar("T", bound=type)


def values_equal(a: object, b: object) -> bool:
    """True when ``a`` and ``b`` hold equal values: arrays of the same shape and equal elements
    (NaN unequal, as for floats), tuples, lists and dicts item by item, anything else by its
    own ``==``."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.shape(a) == np.shape(b) and np.array_equal(a, b))
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return (
            type(a) is type(b)
            and len(a) == len(b)
            and all(values_equal(x, y) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(values_equal(a[k], b[k]) for k in a)
    return bool(a == b)


def value_equality(cls: T) -> T:
    """Decorate a dataclass (above ``@dataclass``) so that ``==`` compares the values of its
    compared fields with :func:`values_equal`; records of different classes are unequal. The
    hash is left as the dataclass made it (a frozen record of arrays stays unhashable)."""
    names = tuple(f.name for f in dataclasses.fields(cls) if f.compare)

    def __eq__(self, other):  # noqa: N807 (the special method, assigned)
        if other.__class__ is not self.__class__:
            return NotImplemented
        return all(values_equal(getattr(self, n), getattr(other, n)) for n in names)

    cls.__eq__ = __eq__
    return cls


class Snapshots:
    """:meth:`snapshot` and :meth:`restore` of an object whose updates rebind the attributes
    they change and never change a value in place: the state as it is, by reference, for an
    evaluate-then-commit sample without copying arrays."""

    def snapshot(self) -> dict:
        return dict(self.__dict__)

    def restore(self, snapshot: dict) -> None:
        self.__dict__.update(snapshot)
