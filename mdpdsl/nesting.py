"""How deeply expressions may nest, and the chains that do not count as nesting.

Every stage after the parser walks expressions recursively (the resolver,
the evaluator, hashing and pickling of the IR, ``fmt``), so the depth of an
expression must be bounded: by :data:`MAX_NESTING`, checked once after
parsing (:func:`check_nesting`) and again by the resolver while it inlines
formulas.

What counts is the nesting the user wrote, not the length of a list.  A
*chain* -- operands joined by ``+``/``-``, by ``*``/``/``/``div``/``%``, by
``and`` or by ``or``, an ``if`` whose ``else`` is another ``if``, or a run
of unary ``-`` or of ``not`` -- counts as one level whatever its length:
each stage walks a chain with a loop (see :func:`left_chain`,
:func:`else_chain`, :func:`unary_chain`) and the IR holds a long chain as one
n-ary node (:class:`mdpdsl.ir.Sum`, :class:`~mdpdsl.ir.Product`,
:class:`~mdpdsl.ir.And`, :class:`~mdpdsl.ir.Or`,
:class:`~mdpdsl.ir.Cases`).  Parentheses that nest (``x + (y * (z - ...))``),
including a parenthesised right operand of the same operator
(``a and (b and c)``), calls, indices, aggregates, ``^`` and the other
operands of an ``if`` each add a level.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

from . import ast
from .errors import Diagnostic, Span

__all__ = ["MAX_NESTING", "SUM_OPS", "PRODUCT_OPS", "CHAIN_CLASSES", "chain_class", "left_chain", "else_chain", "unary_chain",
           "nesting_error", "check_nesting"]

#: The deepest an expression may nest (E602 beyond), counted in syntax levels after formulas are inlined.
MAX_NESTING = 100

#: The operators of a sum chain and of a product chain (``//`` is ``div``).
SUM_OPS = frozenset({"+", "-"})
PRODUCT_OPS = frozenset({"*", "/", "//", "%"})


#: Operator -> the operators that continue a left-associative chain of it.
CHAIN_CLASSES = {**{op: SUM_OPS for op in SUM_OPS}, **{op: PRODUCT_OPS for op in PRODUCT_OPS},
                 "and": frozenset({"and"}), "or": frozenset({"or"})}


def chain_class(op: str) -> Optional[frozenset]:
    """The operators that continue a left-associative chain of ``op`` (``None`` for ``^``, which nests)."""
    return CHAIN_CLASSES.get(op)


def left_chain(e: ast.Binary) -> tuple[object, list[tuple[str, object, ast.Binary]]]:
    """``a op1 b op2 c ...`` as ``(a, [(op1, b, node1), (op2, c, node2), ...])``, left to right.

    Follows the left operands while they are :class:`~mdpdsl.ast.Binary` of the
    same chain class as ``e.op`` (``node_k`` is the binary node of step ``k``,
    whose span covers ``a`` to that operand).  A loop, not recursion.
    """
    ops = chain_class(e.op)
    steps = []
    x = e
    while isinstance(x, ast.Binary) and ops is not None and x.op in ops:
        steps.append((x.op, x.right, x))
        x = x.left
    steps.reverse()
    return x, steps


def else_chain(e: ast.Cond) -> tuple[list[ast.Cond], object]:
    """``if c1 then v1 else if c2 then v2 ... else d`` as ``([cond1, cond2, ...], d)`` (a loop)."""
    conds = []
    x = e
    while isinstance(x, ast.Cond):
        conds.append(x)
        x = x.orelse
    return conds, x


def unary_chain(e: ast.Unary) -> tuple[int, object]:
    """A run of the same unary operator, ``- - - x``: ``(how many, x)`` (a loop)."""
    n = 0
    x = e
    while isinstance(x, ast.Unary) and x.op == e.op:
        n += 1
        x = x.operand
    return n, x


def nesting_error(span: Optional[Span], path: Optional[str], formulas: Sequence[str] = ()) -> Diagnostic:
    """The E602 diagnostic: an expression nests more than :data:`MAX_NESTING` levels.

    ``formulas`` are the formulas being inlined there, outermost first (none:
    the expression nests that deeply as written).
    """
    if not formulas:
        return Diagnostic("E602", f"this expression is nested too deeply (more than {MAX_NESTING} levels)", span, path,
                          hint="split it into formulas or constant tables that nest less; a chain such as a + b + c, "
                               "a and b and c, or 'if ... else if ...' counts as one level however long")
    shown = list(formulas) if len(formulas) <= 6 else list(formulas[:3]) + ["..."] + list(formulas[-3:])
    return Diagnostic("E602", f"this expression is nested too deeply (more than {MAX_NESTING} levels) "
                              "once the formulas it uses are inlined", span, path,
                      notes=(f"formulas inlined one inside the other: {' -> '.join(shown)} ({len(formulas)} in all)",),
                      hint="a formula is inlined where it is used, so a chain of formulas nests as deeply as the "
                           "expression it spells out; shorten the chain, or compute the values in a constant table")


def _continues(parent, child) -> bool:
    """Whether ``child`` continues a chain of ``parent`` (so it adds no level)."""
    if isinstance(parent, ast.Binary) and isinstance(child, ast.Binary):
        ops = chain_class(parent.op)
        # Along the left operand only: a parenthesised right operand, a + (b + c), is nesting.
        return ops is not None and child.op in ops and child is parent.left
    if isinstance(parent, ast.Cond) and isinstance(child, ast.Cond):
        return child is parent.orelse
    if isinstance(parent, ast.Unary) and isinstance(child, ast.Unary):
        return child.op == parent.op
    return False


_FIELDS: dict = {}  # AST node class -> the names of its fields that may hold sub-nodes


def _children(node):
    """The sub-nodes of an AST node, a tuple (a mapping key) or a list, in field order."""
    if isinstance(node, (list, tuple)):
        return node
    names = _FIELDS.get(type(node))
    if names is None:
        names = ()
        if dataclasses.is_dataclass(node) and not isinstance(node, (type, Span)):
            names = tuple(f.name for f in dataclasses.fields(node) if f.name not in ("span", "text", "path"))
        _FIELDS[type(node)] = names
    return [getattr(node, name) for name in names]


def check_nesting(model: ast.Model) -> Optional[Diagnostic]:
    """E602 for the first declaration of ``model`` that nests more than :data:`MAX_NESTING` levels, else ``None``.

    Walks the AST with an explicit stack.  Every AST node and every tuple (a
    mapping's tuple key) is a level, except a node continuing a chain of its
    parent; lists (of arguments, entries, updates) are not.
    """
    for item in model.items:
        stack = [(item, 0, getattr(item, "span", None))]
        while stack:
            node, depth, span = stack.pop()
            if depth > MAX_NESTING:  # ``span``: the innermost expression still within the limit, holding ``node``
                return nesting_error(span, model.path)
            for child in reversed(_children(node)):  # reversed: the leftmost too-deep node is found first
                if child is None or isinstance(child, (str, int, float, bool, Span)):
                    continue
                if isinstance(child, list):
                    step = 0
                elif isinstance(child, tuple) or not _continues(node, child):
                    step = 1
                else:
                    step = 0
                stack.append((child, depth + step, getattr(node, "span", span)))
    return None
