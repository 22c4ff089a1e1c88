"""Constant folding: IR in, IR out, no resolver state.

:func:`fold` simplifies one node whose children are already folded.  The
resolver applies it to every node as it builds it, bottom-up, which is one
post-order folding pass over the expression.  A node whose operands are all
literals becomes a literal (evaluated by :func:`mdpdsl.evaluate.eval_const`);
``and``/``or`` drop their identities and collapse on an absorbing literal; an
``if`` with a literal condition becomes the chosen branch.
"""

from __future__ import annotations

from typing import Mapping, Optional

from .. import ir
from ..errors import Span
from ..evaluate import eval_const
from ..ir import BOOL, ERROR

__all__ = ["fold", "FoldFault"]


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
    if kids and all(isinstance(k, ir.Lit) for k in kids):
        return _evaluate(node, tables)
    return node


def _evaluate(node: ir.Node, tables) -> ir.Lit:
    value, fault = eval_const(node, tables)
    if fault is not None:
        raise FoldFault(fault.code, fault.message, node.span)
    kind = node.ty.kind
    if kind == "real":
        value = float(value)
    elif kind == "int" or kind == "enum":
        value = int(value)
    elif kind == "bool":
        value = bool(value)
    return ir.Lit(value, node.ty, node.span)
