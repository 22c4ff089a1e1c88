"""Declarations: the prescan of declared names, parameters and their overrides, sets, the discount.

Parameter overrides (``params=`` in Python, ``-p NAME=VALUE`` on the command line) are applied as each parameter is
resolved; those that name no parameter are reported once the parameters are
all known (:meth:`Declarations.check_unknown_overrides`).
"""

from __future__ import annotations

import math
import re

from .. import ast, ir
from ..errors import suggest
from ..ir import ERROR, Ty
from ..values import format_value
from .context import EMPTY_SCOPE, INT_MAX, Job


def parse_param_value(text, ty: Ty):
    """Convert a command-line parameter value to a parameter's type; raises ValueError."""
    if isinstance(text, bool):
        if ty.kind == "bool":
            return text
        raise ValueError
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        if ty.kind == "int":
            if float(text).is_integer() and abs(int(text)) <= INT_MAX:
                return int(text)
            raise ValueError
        if ty.kind == "real":
            return float(text)
        raise ValueError
    s = str(text).strip()
    if ty.kind == "bool":
        low = s.lower()
        if low in ("true", "1", "yes"):
            return True
        if low in ("false", "0", "no"):
            return False
        raise ValueError
    if ty.kind == "int":
        if re.fullmatch(r"[-+]?\d+", s) and abs(int(s)) <= INT_MAX:
            return int(s)
        raise ValueError
    if ty.kind == "real":
        return float(s)
    raise ValueError


class Declarations(Job):
    """Resolves the prescan, ``param``, ``set`` and ``discount`` items."""

    def prescan(self) -> None:
        """Note every declared name (for "used before its declaration"), report duplicates, register formulas."""
        names = self.ctx.names
        for item in self.ctx.model.items:
            name = getattr(item, "name", None)
            nspan = getattr(item, "name_span", None)
            if name is None or isinstance(item, (ast.ActionDecl, ast.RewardDecl)):
                continue
            if name in names.later:
                self.ctx.error("E201", f"'{name}' is declared twice", nspan,
                               notes=[f"first declared on line {names.later[name].line}"])
            else:
                names.later[name] = nspan
            if isinstance(item, ast.SetDecl) and isinstance(item.value, ast.SetLiteral):
                for el in item.value.items:
                    if isinstance(el, ast.Name) and el.ident not in names.later:
                        names.later[el.ident] = el.span
        for item in self.ctx.model.items:
            if isinstance(item, ast.Formula):
                names.declare(item.name, "formula", item, item.name_span)

    def param(self, item: ast.Param) -> None:
        ctx = self.ctx
        node = self.exprs.const_expr(item.expr, EMPTY_SCOPE, f"parameter '{item.name}'")
        if node.ty is ERROR:
            ctx.names.declare(item.name, "param", (0, ERROR), item.name_span)
            return
        if node.ty.kind not in ("int", "real", "bool"):
            ctx.error("E300", f"parameter '{item.name}' must be an int, real or bool, not {node.ty}", item.expr.span)
            ctx.names.broken.add(item.name)
            return
        value, ty = node.value, node.ty
        if item.name in ctx.overrides:
            raw = ctx.overrides.pop(item.name)
            try:
                value = parse_param_value(raw, ty)
            except (ValueError, OverflowError):
                ctx.error("E501", f"{ctx.spell_override(item.name, raw)}: '{raw}' is not a valid {ty.kind} value for parameter '{item.name}'",
                          item.name_span, hint=f"the default is {format_value(node.value)} ({ty.kind})")
                value = node.value
        ctx.params[item.name] = value
        ctx.param_types[item.name] = ty
        ctx.names.declare(item.name, "param", (value, ty), item.name_span)

    def check_unknown_overrides(self) -> None:
        """E500 for each override that no parameter used."""
        ctx = self.ctx
        for name, raw in ctx.overrides.items():
            known = list(ctx.params)
            hint = suggest(name, known)
            notes = [f"parameters of this model: {', '.join(known)}" if known else "this model declares no parameters"]
            ctx.error("E500", f"unknown parameter '{name}' ({ctx.spell_override(name, raw)})", ctx.model.name_span, hint=hint, notes=notes)
        ctx.overrides.clear()

    def set_decl(self, item: ast.SetDecl) -> None:
        ctx = self.ctx
        value = item.value
        if isinstance(value, ast.SetLiteral) and all(
                isinstance(e, ast.Name) and ctx.names.kind(e.ident) not in ("param", "element", "table", "scalar")
                for e in value.items):
            self.enumeration(item, value)
            return
        fs = self.exprs.set_expr(value, EMPTY_SCOPE, what=f"set '{item.name}'")
        if fs is None:
            ctx.names.broken.add(item.name)
            return
        fs = ir.FiniteSet(item.name, fs.kind, fs.elements, fs.lo, span=item.span, elem_ty=fs.elem_ty)
        if ctx.names.declare(item.name, "set", fs, item.name_span):
            ctx.sets[item.name] = fs

    def enumeration(self, item: ast.SetDecl, value: ast.SetLiteral) -> None:
        """``set S = {a, b, c}`` of new names: an enumeration, whose elements are declared too."""
        ctx = self.ctx
        labels = [e.ident for e in value.items]
        dup = {label for label in labels if labels.count(label) > 1}
        for d in sorted(dup):
            ctx.error("E201", f"element '{d}' appears twice in set '{item.name}'", value.span)
        fs = ir.FiniteSet(item.name, "enum", list(dict.fromkeys(labels)), span=item.span)
        if not ctx.names.declare(item.name, "set", fs, item.name_span):
            return
        ctx.sets[item.name] = fs
        for i, e in enumerate(value.items):
            if e.ident in dup and labels.index(e.ident) != i:
                continue
            ctx.names.declare(e.ident, "element", (item.name, labels.index(e.ident)), e.span)

    def discount(self, item: ast.Discount) -> float:
        node = self.exprs.const_expr(item.expr, EMPTY_SCOPE, "the discount")
        if node.ty is ERROR:
            return 1.0
        if not node.ty.numeric:
            self.ctx.error("E409", f"the discount must be a number, not {node.ty}", item.expr.span)
            return 1.0
        g = float(node.value)
        if not (0.0 < g <= 1.0) or math.isnan(g):
            self.ctx.error("E409", f"discount {format_value(node.value)} is outside (0, 1]", item.expr.span,
                           hint="use a discount factor 0 < γ <= 1, e.g. 0.95")
        return g
