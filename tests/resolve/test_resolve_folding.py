"""Unit tests of constant folding (mdpdsl.resolve.folding.fold): a pure function on hand-built IR."""

from __future__ import annotations

import numpy as np
import pytest

from mdpdsl import ir
from mdpdsl.errors import Span
from mdpdsl.ir import BOOL, ERROR, INT, REAL
from mdpdsl.resolve.folding import FoldFault, fold

SPAN = Span(3, 5, 3, 9)
X = ir.Comp(0, INT)
B = ir.Comp(1, BOOL)
T, F = ir.Lit(True, BOOL), ir.Lit(False, BOOL)


def lit(v, ty=INT):
    return ir.Lit(v, ty)


def test_literals_components_and_actions_are_returned_as_they_are():
    act = ir.ActionIs(frozenset({1}))
    for node in (lit(3), X, act):
        assert fold(node, {}) is node


def test_error_nodes_are_returned_unchanged():
    node = ir.Bin("+", lit(1), lit(0, ERROR), ERROR)
    assert fold(node, {}) is node


def test_operators_over_literals_become_one_literal_of_the_node_type():
    cases = [
        (ir.Bin("+", lit(2), lit(3), INT), 5, int),
        (ir.Bin("/", lit(1), lit(2), REAL), 0.5, float),
        (ir.Bin("*", lit(2), lit(1.5, REAL), REAL), 3.0, float),
        (ir.Un("neg", lit(4), INT), -4, int),
        (ir.Un("not", T, BOOL), False, bool),
        (ir.Cmp("<", lit(1), lit(2)), True, bool),
        (ir.Fn("max", (lit(1), lit(7), lit(3)), INT), 7, int),
        (ir.Fn("floor", (lit(2.7, REAL),), INT), 2, int),
        (ir.InRange(lit(4), 1, 3), False, bool),
        (ir.InValues((lit(2),), frozenset({(1,), (2,)})), True, bool),
    ]
    for node, value, kind in cases:
        out = fold(node, {})
        assert isinstance(out, ir.Lit) and out.value == value and type(out.value) is kind and out.ty == node.ty, node


def test_the_folded_literal_keeps_the_node_span():
    assert fold(ir.Bin("+", lit(2), lit(3), INT, SPAN), {}).span == SPAN


def test_an_enum_result_is_an_ordinal():
    color = ir.enum_ty("color")
    out = fold(ir.If(ir.Cmp(">", X, lit(0)), lit(1, color), lit(0, color), color), {})
    assert isinstance(out, ir.If)  # the test depends on the state
    out = fold(ir.Fn("max", (lit(1, color), lit(2, color)), color), {})
    assert out == ir.Lit(2, color) and type(out.value) is int


def test_and_drops_true_and_collapses_on_false():
    assert fold(ir.And((T, B)), {}) is B
    assert fold(ir.And((B, F, X)), {}) == F
    assert fold(ir.And((T, T)), {}) == T
    both = fold(ir.And((B, T, ir.Cmp(">", X, lit(1)))), {})
    assert isinstance(both, ir.And) and both.items == (B, ir.Cmp(">", X, lit(1)))


def test_or_drops_false_and_collapses_on_true():
    assert fold(ir.Or((F, B)), {}) is B
    assert fold(ir.Or((B, T)), {}) == T
    assert fold(ir.Or((F, F), span=SPAN), {}) == F and fold(ir.Or((F, F), span=SPAN), {}).span == SPAN


def test_if_with_a_literal_condition_is_the_chosen_branch():
    then, orelse = ir.Bin("+", X, lit(1), INT), lit(0)
    assert fold(ir.If(T, then, orelse, INT), {}) is then
    assert fold(ir.If(F, then, orelse, INT), {}) is orelse


def test_state_dependent_nodes_are_kept():
    node = ir.Bin("+", X, lit(1), INT)
    assert fold(node, {}) is node


def test_a_lookup_with_literal_indices_reads_the_table():
    dom = ir.FiniteSet("", "range", [1, 2, 3], lo=1)
    tables = {"t": ir.Table("t", [dom], np.array([10, 20, 30], dtype=np.int64), INT)}
    out = fold(ir.Lookup("t", (lit(2),), INT), tables)
    assert out == lit(20) and type(out.value) is int


def test_a_fault_is_raised_with_its_code_and_the_node_span():
    with pytest.raises(FoldFault) as info:
        fold(ir.Bin("/", lit(1), lit(0), REAL, SPAN), {})
    assert info.value.code == "E405" and info.value.span == SPAN and "zero" in info.value.message


def test_fold_does_not_change_its_input():
    node = ir.And((T, B, ir.Cmp("==", X, lit(2))))
    before = (node.items, hash(node))
    fold(node, {})
    assert (node.items, hash(node)) == before
