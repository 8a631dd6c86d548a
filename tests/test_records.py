"""Records that hold arrays compare by value (equal arrays that are distinct objects included)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from morphsim.design.synthesis import SynthesisSettings
from morphsim.records import value_equality, values_equal


def test_settings_equal_to_a_copy_and_unequal_to_a_change():
    a = SynthesisSettings()
    b = copy.deepcopy(a)  # equal arrays, distinct objects: raised before
    assert a.B2 is not b.B2 and a == b and not a != b
    assert a != SynthesisSettings(gain_cap=2.0)
    assert a != dataclasses.replace(a, B2=a.B2 * 2.0)
    assert a != dataclasses.replace(a, B2=a.B2[:, :1])  # another shape


@value_equality
@dataclasses.dataclass(frozen=True)
class _Record:
    values: np.ndarray
    parts: tuple = ()
    note: str = dataclasses.field(default="", compare=False)


@pytest.mark.parametrize(
    ("a", "b", "equal"),
    [
        (np.arange(3.0), np.arange(3.0), True),
        (np.arange(3.0), np.arange(4.0), False),
        ((np.ones(2), {"k": np.zeros(1)}), (np.ones(2), {"k": np.zeros(1)}), True),
        ((np.ones(2),), [np.ones(2)], False),
        (np.array([np.nan]), np.array([np.nan]), False),
        (1.0, 1.0, True),
    ],
)
def test_values_equal(a, b, equal):
    assert values_equal(a, b) is equal


def test_a_decorated_record_compares_its_compared_fields():
    a = _Record(np.arange(3.0), (np.ones(2),), note="a")
    assert a == _Record(np.arange(3.0), (np.ones(2),), note="b")
    assert a != _Record(np.arange(3.0), (np.zeros(2),))
    assert (a == object()) is False


def test_every_package_record_holding_arrays_compares_by_value():
    """No dataclass of the package whose fields are arrays keeps the tuple comparison."""
    import ast
    from pathlib import Path

    import morphsim

    offenders = []
    for path in Path(morphsim.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text("utf-8"))):
            if not isinstance(node, ast.ClassDef):
                continue
            decorators = [ast.unparse(d) for d in node.decorator_list]
            generated = any(d.startswith("dataclass") and "eq=False" not in d for d in decorators)
            arrays = any(
                isinstance(s, ast.AnnAssign) and "ndarray" in ast.unparse(s.annotation)
                for s in node.body
            )
            if generated and arrays and "value_equality" not in decorators:
                offenders.append(f"{path.name}:{node.name}")
    assert offenders == []
