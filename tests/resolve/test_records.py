"""mdpdsl.records: records behave like the dataclasses they replace (equality, hashing, text, freezing)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mdpdsl import ast, ir
from mdpdsl.records import Record, record


@dataclass
class PlainDC:
    a: int
    b: object
    c: Optional[str] = None
    span: object = field(default=None, compare=False, repr=False)


@record
class PlainRec(Record):
    a: int
    b: object
    c: Optional[str] = None
    span: object = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class FrozenDC:
    a: int
    b: object
    span: object = field(default=None, compare=False, repr=False)


@record(frozen=True)
class FrozenRec(Record):
    a: int
    b: object
    span: object = field(default=None, compare=False, repr=False)


@record(frozen=True)
class One(Record):
    x: float


values = st.one_of(st.integers(-3, 3), st.text(max_size=2), st.none(), st.tuples(st.integers(0, 2)))


def _text(obj) -> str:
    # The repr up to the class name.
    return repr(obj).split("(", 1)[1]


@settings(deadline=None)  # no time limit: the suite runs on a loaded machine, two workers at once
@given(values, values, values, values, st.text(max_size=2), st.text(max_size=2))
def test_plain_record_compares_and_prints_like_a_dataclass(a1, b1, a2, b2, c, span):
    x_dc, y_dc = PlainDC(a1, b1, c, span), PlainDC(a2, b2, c, None)
    x_rec, y_rec = PlainRec(a1, b1, c, span), PlainRec(a2, b2, c, None)
    assert (x_rec == y_rec) == (x_dc == y_dc)
    assert (x_rec != y_rec) == (x_dc != y_dc)
    assert _text(x_rec) == _text(x_dc)
    assert dataclasses.astuple(x_rec) == dataclasses.astuple(x_dc)
    with pytest.raises(TypeError):
        hash(x_rec)


@settings(deadline=None)
@given(values, values, values, values)
def test_frozen_record_compares_hashes_and_freezes_like_a_dataclass(a1, b1, a2, b2):
    x_dc, y_dc = FrozenDC(a1, b1, "here"), FrozenDC(a2, b2)
    x_rec, y_rec = FrozenRec(a1, b1, "here"), FrozenRec(a2, b2)
    assert (x_rec == y_rec) == (x_dc == y_dc)
    if x_rec == y_rec:
        assert hash(x_rec) == hash(y_rec)
    assert _text(x_rec) == _text(x_dc)
    with pytest.raises(dataclasses.FrozenInstanceError):
        x_rec.a = 1
    assert dataclasses.replace(x_rec, a=9) == FrozenRec(9, b1)


def test_records_of_different_classes_are_never_equal_and_nan_equals_itself():
    assert PlainRec(1, 2) != FrozenRec(1, 2)
    assert PlainRec(1, 2).__eq__(FrozenRec(1, 2)) is NotImplemented
    nan = math.nan
    assert One(nan) == One(nan)  # one object: identity first, as a dataclass's tuple comparison does
    assert One(1.0) == One(1.0) and hash(One(1.0)) == hash(One(1.0))


def test_record_requires_the_base_class():
    with pytest.raises(TypeError, match="must derive from Record"):
        @record
        class Loose:
            a: int


def test_a_record_without_docstring_gets_its_signature():
    assert PlainRec.__doc__ == "PlainRec(a: int, b: object, c: Optional[str], span: object)"
    assert ir.Ty.__doc__.startswith("A value type")  # its own docstring stays


def _classes(module):
    return [c for c in vars(module).values() if isinstance(c, type) and c.__module__ == module.__name__
            and dataclasses.is_dataclass(c)]


def test_the_ast_and_ir_are_records_and_ir_nodes_are_frozen_with_a_structural_hash():
    for cls in _classes(ast) + _classes(ir):
        assert issubclass(cls, Record), cls
    a, b = ir.Bin("+", ir.Lit(1, ir.INT), ir.Comp(0, ir.INT), ir.INT), ir.Bin("+", ir.Lit(1, ir.INT), ir.Comp(0, ir.INT), ir.INT)
    assert a == b and hash(a) == hash(b) and a is not b
    assert ir.Lit(1, ir.INT, span=None) == ir.Lit(1, ir.INT, span=object())  # spans do not count
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.op = "-"
    with pytest.raises(TypeError):
        hash(ast.Name("x", None))
