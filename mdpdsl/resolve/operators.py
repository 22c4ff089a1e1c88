"""Operators: unary and binary arithmetic and logic, ``if``, comparisons, ``in`` and aggregates.

:class:`OperatorRules` is one of the rule groups of
:class:`~mdpdsl.resolve.expressions.ExpressionResolver`; it uses the
resolver's ``ctx``, ``node``, ``fold``, ``join_types``, ``set_expr``,
``binder_elements`` and ``action_ref``.
"""

from __future__ import annotations

from .. import ast, ir
from ..ir import BOOL, ERROR, INT, REAL
from .context import Scope, error_node


def flatten(e: ast.Binary, op: str) -> list:
    """The operands of a chain ``a op b op c ...`` (``and``/``or``), left to right."""
    out, stack = [], [e]
    while stack:
        x = stack.pop()
        if isinstance(x, ast.Binary) and x.op == op:
            stack.append(x.right)
            stack.append(x.left)
        else:
            out.append(x)
    return out


def sum_terms(terms: list, ty, span) -> ir.Node:
    """``t1 + t2 + ...`` with the literal terms added up into one (at the end)."""
    consts = [t for t in terms if isinstance(t, ir.Lit)]
    rest = [t for t in terms if not isinstance(t, ir.Lit)]
    total = sum(t.value for t in consts) if consts else 0
    acc = None
    for t in rest:
        acc = t if acc is None else ir.Bin("+", acc, t, ty, span)
    if acc is None:
        return ir.Lit(float(total) if ty.kind == "real" else int(total), ty, span)
    if total != 0:
        acc = ir.Bin("+", acc, ir.Lit(float(total) if ty.kind == "real" else int(total), ty), ty, span)
    return acc


class OperatorRules:
    """Resolution of operators, comparisons, membership and aggregates (a rule group of the expression resolver)."""

    def unary(self, e: ast.Unary, scope: Scope) -> ir.Node:
        x = self.node(e.operand, scope)
        if x.ty is ERROR:
            return x
        if e.op == "not":
            if x.ty.kind != "bool":
                self.ctx.error("E300", f"'not' needs a bool, not {x.ty}", e.operand.span)
                return error_node(e.span)
            return self.fold(ir.Un("not", x, BOOL, e.span))
        if not x.ty.numeric:
            self.ctx.error("E300", f"cannot negate {x.ty}", e.operand.span)
            return error_node(e.span)
        return self.fold(ir.Un("neg", x, x.ty, e.span))

    def cond(self, e: ast.Cond, scope: Scope) -> ir.Node:
        c = self.node(e.test, scope)
        a = self.node(e.then, scope)
        b = self.node(e.orelse, scope)
        if ERROR in (c.ty, a.ty, b.ty):
            return error_node(e.span)
        if c.ty.kind != "bool":
            self.ctx.error("E300", f"the condition of 'if' must be a bool, not {c.ty}", e.test.span)
            return error_node(e.span)
        ty = self.join_types(a.ty, b.ty, e.span)
        if ty is ERROR:
            return error_node(e.span)
        return self.fold(ir.If(c, a, b, ty, e.span))

    def binary(self, e: ast.Binary, scope: Scope) -> ir.Node:
        op = e.op
        if op in ("and", "or"):
            return self.junction(e, scope)
        a = self.node(e.left, scope)
        b = self.node(e.right, scope)
        if a.ty is ERROR or b.ty is ERROR:
            return error_node(e.span)
        for x, src in ((a, e.left), (b, e.right)):
            if not x.ty.numeric:
                hint = "use 'if c then 1 else 0' or 'count k in S: ...' to count bools" if x.ty.kind == "bool" else None
                self.ctx.error("E300", f"'{op}' needs numbers, not {x.ty}", src.span, hint=hint)
                return error_node(e.span)
        if op == "/":
            ty = REAL
        elif op == "^":
            ty = INT if (a.ty.kind == "int" and b.ty.kind == "int" and isinstance(b, ir.Lit) and b.value >= 0) else REAL
        else:
            ty = INT if (a.ty.kind == "int" and b.ty.kind == "int") else REAL
        return self.fold(ir.Bin(op, a, b, ty, e.span))

    def junction(self, e: ast.Binary, scope: Scope) -> ir.Node:
        """A chain of ``and`` (or of ``or``) as one n-ary node."""
        op = e.op
        items = []
        for side in flatten(e, op):
            x = self.node(side, scope)
            if x.ty is ERROR:
                return error_node(e.span)
            if x.ty.kind != "bool":
                self.ctx.error("E300", f"'{op}' needs bools, not {x.ty}", side.span,
                               hint="compare it with something, e.g. x > 0" if x.ty.numeric else None)
                return error_node(e.span)
            items.append(x)
        cls = ir.And if op == "and" else ir.Or
        return self.fold(cls(tuple(items), span=e.span))

    # ---------------------------------------------------------------- comparisons
    def compare(self, e: ast.Compare, scope: Scope) -> ir.Node:
        if isinstance(e.left, ast.Compare) or isinstance(e.right, ast.Compare):
            self.ctx.error("E301", "comparisons cannot be chained", e.span, hint="write 'a < b and b < c'")
            return error_node(e.span)
        if isinstance(e.left, ast.ActionVar) or isinstance(e.right, ast.ActionVar):
            return self.action_compare(e, scope)
        a = self.node(e.left, scope)
        b = self.node(e.right, scope)
        if a.ty is ERROR or b.ty is ERROR:
            return error_node(e.span)
        if e.op in ("==", "!="):
            ok = (a.ty.numeric and b.ty.numeric) or a.ty == b.ty
        else:
            ok = a.ty.numeric and b.ty.numeric
        if not ok:
            self.ctx.error("E300", f"cannot compare {a.ty} {e.op} {b.ty}", e.span)
            return error_node(e.span)
        return self.fold(ir.Cmp(e.op, a, b, span=e.span))

    def action_compare(self, e: ast.Compare, scope: Scope) -> ir.Node:
        """``action == NAME`` (or ``!=``), inside a reward."""
        other = e.right if isinstance(e.left, ast.ActionVar) else e.left
        error = self.ctx.error
        if not self.ctx.in_reward:
            error("E206", "'action' can only be used inside a reward", e.span)
            return error_node(e.span)
        if e.op not in ("==", "!="):
            error("E300", f"actions can only be compared with == or !=, not {e.op}", e.span)
            return error_node(e.span)
        if isinstance(other, ast.Name):
            ref = ast.ActionRef(other.ident, [], other.span)
        elif isinstance(other, ast.Index):
            ref = ast.ActionRef(other.name, other.args, other.span)
        else:
            error("E300", "compare 'action' with an action name", other.span)
            return error_node(e.span)
        aids = self.action_ref(ref, scope)
        if aids is None:
            return error_node(e.span)
        node = ir.ActionIs(frozenset(aids), span=e.span)
        return node if e.op == "==" else ir.Un("not", node, BOOL, e.span)

    # ---------------------------------------------------------------- membership
    def member(self, e: ast.Member, scope: Scope) -> ir.Node:
        items_ast = e.item.items if isinstance(e.item, ast.Tuple) else [e.item]
        items = [self.node(i, scope) for i in items_ast]
        if any(i.ty is ERROR for i in items):
            return error_node(e.span)
        if isinstance(e.container, ast.SetLiteral):
            return self.member_of_literal(e, items, scope)
        fs = self.set_expr(e.container, scope, what="the right of 'in'")
        if fs is None:
            return error_node(e.span)
        if len(items) != 1:
            self.ctx.error("E300", "a tuple can only be tested against a literal set of tuples", e.span)
            return error_node(e.span)
        x = items[0]
        if fs.kind == "enum":
            if not (x.ty.kind == "enum" and x.ty.enum == fs.name):
                self.ctx.error("E300", f"{x.ty} is never an element of '{fs.name}'", e.span)
                return error_node(e.span)
            return ir.Lit(True, BOOL, e.span)
        if fs.kind == "range":
            if not x.ty.numeric:
                self.ctx.error("E300", f"cannot test {x.ty} against an integer range", e.span)
                return error_node(e.span)
            return self.fold(ir.InRange(x, fs.lo, fs.lo + fs.size - 1, span=e.span))
        return self.fold(ir.InValues((x,), frozenset((v,) for v in fs.elements), span=e.span))

    def member_of_literal(self, e: ast.Member, items: list, scope: Scope) -> ir.Node:
        """``item in {a, b, ...}`` (or a tuple in a set of tuples), whose elements may depend on the state."""
        elems = []
        for el in e.container.items:
            parts_ast = el.items if isinstance(el, ast.Tuple) else [el]
            if len(parts_ast) != len(items):
                self.ctx.error("E300", f"'{self.ctx.snippet(el.span)}' has {len(parts_ast)} part(s); the left of 'in' has {len(items)}", el.span)
                return error_node(e.span)
            parts = [self.node(p, scope) for p in parts_ast]
            if any(p.ty is ERROR for p in parts):
                return error_node(e.span)
            for p, it, src in zip(parts, items, parts_ast, strict=True):
                if not ((p.ty.numeric and it.ty.numeric) or p.ty == it.ty):
                    self.ctx.error("E300", f"cannot compare {it.ty} with {p.ty}", src.span)
                    return error_node(e.span)
            elems.append(parts)
        if all(isinstance(p, ir.Lit) for parts in elems for p in parts):
            members = frozenset(tuple(p.value for p in parts) for parts in elems)
            return self.fold(ir.InValues(tuple(items), members, span=e.span))
        ors = []
        for parts in elems:
            eqs = [self.fold(ir.Cmp("==", it, p, span=e.span)) for it, p in zip(items, parts, strict=True)]
            ors.append(self.fold(ir.And(tuple(eqs), span=e.span)) if len(eqs) > 1 else eqs[0])
        return self.fold(ir.Or(tuple(ors), span=e.span)) if ors else ir.Lit(False, BOOL, e.span)

    # ---------------------------------------------------------------- aggregates
    def aggregate(self, e: ast.Aggregate, scope: Scope) -> ir.Node:
        bound = self.binder_elements(ast.Binder(e.var, e.domain, e.domain.span), scope)
        if bound is None:
            return error_node(e.span)
        bodies = []
        for _label, lit in bound.elements:
            b = self.node(e.body, scope.child({e.var: lit}))
            if b.ty is ERROR:
                return error_node(e.span)
            bodies.append(b)
        if e.kind in ("exists", "forall", "count"):
            return self.logical_aggregate(e, bodies)
        kind = e.kind
        for b in bodies:
            if not b.ty.numeric:
                self.ctx.error("E300", f"the body of '{kind}' must be a number, not {b.ty}", e.body.span)
                return error_node(e.span)
        ty = REAL if any(b.ty.kind == "real" for b in bodies) else INT
        if kind == "sum":
            return sum_terms(bodies, ty, e.span)
        if not bodies:
            self.ctx.error("E411", f"'{kind}' over an empty set", e.span)
            return error_node(e.span)
        return self.fold(ir.Fn(kind, tuple(bodies), ty, e.span))

    def logical_aggregate(self, e: ast.Aggregate, bodies: list) -> ir.Node:
        """``exists``, ``forall`` and ``count`` over the expanded bodies."""
        kind = e.kind
        for b in bodies:
            if b.ty.kind != "bool":
                self.ctx.error("E300", f"the body of '{kind}' must be a bool, not {b.ty}", e.body.span)
                return error_node(e.span)
        if kind == "exists":
            return self.fold(ir.Or(tuple(bodies), span=e.span))
        if kind == "forall":
            return self.fold(ir.And(tuple(bodies), span=e.span))
        terms = [self.fold(ir.If(b, ir.Lit(1, INT), ir.Lit(0, INT), INT, e.span)) for b in bodies]
        return sum_terms(terms, INT, e.span)
