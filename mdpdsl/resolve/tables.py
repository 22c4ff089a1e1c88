"""Constants and constant tables: ``const`` from a value, a mapping, an array literal, a data file or an expression.

A table's value is computed once here, as a numpy array over its index
domains; expressions then read it with :class:`~mdpdsl.ir.Lookup` (or as a
literal when the indices are constant).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .. import ast, ir
from ..errors import suggest
from ..evaluate import Evaluator
from ..ir import ERROR, INT, Ty
from ..values import format_value
from .context import EMPTY_SCOPE, Abort, Job, ResolveContext, Scope
from .datafiles import DataFileLoader, TableData


def dtype_for(ty: Ty):
    """The numpy dtype of a table holding values of type ``ty``."""
    if ty.kind == "bool":
        return np.bool_
    if ty.kind == "real":
        return np.float64
    return np.int64


class TableBuilder(Job):
    """Resolves ``const`` declarations, scalar and tabular."""

    def __init__(self, ctx: ResolveContext, exprs):
        super().__init__(ctx, exprs)
        self.files = DataFileLoader(ctx, exprs)

    def const_decl(self, item: ast.ConstDecl) -> None:
        if not item.domains:
            self.scalar(item)
            return
        ctx = self.ctx
        domains = self.index_domains(item)
        if domains is None:
            ctx.names.broken.add(item.name)
            return
        shape = tuple(d.size for d in domains)
        value = item.value
        if isinstance(value, ast.Mapping):
            data = self.from_mapping(item, domains, value)
        elif isinstance(value, ast.ArrayLit):
            data = self.from_array(item, shape, value)
        elif isinstance(value, ast.Load):
            data = self.files.load(item, shape, value)
        else:
            data = self.from_expr(item, domains, [var for var, _ in item.domains], value)
        if data is None:
            ctx.names.declare(item.name, "table", None, item.name_span)
            return
        table = ir.Table(item.name, domains, data.array, data.ty, item.span)
        if ctx.names.declare(item.name, "table", table, item.name_span):
            ctx.tables[item.name] = table

    def scalar(self, item: ast.ConstDecl) -> None:
        """``const NAME = value`` (no index domain)."""
        ctx = self.ctx
        if isinstance(item.value, (ast.Mapping, ast.ArrayLit, ast.Load)):
            ctx.error("E503", f"constant '{item.name}' has a table value but no index domain", item.span,
                      hint=f"declare its index sets, e.g. const {item.name}[targets] = ...")
            ctx.names.broken.add(item.name)
            return
        node = self.exprs.const_expr(item.value, EMPTY_SCOPE, f"constant '{item.name}'")
        if node.ty is ERROR:
            ctx.names.declare(item.name, "scalar", (0, ERROR), item.name_span)
            return
        ctx.names.declare(item.name, "scalar", (node.value, node.ty), item.name_span)

    def index_domains(self, item: ast.ConstDecl) -> Optional[list[ir.FiniteSet]]:
        """The table's index sets (named sets or ranges); ``None`` (reported) if one fails."""
        domains = []
        for _var, dom in item.domains:
            fs = self.exprs.set_expr(dom, EMPTY_SCOPE, what=f"an index domain of '{item.name}'")
            if fs is None:
                return None
            if fs.kind == "values":
                self.ctx.error("E204", "table index domains must be named sets or integer ranges", dom.span)
                return None
            domains.append(fs)
        return domains

    # ---------------------------------------------------------------- mappings
    def key_position(self, key, dom: ir.FiniteSet, span) -> Optional[int]:
        """The position in ``dom`` of one part of a mapping key; ``None`` (reported) if it is not an element."""
        ctx = self.ctx
        if dom.kind == "enum":
            if not isinstance(key, str) or key not in dom.elements:
                ctx.error("E504", f"'{format_value(key)}' is not an element of '{dom.name}'", span,
                          hint=suggest(str(key), dom.elements) if isinstance(key, str) else None)
                return None
            return dom.elements.index(key)
        if isinstance(key, str):
            kind, payload = ctx.names.get(key) or (None, None)
            if kind in ("param", "scalar") and isinstance(payload[0], int):
                key = payload[0]
            else:
                ctx.error("E504", f"key '{key}' is not an integer of {dom.lo}..{dom.lo + dom.size - 1}", span)
                return None
        pos = int(key) - dom.lo
        if not 0 <= pos < dom.size:
            ctx.error("E504", f"key {key} is outside {dom.lo}..{dom.lo + dom.size - 1}", span)
            return None
        return pos

    def from_mapping(self, item: ast.ConstDecl, domains: list, mapping: ast.Mapping) -> Optional[TableData]:
        """``{key: value, ...}``: every element of the index domains needs exactly one entry."""
        ctx = self.ctx
        values, seen = {}, set()
        ty, ok = None, True
        for entry in mapping.entries:
            key = entry.key if isinstance(entry.key, tuple) else (entry.key,)
            if len(key) != len(domains):
                ctx.error("E504", f"key {entry.key!r} has {len(key)} part(s); '{item.name}' has {len(domains)} index domain(s)", entry.span)
                ok = False
                continue
            pos = tuple(self.key_position(k, d, entry.span) for k, d in zip(key, domains, strict=True))
            if any(p is None for p in pos):
                ok = False
                continue
            if pos in seen:
                ctx.error("E504", f"duplicate entry for {format_value(entry.key)} in '{item.name}'", entry.span)
                ok = False
                continue
            seen.add(pos)
            node = self.exprs.const_expr(entry.value, EMPTY_SCOPE, f"an entry of '{item.name}'")
            if node.ty is ERROR:
                ok = False
                continue
            ty = self.exprs.join_types(ty, node.ty, entry.value.span) if ty is not None else node.ty
            values[pos] = node.value
        if not ok or ty is None or ty is ERROR:
            return None
        return self.complete_mapping(item, domains, mapping, values, ty)

    def complete_mapping(self, item, domains: list, mapping: ast.Mapping, values: dict, ty: Ty) -> Optional[TableData]:
        shape = tuple(d.size for d in domains)
        missing = [p for p in np.ndindex(*shape) if p not in values]
        if missing:
            labels = [", ".join(d.label(d.values()[i]) for d, i in zip(domains, p, strict=True)) for p in missing[:5]]
            more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
            self.ctx.error("E504", f"'{item.name}' has no entry for {'; '.join(labels)}{more}", mapping.span,
                           hint="every element of the index domain needs a value")
            return None
        array = np.empty(shape, dtype=dtype_for(ty))
        for p, v in values.items():
            array[p] = v
        return TableData(array, ty)

    # ---------------------------------------------------------------- array literals
    def from_array(self, item: ast.ConstDecl, shape: tuple, arr: ast.ArrayLit) -> Optional[TableData]:
        """``[[...], ...]``: nested array literals of exactly the index domains' shape."""
        flat, dims = [], []

        def walk(node, depth):
            if isinstance(node, ast.ArrayLit):
                if len(dims) <= depth:
                    dims.append(len(node.items))
                elif dims[depth] != len(node.items):
                    self.ctx.error("E503", f"ragged array literal for '{item.name}'", node.span)
                    raise Abort
                for x in node.items:
                    walk(x, depth + 1)
            else:
                flat.append(node)

        try:
            walk(arr, 0)
        except Abort:
            return None
        if tuple(dims) != shape:
            self.ctx.error("E503", f"array literal for '{item.name}' has shape {tuple(dims)}, its index domains give {shape}", arr.span)
            return None
        ty, vals = None, []
        for node in flat:
            n = self.exprs.const_expr(node, EMPTY_SCOPE, f"an element of '{item.name}'")
            if n.ty is ERROR:
                return None
            ty = self.exprs.join_types(ty, n.ty, node.span) if ty is not None else n.ty
            vals.append(n.value)
        if ty is ERROR:
            return None
        return TableData(np.array(vals, dtype=dtype_for(ty)).reshape(shape), ty)

    # ---------------------------------------------------------------- expressions over the index
    def from_expr(self, item: ast.ConstDecl, domains: list, binders: list, value) -> Optional[TableData]:
        """``const T[i in I, j in J] = expr``: the expression evaluated over the whole index grid at once."""
        scope_names = {}
        for axis, (var, dom) in enumerate(zip(binders, domains, strict=True)):
            if var is not None:
                # Axis k is read as the pseudo-component -(k + 1), which the evaluator broadcasts along axis k.
                scope_names[var] = ir.Comp(-(axis + 1), dom.ty if dom.kind == "enum" else INT)
        node = self.exprs.expr(value, Scope(scope_names), allow_state=False)
        if node.ty is ERROR:
            return None
        if node.ty.kind not in ("int", "real", "bool"):
            self.ctx.error("E300", f"table '{item.name}' must hold numbers or bools, not {node.ty}", value.span)
            return None
        shape = tuple(d.size for d in domains)
        nd = len(domains)

        def axis_values(cid):
            axis = -cid - 1
            dom = domains[axis]
            vals = np.asarray(dom.values(), dtype=np.int64)
            sh = [1] * nd
            sh[axis] = dom.size
            return vals.reshape(sh)

        ev = Evaluator(self.ctx.tables, axis_values)
        fault = ev.find_fault(node, True)
        if fault is not None:
            self.ctx.error(fault.code, f"{fault.message} while computing table '{item.name}'", fault.node.span or value.span)
            return None
        out = np.broadcast_to(ev.value(node), shape).astype(dtype_for(node.ty))
        return TableData(np.ascontiguousarray(out), node.ty)
