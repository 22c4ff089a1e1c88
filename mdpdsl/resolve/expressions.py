"""Expressions: AST expressions to typed, constant-folded IR.

:class:`ExpressionResolver` dispatches on the kind of expression; its rules
come in groups: names, lookups and calls (:mod:`.references`), operators,
comparisons, membership and aggregates (:mod:`.operators`), and set
expressions and binders (:mod:`.sets`).  Every node is folded as it is built
(:func:`mdpdsl.resolve.folding.fold`), so a constant expression comes out as
one :class:`~mdpdsl.ir.Lit`.  A failed expression is reported once and comes
out as a node of the error type, which suppresses follow-on errors.
"""

from __future__ import annotations

from .. import ast, ir
from ..ir import BOOL, ERROR, INT, REAL, Ty
from . import folding
from .context import INT_MAX, ResolveContext, Scope, error_node
from .operators import OperatorRules
from .references import ReferenceRules
from .sets import SetRules


class ExpressionResolver(ReferenceRules, OperatorRules, SetRules):
    """Resolves expressions for one resolver run (the rule groups are its base classes).

    Parameters
    ----------
    ctx:
        The run's context: names, tables and components resolved so far, flags, diagnostics.
    """

    def __init__(self, ctx: ResolveContext):
        self.ctx = ctx
        self.entries = ctx.names.entries  # the registry's dict itself: expressions read it very often
        self.rules = {
            ast.IntLit: self.int_lit, ast.RealLit: self.real_lit, ast.BoolLit: self.bool_lit, ast.Name: self.name,
            ast.Index: self.index, ast.Call: self.call, ast.Unary: self.unary, ast.Binary: self.binary,
            ast.Compare: self.compare, ast.Member: self.member, ast.Cond: self.cond, ast.Aggregate: self.aggregate,
            ast.Tuple: self.tuple_expr, ast.ActionVar: self.action_var,
        }

    # ---------------------------------------------------------------- entry points
    def expr(self, e, scope: Scope, allow_state: bool = True) -> ir.Node:
        """Resolve ``e``; with ``allow_state=False`` it must not read the state."""
        ctx = self.ctx
        saved = ctx.allow_state
        ctx.allow_state = allow_state
        try:
            return self.node(e, scope)
        finally:
            ctx.allow_state = saved

    def const_expr(self, e, scope: Scope, what: str) -> ir.Node:
        """Resolve ``e`` to a literal (``what`` names it in the diagnostic if it is not constant)."""
        node = self.expr(e, scope, allow_state=False)
        if node.ty is ERROR:
            return node
        if not isinstance(node, ir.Lit):
            self.ctx.error("E300", f"{what} must be known when compiling (it may not depend on the state)", e.span)
            return error_node(e.span)
        return node

    def bool_expr(self, e, scope: Scope, what: str) -> ir.Node:
        """Resolve ``e``, which must be a bool (``what`` names it in the diagnostic)."""
        node = self.expr(e, scope)
        if node.ty is not ERROR and node.ty.kind != "bool":
            self.ctx.error("E300", f"{what} must be a bool, not {node.ty}", e.span)
            return error_node(e.span)
        return node

    def node(self, e, scope: Scope) -> ir.Node:
        """Resolve one expression node in the current flags (the rules recurse through here)."""
        self.ctx.count_node(e.span)
        rule = self.rules.get(type(e))
        if rule is None:  # pragma: no cover - the parser produces no other expressions
            raise TypeError(e)
        return rule(e, scope)

    def fold(self, node: ir.Node) -> ir.Node:
        """:func:`~mdpdsl.resolve.folding.fold` ``node``, reporting a fault (e.g. a constant division by zero)."""
        try:
            return folding.fold(node, self.ctx.tables)
        except folding.FoldFault as fault:
            self.ctx.error(fault.code, fault.message, fault.span)
            return error_node(fault.span)

    def join_types(self, a: Ty, b: Ty, span) -> Ty:
        """The type of a value that is ``a`` or ``b`` (``if``, table entries); E300 if there is none."""
        if a is ERROR or b is ERROR:
            return ERROR
        if a == b:
            return a
        if a.numeric and b.numeric:
            return REAL
        self.ctx.error("E300", f"mismatched types {a} and {b} (both must be numbers, or of the same type)", span)
        return ERROR

    # ---------------------------------------------------------------- literals and misplaced constructs
    def int_lit(self, e: ast.IntLit, scope: Scope) -> ir.Node:
        if e.value > INT_MAX:
            self.ctx.error("E407", f"integer {e.value} is too large (integers are 64-bit: at most {INT_MAX})", e.span)
            return error_node(e.span)
        return ir.Lit(e.value, INT, e.span)

    def real_lit(self, e: ast.RealLit, scope: Scope) -> ir.Node:
        return ir.Lit(e.value, REAL, e.span)

    def bool_lit(self, e: ast.BoolLit, scope: Scope) -> ir.Node:
        return ir.Lit(e.value, BOOL, e.span)

    def tuple_expr(self, e: ast.Tuple, scope: Scope) -> ir.Node:
        self.ctx.error("E300", "a tuple can only appear on the left of 'in', as in (x, y) in {(1, 2)}", e.span)
        return error_node(e.span)

    def action_var(self, e: ast.ActionVar, scope: Scope) -> ir.Node:
        self.ctx.error("E206", "'action' can only be compared with an action name (action == NAME), inside a reward", e.span)
        return error_node(e.span)
