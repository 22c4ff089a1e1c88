"""Rewards, goals and heuristics: ``reward``, ``goal[t in T]`` and the ``heuristic`` items of the bi-level planner."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from .. import ast, ir
from ..errors import suggest
from ..ir import ERROR
from .context import EMPTY_SCOPE, Job, Member, ResolveContext, Scope

REWARD_TAGS = ("tgts", "obst")
HEURISTIC_DISCOUNTS = ("per_leg", "per_step")


@dataclass
class Goals:
    """What ``goal[t in T] : cond`` declares: the target set's name (``None``: unnamed) and ``{target value: condition}``."""

    target_set: Optional[str] = None
    conditions: dict = field(default_factory=dict)


class RewardBuilder(Job):
    """Resolves ``reward``, ``goal`` and ``heuristic`` items (``actions`` resolves heuristic legs' updates)."""

    def __init__(self, ctx: ResolveContext, exprs, actions):
        super().__init__(ctx, exprs)
        self.actions = actions

    def reward_decl(self, item: ast.RewardDecl) -> list[ir.RewardTerm]:
        """One reward term per member of the reward's binder."""
        if item.tag is not None and item.tag not in REWARD_TAGS:
            self.ctx.error("E205", f"unknown reward tag '{item.tag}'", item.tag_span,
                           hint=suggest(item.tag, REWARD_TAGS) or "reward tags are 'tgts' and 'obst'")
        family = self.exprs.family_members(item.binder)
        if family is None:
            return []
        terms = []
        for m in family.members:
            term = self.reward_term(item, m, family.index_set)
            if term is not None:
                terms.append(term)
        return terms

    def reward_term(self, item: ast.RewardDecl, m: Member, index_set: Optional[str]) -> Optional[ir.RewardTerm]:
        name = item.name if not m.index else f"{item.name}[{m.index[0]}]"
        exprs = self.exprs
        with self.ctx.inside_reward():
            value = exprs.expr(item.value, m.scope)
            guard = exprs.bool_expr(item.guard, m.scope, f"the condition of reward '{name}'") if item.guard is not None else None
        if value.ty is not ERROR and not value.ty.numeric:
            self.ctx.error("E300", f"reward '{name}' must be a number, not {value.ty}", item.value.span,
                           hint="put conditions after 'when': reward NAME : 5 when cond" if value.ty.kind == "bool" else None)
            return None
        if value.ty is ERROR or (guard is not None and guard.ty is ERROR):
            return None
        actions = None
        if item.on:
            actions = set()
            for ref in item.on:
                got = exprs.action_ref(ref, m.scope)
                if got is not None:
                    actions |= got
            actions = frozenset(actions)
        if guard is not None:
            zero = ir.Lit(0.0 if value.ty.kind == "real" else 0, value.ty)
            value = exprs.fold(ir.If(guard, value, zero, value.ty, span=item.span))
        return ir.RewardTerm(name, item.tag, item.name, m.index, m.index_value, index_set, value, actions, item.span)

    def goal_decl(self, item: ast.GoalDecl) -> Goals:
        bound = self.exprs.binder_elements(item.binder, EMPTY_SCOPE)
        if bound is None:
            return Goals()
        goals = {}
        for label, lit in bound.elements:
            goals[lit.value] = self.exprs.bool_expr(item.expr, Scope({item.binder.var: lit}), f"goal[{label}]")
        return Goals(bound.domain.name or None, goals)

    def heuristic(self, item, heur: ir.HeuristicIR) -> None:
        """Fold one ``heuristic ...`` item into ``heur``."""
        if isinstance(item, ast.HeuristicDiscount):
            if item.mode not in HEURISTIC_DISCOUNTS:
                self.ctx.error("E205", f"unknown heuristic discount '{item.mode}'", item.mode_span,
                               hint=suggest(item.mode, HEURISTIC_DISCOUNTS) or "use per_leg (one γ per leg) or per_step (γ^duration)")
            heur.discount_mode = item.mode
        elif isinstance(item, ast.HeuristicReward):
            heur.reward = self.exprs.expr(item.expr, EMPTY_SCOPE)
            if heur.reward.ty is not ERROR and not heur.reward.ty.numeric:
                self.ctx.error("E300", f"the heuristic reward must be a number, not {heur.reward.ty}", item.expr.span)
            heur.spans["reward"] = item.span
        elif isinstance(item, ast.HeuristicFinish):
            heur.finish = self.actions.updates(item.updates, EMPTY_SCOPE, "the heuristic finish leg")
            heur.spans["finish"] = item.span
        else:
            self.per_target(item, heur)

    def per_target(self, item, heur: ir.HeuristicIR) -> None:
        """``heuristic leg[t in T]`` (updates) or ``heuristic arrive[t in T]`` (a condition), one per target."""
        bound = self.exprs.binder_elements(item.binder, EMPTY_SCOPE)
        if bound is None:
            return
        set_name = bound.domain.name
        if heur.target_set is not None and set_name and set_name != heur.target_set:
            self.ctx.error("E300", f"heuristics range over '{heur.target_set}' elsewhere, here over '{set_name}'", item.binder.span)
        heur.target_set = set_name or heur.target_set
        for label, lit in bound.elements:
            scope = Scope({item.binder.var: lit})
            if isinstance(item, ast.HeuristicLeg):
                heur.legs[lit.value] = self.actions.updates(item.updates, scope, f"heuristic leg[{label}]")
                heur.spans["leg"] = item.span
            else:
                heur.arrive[lit.value] = self.exprs.bool_expr(item.expr, scope, f"heuristic arrive[{label}]")
                heur.spans["arrive"] = item.span
