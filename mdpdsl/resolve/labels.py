"""Labels: ``label NAME = EXPR`` and ``label NAME[k in S] = EXPR``, named sets of states for exports and the API.

Labels have a namespace of their own (like actions and rewards).  The
exports always write ``init``, ``terminal`` and (for models with goals)
``goal`` and ``goal_<target>`` themselves, so those names are refused.
"""

from __future__ import annotations

from typing import Optional

from .. import ast, ir
from ..ir import ERROR
from .context import Job

#: Label names the exports write themselves.
RESERVED_LABELS = ("init", "terminal", "goal")


def reserved_label(name: str) -> Optional[str]:
    """Why ``name`` cannot name a label (``None`` if it can)."""
    if name in RESERVED_LABELS:
        return f"'{name}' is a label every export writes itself"
    if name.startswith("goal_"):
        return f"'{name}' is reserved: the exports label the goal of each target goal_<target>"
    return None


class LabelBuilder(Job):
    """Resolves ``label`` declarations into :class:`~mdpdsl.ir.LabelIR` (one per member of a family)."""

    def __init__(self, ctx, exprs):
        super().__init__(ctx, exprs)
        self.declared: dict[str, ast.LabelDecl] = {}

    def label_decl(self, item: ast.LabelDecl) -> list[ir.LabelIR]:
        ctx = self.ctx
        why = reserved_label(item.name)
        if why is not None:
            ctx.error("E201", f"a label cannot be named '{item.name}': {why}", item.name_span,
                      hint=f"choose another name, e.g. '{item.name}_reached'")
            return []
        first = self.declared.get(item.name)
        if first is not None:
            ctx.error("E201", f"label '{item.name}' is declared twice", item.name_span,
                      notes=[f"first declared on line {first.name_span.line}"])
            return []
        self.declared[item.name] = item
        family = self.exprs.family_members(item.binder)
        if family is None:
            return []
        out = []
        for m in family.members:
            name = item.name if not m.index else f"{item.name}[{m.index[0]}]"
            node = self.exprs.bool_expr(item.expr, m.scope, f"label '{name}'")
            if node.ty is ERROR:
                return []
            out.append(ir.LabelIR(name, item.name, m.index, m.index_value, family.index_set, node, item.span))
        return out
