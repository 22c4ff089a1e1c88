"""Constant folding: IR in, IR out, no resolver state.

:func:`fold` simplifies one node whose children are already folded.  The
resolver applies it to every node as it builds it, bottom-up, which is one
post-order folding pass over the expression.  A node whose operands are all
literals becomes a literal (evaluated by :func:`mdpdsl.evaluate.eval_const`);
``and``/``or`` drop their identities and collapse on an absorbing literal; an
``if`` with a literal condition becomes the chosen branch.  The n-ary chains
fold exactly as the nested binary nodes they stand for would: a
:class:`~mdpdsl.ir.Sum` or :class:`~mdpdsl.ir.Product` folds its leading
literals (:func:`fold_chain`), a :class:`~mdpdsl.ir.Cases` its literal tests
(:func:`fold_cases`).
"""

from __future__ import annotations

import math
from typing import Mapping, Optional

from .. import ir
from ..errors import Span
from ..evaluate import eval_const
from ..ir import BOOL, ERROR
from ..numeric import constant_problem

__all__ = ["fold", "fold_chain", "fold_cases", "FoldFault"]


class FoldFault(Exception):
    """Evaluating a constant node failed (e.g. ``E405`` division by zero).

    Attributes
    ----------
    code, message:
        The diagnostic's code and message.
    span:
        The span of the node that failed.
    """

    def __init__(self, code: str, message: str, span: Optional[Span]):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.span = span


def fold(node: ir.Node, tables: Mapping[str, ir.Table]) -> ir.Node:
    """Fold one IR node whose children are already folded.

    Parameters
    ----------
    node:
        The node; nodes of the error type are returned unchanged.
    tables:
        The constant tables a :class:`~mdpdsl.ir.Lookup` with literal indices reads.

    Raises
    ------
    FoldFault
        When the node's operands are literals and evaluating it fails.
    """
    if node.ty is ERROR:
        return node
    if isinstance(node, (ir.Lit, ir.Comp, ir.ActionIs)):
        return node
    kids = node.children()
    if isinstance(node, (ir.And, ir.Or)):
        # True is And's identity and Or's absorbing element; False the other way round.
        absorbing = isinstance(node, ir.Or)
        items = [i for i in node.items if not (isinstance(i, ir.Lit) and i.value is (not absorbing))]
        if any(isinstance(i, ir.Lit) and i.value is absorbing for i in items):
            return ir.Lit(absorbing, BOOL, node.span)
        if not items:
            return ir.Lit(not absorbing, BOOL, node.span)
        if len(items) == 1:
            return items[0]
        node = type(node)(tuple(items), span=node.span)
        kids = node.items
    elif isinstance(node, ir.If) and isinstance(node.test, ir.Lit):
        return node.then if node.test.value else node.orelse
    elif isinstance(node, (ir.Sum, ir.Product)):
        return fold_chain(node, tables)
    elif isinstance(node, ir.Cases):
        return fold_cases(node.tests, node.values, node.default, node.span)
    if kids and all(isinstance(k, ir.Lit) for k in kids):
        return _evaluate(node, tables)
    return node


def _evaluate(node: ir.Node, tables) -> ir.Lit:
    value, fault = eval_const(node, tables, check_overflow=False)
    if fault is not None:
        raise FoldFault(fault.code, fault.message, fault.span or node.span)
    kind = node.ty.kind
    # The numeric rules, checked on the exact value (numpy's integers wrap around past 64 bits).
    problem = constant_problem(node) if kind == "int" else None
    if kind == "real" and not math.isfinite(float(value)):
        problem = "real overflow: the value is beyond the 64-bit reals (about ±1.8e308)"
    if problem is not None:
        raise FoldFault("E407", problem, node.span)
    if kind == "real":
        value = float(value)
    elif kind == "int" or kind == "enum":
        value = int(value)
    elif kind == "bool":
        value = bool(value)
    return ir.Lit(value, node.ty, node.span)


def fold_chain(node, tables: Mapping[str, ir.Table]) -> ir.Node:
    """Fold a :class:`~mdpdsl.ir.Sum` or :class:`~mdpdsl.ir.Product`: its leading literals become one.

    That is what folding the left-nested binary chain does, step by step; a
    later literal is not moved (real arithmetic is not associative).  A chain
    left with two operands is a :class:`~mdpdsl.ir.Bin`, with one its operand.

    Raises
    ------
    FoldFault
        When a step of the literal prefix fails (e.g. a division by zero), at that step's span.
    """
    items, ops = list(node.items), list(node.ops)
    tys = node.step_types()
    k = 0  # steps folded into items[0]
    acc = items[0]
    while k < len(ops) and isinstance(acc, ir.Lit) and isinstance(items[k + 1], ir.Lit):
        acc = _evaluate(ir.Bin(ops[k], acc, items[k + 1], tys[k + 1], node.step_span(k)), tables)
        k += 1
    if k == len(ops):
        return ir.Lit(acc.value, acc.ty, node.span)
    if k == 0:
        return node
    rest, rest_ops = [acc] + items[k + 1:], ops[k:]
    if len(rest) == 2:
        return ir.Bin(rest_ops[0], rest[0], rest[1], node.ty, node.span)
    return type(node)(tuple(rest), tuple(rest_ops), node.ty, node.span, tuple(node.step_spans[k:]))


def _join(a: ir.Ty, b: ir.Ty) -> ir.Ty:
    """The type of a value that is ``a`` or ``b`` (already checked compatible by the resolver)."""
    return a if a == b else ir.REAL


def fold_cases(tests, values, default: ir.Node, span: Optional[Span]) -> ir.Node:
    """``if tests[0] then values[0] else if ...`` folded as the nested :class:`~mdpdsl.ir.If` chain would be.

    Works from the innermost ``if`` outwards, as folding the nested chain
    bottom-up does: a literal test picks its branch (with that branch's own
    type), and each remaining ``if`` has the type of its two branches.  The
    result is a :class:`~mdpdsl.ir.Cases`, or an ``If`` for one remaining
    test, or a branch.
    """
    kept_tests: list = []
    kept_values: list = []
    rest, rest_ty = default, default.ty
    for test, value in zip(reversed(tests), reversed(values), strict=True):
        if isinstance(test, ir.Lit):
            if test.value:
                kept_tests, kept_values, rest, rest_ty = [], [], value, value.ty
            continue  # a false test: the rest of the chain stands
        kept_tests.append(test)
        kept_values.append(value)
        rest_ty = _join(value.ty, rest_ty)
    if not kept_tests:
        return rest
    kept_tests.reverse()
    kept_values.reverse()
    if len(kept_tests) == 1:
        return ir.If(kept_tests[0], kept_values[0], rest, rest_ty, span)
    return ir.Cases(tuple(kept_tests), tuple(kept_values), rest, rest_ty, span)
