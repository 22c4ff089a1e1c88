"""Set expressions: a set's name, ``lo..hi`` and ``{...}`` to constant :class:`~mdpdsl.ir.FiniteSet` values.

Also the expansion of binders (``[t in targets]``, ``for``, aggregates) into
their elements.  :class:`SetRules` is one of the rule groups of
:class:`~mdpdsl.resolve.expressions.ExpressionResolver`; it uses the
resolver's ``ctx``, ``const_expr`` and ``entries``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from .. import ast, ir
from ..ir import ERROR, INT
from ..values import format_value
from .context import EMPTY_SCOPE, RANGE_LIMIT, UNROLL_LIMIT, Member, Scope


@dataclass(frozen=True)
class Bound:
    """What a binder ranges over: its set, and ``(label, IR literal)`` for each element in set order."""

    domain: ir.FiniteSet
    elements: list


@dataclass(frozen=True)
class Family:
    """The members of a declaration with an optional binder, and its index set's name (``None``: no binder or an unnamed set)."""

    members: list[Member]
    index_set: Optional[str]


class SetRules:
    """Resolution of set expressions and binders (a rule group of the expression resolver)."""

    def set_expr(self, s, scope: Scope, what: str, allow_single=False) -> Optional[ir.FiniteSet]:
        """The constant set ``s`` denotes, or ``None`` (reported).

        ``allow_single``: a lone value ``v`` is the set ``{v}`` (``init`` takes one);
        otherwise a lone expression must name a set.
        """
        if isinstance(s, ast.SetNamed):
            return self.named_set(s, scope, what, allow_single)
        if isinstance(s, ast.SetRange):
            return self.range_set(s, scope)
        return self.literal_set(s, scope)

    def named_set(self, s: ast.SetNamed, scope: Scope, what: str, allow_single: bool) -> Optional[ir.FiniteSet]:
        e = s.expr
        entries = self.entries
        if isinstance(e, ast.Name) and scope.get(e.ident) is None and e.ident in entries and entries[e.ident][0] == "set":
            return entries[e.ident][1]
        if not allow_single:
            if isinstance(e, ast.Name) and e.ident not in entries and scope.get(e.ident) is None:
                self.ctx.names.unknown(e.ident, e.span, kinds=("set",))
            else:
                self.ctx.error("E204", f"{what} must be a set (a set's name, lo..hi, or {{...}})", s.span)
            return None
        node = self.const_expr(e, scope, what)
        if node.ty is ERROR:
            return None
        return ir.FiniteSet("", "values", [node.value], span=s.span, elem_ty=node.ty)

    def range_set(self, s: ast.SetRange, scope: Scope) -> Optional[ir.FiniteSet]:
        lo = self.const_expr(s.lo, scope, "the lower end of a range")
        hi = self.const_expr(s.hi, scope, "the upper end of a range")
        if lo.ty is ERROR or hi.ty is ERROR:
            return None
        error = self.ctx.error
        if lo.ty.kind != "int" or hi.ty.kind != "int":
            error("E300", f"range bounds must be integers, not {lo.ty} .. {hi.ty}", s.span)
            return None
        a, b = int(lo.value), int(hi.value)
        if b < a:
            error("E411", f"empty range {a}..{b}", s.span, hint="the upper end must be at least the lower end")
            return None
        if b - a + 1 > RANGE_LIMIT:
            error("E600", f"range {a}..{b} is too large ({b - a + 1:,} elements; at most {RANGE_LIMIT:,})", s.span)
            return None
        return ir.FiniteSet("", "range", list(range(a, b + 1)), lo=a, span=s.span)

    def literal_set(self, s: ast.SetLiteral, scope: Scope) -> Optional[ir.FiniteSet]:
        items = []
        for e in s.items:
            node = self.const_expr(e, scope, "an element of a set literal")
            if node.ty is ERROR:
                return None
            items.append((node.value, node.ty))
        tys = {t for _, t in items}
        if len(tys) > 1 and not all(t.numeric for t in tys):
            self.ctx.error("E300", "set literal mixes elements of different types", s.span)
            return None
        vals = list(dict.fromkeys(v for v, _ in items))
        return ir.FiniteSet("", "values", vals, span=s.span, elem_ty=items[0][1] if items else INT)

    def binder_elements(self, binder: ast.Binder, scope: Scope) -> Optional[Bound]:
        """What ``binder`` ranges over; ``None`` (reported) if its domain fails or is too large to expand."""
        fs = self.set_expr(binder.domain, scope, what=f"the domain of '{binder.var}'")
        if fs is None:
            return None
        if fs.size > UNROLL_LIMIT:
            self.ctx.error("E600", f"'{binder.var}' ranges over {fs.size:,} elements; families, 'for' and aggregates are expanded, so at most {UNROLL_LIMIT:,}", binder.domain.span)
            return None
        return Bound(fs, self.set_members(fs, binder.span))

    def set_members(self, fs: ir.FiniteSet, span) -> list:
        """``[(label, IR literal)]`` for the elements of ``fs``."""
        if fs.kind == "enum":
            ty = ir.enum_ty(fs.name)
            return [(label, ir.Lit(i, ty, span)) for i, label in enumerate(fs.elements)]
        if fs.kind == "range":
            return [(str(v), ir.Lit(int(v), INT, span)) for v in fs.elements]
        ty = fs.elem_ty if fs.elem_ty is not None else INT
        out = []
        for v in fs.elements:
            label = self.ctx.sets[ty.enum].elements[v] if ty.kind == "enum" else format_value(v)
            out.append((label, ir.Lit(v, ty, span)))
        return out

    def family_members(self, binder: Optional[ast.Binder]) -> Optional[Family]:
        """The members of a top-level declaration with an optional binder; ``None`` (reported) if the binder fails."""
        if binder is None:
            return Family([Member((), (), EMPTY_SCOPE)], None)
        bound = self.binder_elements(binder, EMPTY_SCOPE)
        if bound is None:
            return None
        members = [Member((label,), (lit.value,), Scope({binder.var: lit})) for label, lit in bound.elements]
        return Family(members, bound.domain.name or None)
