"""Names in expressions: parameters, constants, state, table lookups, family members, formulas, builtins, actions.

:class:`ReferenceRules` is one of the rule groups of
:class:`~mdpdsl.resolve.expressions.ExpressionResolver`; it uses the
resolver's ``ctx``, ``entries``, ``node`` and ``fold``.
"""

from __future__ import annotations

from typing import Optional

from .. import ast, ir
from ..errors import suggest
from ..ir import ERROR, INT, REAL
from ..values import format_value
from .context import Abort, Scope, error_node
from .names import BUILTINS, kind_name

# Result types of the one-argument builtins other than abs (which keeps its argument's type).
_BUILTIN_TYPES = {"sqrt": REAL, "floor": INT, "ceil": INT, "round": INT, "real": REAL}


class ReferenceRules:
    """Resolution of names, indexing and calls (a rule group of the expression resolver)."""

    def name(self, e: ast.Name, scope: Scope) -> ir.Node:
        local = scope.get(e.ident)
        if local is not None:
            return local
        entry = self.entries.get(e.ident)
        if entry is None:
            self.ctx.names.unknown(e.ident, e.span)
            return error_node(e.span)
        kind, payload = entry
        if kind == "param" or kind == "scalar":
            value, ty = payload
            if ty is ERROR:
                return error_node(e.span)
            return ir.Lit(value, ty, e.span)
        if kind == "element":
            set_name, ordinal = payload
            return ir.Lit(ordinal, ir.enum_ty(set_name), e.span)
        if kind == "state":
            if not self.ctx.allow_state:
                self.ctx.error("E300", f"'{e.ident}' is a state component; this value must be known when compiling", e.span)
                return error_node(e.span)
            comp = self.ctx.components[payload]
            return ir.Comp(comp.cid, comp.ty, e.span)
        if kind == "formula":
            return self.expand_formula(payload, [], e.span)
        return self.misused_name(e, kind)

    def misused_name(self, e: ast.Name, kind: str) -> ir.Node:
        """A family, table or set used as a plain value."""
        if kind == "family":
            self.ctx.error("E202", f"'{e.ident}' is a state family; index it, as in {e.ident}[k]", e.span)
        elif kind == "table":
            self.ctx.error("E202", f"'{e.ident}' is a table; index it, as in {e.ident}[...]", e.span)
        elif kind == "set":
            self.ctx.error("E300", f"'{e.ident}' is a set, not a value", e.span,
                           hint=f"write 'k in {e.ident}' for membership, or 'sum k in {e.ident}: ...'")
        else:  # pragma: no cover - every kind is handled
            raise TypeError(kind)
        return error_node(e.span)

    # ---------------------------------------------------------------- name[...]
    def index(self, e: ast.Index, scope: Scope) -> ir.Node:
        entry = self.entries.get(e.name)
        if entry is None:
            self.ctx.names.unknown(e.name, e.name_span)
            return error_node(e.span)
        kind, payload = entry
        args = [self.node(a, scope) for a in e.args]
        if any(a.ty is ERROR for a in args):
            return error_node(e.span)
        if kind == "table":
            if payload is None:
                return error_node(e.span)
            return self.table_lookup(e, payload, args)
        if kind == "family":
            return self.family_member(e, payload, args)
        if kind == "formula":
            self.ctx.error("E202", f"formula '{e.name}' is called with (...), not [...]", e.span)
            return error_node(e.span)
        self.ctx.error("E202", f"'{e.name}' is a {kind_name(kind)}, it cannot be indexed", e.span)
        return error_node(e.span)

    def table_lookup(self, e: ast.Index, table: ir.Table, args: list) -> ir.Node:
        error = self.ctx.error
        if len(args) != len(table.domains):
            error("E202", f"table '{e.name}' takes {len(table.domains)} index(es), got {len(args)}", e.span)
            return error_node(e.span)
        for a, dom, src in zip(args, table.domains, e.args, strict=True):
            if dom.kind == "enum" and not (a.ty.kind == "enum" and a.ty.enum == dom.name):
                error("E300", f"table '{e.name}' is indexed by elements of '{dom.name}', not {a.ty}", src.span)
                return error_node(e.span)
            if dom.kind == "range" and a.ty.kind != "int":
                error("E300", f"table '{e.name}' is indexed by integers here, not {a.ty}", src.span)
                return error_node(e.span)
        if not all(isinstance(a, ir.Lit) for a in args):
            return ir.Lookup(e.name, tuple(args), table.ty, e.span)
        pos = []
        for a, dom, src in zip(args, table.domains, e.args, strict=True):
            p = dom.position(a.value)
            if not 0 <= p < dom.size:
                error("E406", f"index {format_value(a.value)} is out of range for table '{e.name}' ({dom.lo}..{dom.lo + dom.size - 1})", src.span)
                return error_node(e.span)
            pos.append(p)
        return ir.Lit(table.array[tuple(pos)].item(), table.ty, e.span)

    def family_member(self, e: ast.Index, payload, args: list) -> ir.Node:
        cids, fs, _ty = payload
        ctx = self.ctx
        if len(args) != 1:
            ctx.error("E202", f"state family '{e.name}' takes one index, got {len(args)}", e.span)
            return error_node(e.span)
        if not ctx.allow_state:
            ctx.error("E300", f"'{e.name}' is a state family; this value must be known when compiling", e.span)
            return error_node(e.span)
        a = args[0]
        if isinstance(a, ir.Lit):
            pos = self.family_position(e.name, fs, a, e.args[0].span)
            if pos is None:
                return error_node(e.span)
            comp = ctx.components[cids[pos]]
            return ir.Comp(comp.cid, comp.ty, e.span)
        if fs.kind == "enum" and not (a.ty.kind == "enum" and a.ty.enum == fs.name):
            ctx.error("E300", f"'{e.name}' is indexed by elements of '{fs.name}', not {a.ty}", e.args[0].span)
            return error_node(e.span)
        options = tuple(ir.Comp(c, ctx.components[c].ty) for c in cids)
        return ir.Select(options, tuple(fs.values()), a, options[0].ty, e.span)

    def family_position(self, fam: str, fs: ir.FiniteSet, idx: ir.Lit, span) -> Optional[int]:
        """The position in family ``fam`` (indexed by ``fs``) of the member ``idx`` names; ``None`` (reported) if none."""
        if fs.kind == "enum":
            if idx.ty.kind != "enum" or idx.ty.enum != fs.name:
                self.ctx.error("E300", f"'{fam}' is indexed by elements of '{fs.name}', not {idx.ty}", span)
                return None
            return int(idx.value)
        vals = fs.values()
        if idx.value not in vals or isinstance(idx.value, bool):
            self.ctx.error("E406", f"index {format_value(idx.value)} is outside the members of '{fam}'", span)
            return None
        return vals.index(idx.value)

    # ---------------------------------------------------------------- name(...)
    def call(self, e: ast.Call, scope: Scope) -> ir.Node:
        entries = self.entries
        if e.fn in BUILTINS and (e.fn not in entries or entries[e.fn][0] != "formula"):
            args = [self.node(a, scope) for a in e.args]
            if any(a.ty is ERROR for a in args):
                return error_node(e.span)
            return self.builtin(e, args)
        entry = entries.get(e.fn)
        if entry is None:
            self.ctx.names.unknown(e.fn, e.fn_span, kinds=("formula",))
            return error_node(e.span)
        kind, payload = entry
        if kind != "formula":
            self.ctx.error("E202", f"'{e.fn}' is a {kind_name(kind)}, not a formula; it cannot be called",
                           e.fn_span, hint=f"write {e.fn}[...] to index it" if kind in ("table", "family") else None)
            return error_node(e.span)
        args = [self.node(a, scope) for a in e.args]
        if any(a.ty is ERROR for a in args):
            return error_node(e.span)
        return self.expand_formula(payload, args, e.span)

    def expand_formula(self, f: ast.Formula, args: list, span) -> ir.Node:
        """Inline formula ``f`` with its parameters bound to the resolved ``args``."""
        ctx = self.ctx
        if len(args) != len(f.params):
            ctx.error("E202", f"formula '{f.name}' takes {len(f.params)} argument(s), got {len(args)}", span,
                      notes=[f"declared on line {f.span.line}: formula {f.name}({', '.join(f.params)})"])
            return error_node(span)
        stack = ctx.formula_stack
        if f.name in stack:
            chain = " -> ".join(stack[stack.index(f.name):] + [f.name])
            ctx.error("E203", f"formula '{f.name}' refers to itself ({chain})", f.name_span)
            raise Abort
        stack.append(f.name)
        try:
            return self.node(f.body, Scope(dict(zip(f.params, args, strict=True))))
        finally:
            stack.pop()

    def builtin(self, e: ast.Call, args: list) -> ir.Node:
        fn = e.fn
        error = self.ctx.error
        if fn in ("min", "max"):
            if not args:
                error("E202", f"{fn}() needs at least one argument", e.span)
                return error_node(e.span)
            ty = args[0].ty
            for a, src in zip(args, e.args, strict=True):
                if not a.ty.numeric:
                    error("E300", f"{fn}() takes numbers, not {a.ty}", src.span)
                    return error_node(e.span)
                ty = REAL if (ty.kind == "real" or a.ty.kind == "real") else INT
            return self.fold(ir.Fn(fn, tuple(args), ty, e.span))
        if len(args) != 1:
            error("E202", f"{fn}() takes one argument, got {len(args)}", e.span)
            return error_node(e.span)
        a = args[0]
        if not a.ty.numeric:
            error("E300", f"{fn}() takes a number, not {a.ty}", e.args[0].span)
            return error_node(e.span)
        ty = a.ty if fn == "abs" else _BUILTIN_TYPES[fn]
        return self.fold(ir.Fn(fn, (a,), ty, e.span))

    # ---------------------------------------------------------------- actions
    def action_ref(self, ref: ast.ActionRef, scope: Scope) -> Optional[set]:
        """The action ids an action reference (``go`` or ``go[t]``) names; ``None`` (reported) if none."""
        ctx = self.ctx
        aids = ctx.action_names.get(ref.name)
        if aids is None:
            ctx.error("E200", f"unknown action '{ref.name}'", ref.span, hint=suggest(ref.name, ctx.action_names))
            return None
        if not ref.args:
            return set(aids)
        if len(ref.args) != 1:
            ctx.error("E202", f"action family '{ref.name}' takes one index", ref.span)
            return None
        idx = self.expr(ref.args[0], scope)
        if idx.ty is ERROR:
            return None
        if not isinstance(idx, ir.Lit):
            ctx.error("E300", "the action must be known when compiling", ref.args[0].span)
            return None
        for aid in aids:
            if ctx.actions[aid].index_value and ctx.actions[aid].index_value[0] == idx.value:
                return {aid}
        ctx.error("E406", f"'{ref.name}' has no member {format_value(idx.value)}", ref.span)
        return None
