"""Actions: ``action`` declarations (families, guards, outcomes) and the updates of outcomes and heuristic legs.

Actions are registered (named and numbered) before anything else refers to
them, so rewards' ``on`` and ``action == NAME`` can name actions declared
further down; their guards and outcomes are resolved in a second pass.
"""

from __future__ import annotations

from typing import Optional

from .. import ast, ir
from ..errors import Span, suggest
from ..ir import ERROR, REAL, Ty
from ..values import format_value
from .context import Job, Scope, error_node
from .names import kind_name


def assignable(comp: ir.Component, ty: Ty) -> bool:
    """Whether a value of type ``ty`` can be assigned to ``comp``."""
    if comp.kind == "bool":
        return ty.kind == "bool"
    if comp.kind == "enum":
        return ty.kind == "enum" and ty.enum == comp.enum_set
    return ty.kind == "int"


class ActionBuilder(Job):
    """Resolves ``action`` declarations and update lists."""

    def register_action(self, item: ast.ActionDecl) -> None:
        """Name and number the actions of ``item`` (one per member of its binder)."""
        ctx = self.ctx
        if item.name in ctx.action_names:
            aids = ctx.action_names[item.name]
            first = ctx.actions[aids[0]].span if aids else None
            ctx.error("E201", f"action '{item.name}' is declared twice", item.name_span,
                      notes=[f"first declared on line {first.line}"] if first else ())
            return
        family = self.exprs.family_members(item.binder)
        if family is None:
            ctx.action_names[item.name] = []
            return
        aids = []
        for m in family.members:
            name = item.name if not m.index else f"{item.name}[{m.index[0]}]"
            a = ir.ActionIR(len(ctx.actions), name, item.name, m.index, m.index_value, family.index_set, None, [],
                            item.name_span, guard_span=item.guard.span if item.guard is not None else None)
            ctx.actions.append(a)
            aids.append(a.aid)
        ctx.action_names[item.name] = aids
        ctx.action_members[id(item)] = family.members

    def action_decl(self, item: ast.ActionDecl) -> None:
        """Resolve the guard and outcomes of each action ``item`` registered."""
        ctx = self.ctx
        members = ctx.action_members.get(id(item))
        if members is None:
            return
        aids = ctx.action_names.get(item.name, [])
        for aid, member in zip(aids, members, strict=True):
            a = ctx.actions[aid]
            if item.guard is not None:
                a.guard = self.exprs.bool_expr(item.guard, member.scope, f"the guard of action '{a.name}'")
                if isinstance(a.guard, ir.Lit) and a.guard.value is True:
                    a.guard = None
            a.outcomes = [self.outcome(a, item, oc, member.scope) for oc in item.outcomes]
            self.check_constant_sum(a, item)

    def outcome(self, a: ir.ActionIR, item: ast.ActionDecl, oc: ast.Outcome, scope: Scope) -> ir.OutcomeIR:
        ctx = self.ctx
        if oc.prob is None:
            if len(item.outcomes) > 1:
                ctx.error("E401", f"action '{a.name}' has several outcomes, so each needs a probability", oc.span,
                          hint="write 'p : updates | q : updates' with p + q = 1")
            prob = ir.Lit(1.0, REAL, oc.span)
        else:
            prob = self.exprs.expr(oc.prob, scope)
            if prob.ty is not ERROR and not prob.ty.numeric:
                ctx.error("E300", f"a probability must be a number, not {prob.ty}", oc.prob.span)
                prob = error_node(oc.prob.span)
            elif isinstance(prob, ir.Lit) and prob.ty is not ERROR:
                p = float(prob.value)
                if not (0.0 <= p <= 1.0):
                    ctx.error("E402", f"probability {format_value(prob.value)} of action '{a.name}' is outside [0, 1]", oc.prob.span,
                              notes=[f"it is a constant: the same in every state where '{a.name}' is available"])
        updates = self.updates(oc.updates, scope, f"action '{a.name}'")
        return ir.OutcomeIR(prob, updates, oc.span)

    def check_constant_sum(self, a: ir.ActionIR, item: ast.ActionDecl) -> None:
        """E401 now if every probability of ``a`` is a constant and they do not sum to 1 (else lowering checks per state)."""
        outcomes = a.outcomes
        consts = [o.prob for o in outcomes if isinstance(o.prob, ir.Lit) and o.prob.ty is not ERROR]
        if len(consts) == len(outcomes) and outcomes:
            total = sum(float(p.value) for p in consts)
            if abs(total - 1.0) > 1e-9:
                self.ctx.error("E401", f"the probabilities of action '{a.name}' sum to {total:.12g}, not 1",
                               item.outcomes[0].span.merge(item.outcomes[-1].span),
                               notes=[f"they are constants: the same in every state where '{a.name}' is available"],
                               hint="the outcome probabilities of an action must add up to 1 (tolerance 1e-09)")

    # ---------------------------------------------------------------- updates
    def updates(self, items: list, scope: Scope, owner: str) -> dict:
        """``{cid: new value}`` of an update list (``for`` expanded); E410 for a component assigned twice."""
        out: dict[int, ir.Node] = {}
        spans: dict[int, Span] = {}
        for u in items:
            self.add_update(u, scope, owner, out, spans)
        return out

    def add_update(self, u, scope: Scope, owner: str, out: dict, spans: dict) -> None:
        if isinstance(u, ast.Skip):
            return
        if isinstance(u, ast.ForUpdate):
            bound = self.exprs.binder_elements(ast.Binder(u.var, u.domain, u.span), scope)
            if bound is None:
                return
            for _label, lit in bound.elements:
                inner = scope.child({u.var: lit})
                for v in u.updates:
                    self.add_update(v, inner, owner, out, spans)
            return
        ctx = self.ctx
        cid = self.update_target(u, scope)
        value = self.exprs.expr(u.value, scope)
        if cid is None or value.ty is ERROR:
            return
        comp = ctx.components[cid]
        if not assignable(comp, value.ty):
            ctx.error("E300", f"cannot assign {value.ty} to '{comp.name}' (domain {comp.domain_text()})", u.value.span,
                      hint="use floor(...), round(...) or ceil(...) to turn a real into an integer"
                      if value.ty.kind == "real" and comp.kind == "range" else None)
            return
        if cid in out:
            ctx.error("E410", f"'{comp.name}' is assigned twice in one outcome of {owner}", u.span,
                      notes=[f"first assigned at line {spans[cid].line}, column {spans[cid].column}"])
            return
        out[cid] = value
        spans[cid] = u.span

    def update_target(self, u: ast.Assign, scope: Scope) -> Optional[int]:
        """The component ``u`` assigns (``x'`` or ``v[k]'``); ``None`` (reported) if it is not one."""
        ctx = self.ctx
        entry = ctx.names.get(u.target)
        if entry is None or entry[0] not in ("state", "family"):
            if entry is None and u.target in ctx.names.broken:
                return None
            if entry is None:
                pool = ctx.names.named(("state", "family"))
                ctx.error("E200", f"unknown state component '{u.target}'", u.target_span, hint=suggest(u.target, pool))
            else:
                ctx.error("E206", f"'{u.target}' is a {kind_name(entry[0])}, not a state component; only state can be updated", u.target_span)
            return None
        kind, payload = entry
        if kind == "state":
            if u.target_args:
                ctx.error("E202", f"'{u.target}' is not a family; it takes no index", u.target_span)
                return None
            return payload
        cids, fs, _ty = payload
        if len(u.target_args) != 1:
            ctx.error("E202", f"state family '{u.target}' needs exactly one index", u.target_span)
            return None
        idx = self.exprs.expr(u.target_args[0], scope)
        if idx.ty is ERROR:
            return None
        if not isinstance(idx, ir.Lit):
            ctx.error("E300", f"the member of '{u.target}' to update must be known when compiling", u.target_args[0].span,
                      hint=f"use (for k in {fs.name or 'S'}: {u.target}[k]' = ...) to update every member")
            return None
        pos = self.exprs.family_position(u.target, fs, idx, u.target_args[0].span)
        return None if pos is None else cids[pos]
