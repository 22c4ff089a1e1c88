"""The resolver's passes over a model, in order, and the :class:`~mdpdsl.ir.ModelIR` they produce.

1. the prescan (every declared name, duplicates, formulas);
2. parameters, sets and constants, in file order (a name is usable below its declaration);
3. state components, then the clock claim;
4. actions are registered (so that rewards can name any action);
5. everything else in file order: discount, actions' guards and outcomes,
   terminal and init conditions, rewards, goals, heuristics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .. import ast, ir
from ..errors import MdpdslError, Span
from .actions import ActionBuilder
from .context import EMPTY_SCOPE, Abort, ResolveContext
from .declarations import Declarations
from .expressions import ExpressionResolver
from .rewards import Goals, RewardBuilder
from .state import StateBuilder
from .tables import TableBuilder

_HEURISTIC_ITEMS = (ast.HeuristicDiscount, ast.HeuristicReward, ast.HeuristicLeg, ast.HeuristicFinish, ast.HeuristicArrive)


@dataclass
class ModelParts:
    """What the last pass gathers for the :class:`~mdpdsl.ir.ModelIR`."""

    discount: Optional[float] = None
    discount_span: Optional[Span] = None
    terminal: Optional[ir.Node] = None
    init_predicate: Optional[ir.Node] = None
    rewards: list = field(default_factory=list)
    goals: Goals = field(default_factory=Goals)
    goal_span: Optional[Span] = None
    heuristic: Optional[ir.HeuristicIR] = None
    spans: dict = field(default_factory=dict)


class Resolver:
    """Resolves one parsed model (see :func:`resolve`); each job is a collaborator sharing one context."""

    def __init__(self, model: ast.Model, overrides: Optional[dict], base_dir: Path, data_root=None):
        self.ctx = ctx = ResolveContext(model, overrides, base_dir, data_root)
        self.exprs = exprs = ExpressionResolver(ctx)
        self.declarations = Declarations(ctx, exprs)
        self.tables = TableBuilder(ctx, exprs)
        self.state = StateBuilder(ctx, exprs)
        self.actions = ActionBuilder(ctx, exprs)
        self.rewards = RewardBuilder(ctx, exprs, self.actions)

    def run(self) -> ir.ModelIR:
        """The model's IR; raises :class:`~mdpdsl.errors.MdpdslError` with every error found."""
        ctx = self.ctx
        self.declarations.prescan()
        parts = ModelParts()
        try:
            staged = self.constants()
            self.declarations.check_unknown_overrides()
            for item in staged:
                if isinstance(item, ast.StateDecl):
                    self.state.state_decl(item)
            self.state.check_clock()
            for item in staged:
                if isinstance(item, ast.ActionDecl):
                    self.actions.register_action(item)
            for item in staged:
                self.model_item(item, parts)
            self.check_complete(parts)
        except Abort:
            pass
        if ctx.has_errors():
            raise MdpdslError(ctx.diags, {ctx.path: ctx.model.text})
        return self.model_ir(parts)

    def constants(self) -> list:
        """Resolve parameters, sets and constants; the remaining items, in file order."""
        staged = []
        for item in self.ctx.model.items:
            if isinstance(item, ast.Param):
                self.declarations.param(item)
            elif isinstance(item, ast.SetDecl):
                self.declarations.set_decl(item)
            elif isinstance(item, ast.ConstDecl):
                self.tables.const_decl(item)
            elif isinstance(item, ast.Formula):
                pass  # registered in the prescan, expanded at each use
            else:
                staged.append(item)
        return staged

    def model_item(self, item, parts: ModelParts) -> None:
        """Resolve one item of the last pass into ``parts`` (state declarations were resolved before)."""
        exprs = self.exprs
        if isinstance(item, ast.Discount):
            if parts.discount_span is not None:
                self.ctx.error("E201", "the discount is declared twice", item.span,
                               notes=[f"first declared on line {parts.discount_span.line}"])
                return
            parts.discount, parts.discount_span = self.declarations.discount(item), item.span
        elif isinstance(item, ast.ActionDecl):
            self.actions.action_decl(item)
        elif isinstance(item, ast.TerminalDecl):
            e = exprs.bool_expr(item.expr, EMPTY_SCOPE, "a terminal condition")
            parts.terminal = e if parts.terminal is None else exprs.fold(ir.Or((parts.terminal, e), span=item.span))
            parts.spans.setdefault("terminal", item.span)
        elif isinstance(item, ast.InitDecl):
            e = exprs.bool_expr(item.expr, EMPTY_SCOPE, "an init condition")
            parts.init_predicate = e if parts.init_predicate is None else exprs.fold(ir.And((parts.init_predicate, e), span=item.span))
            parts.spans.setdefault("init", item.span)
        elif isinstance(item, ast.RewardDecl):
            parts.rewards.extend(self.rewards.reward_decl(item))
        elif isinstance(item, ast.GoalDecl):
            if parts.goal_span is not None:
                self.ctx.error("E201", "goals are declared twice", item.span,
                               notes=[f"first declared on line {parts.goal_span.line}"])
                return
            parts.goal_span = item.span
            parts.goals = self.rewards.goal_decl(item)
        elif isinstance(item, _HEURISTIC_ITEMS):
            parts.heuristic = parts.heuristic or ir.HeuristicIR()
            self.rewards.heuristic(item, parts.heuristic)

    def check_complete(self, parts: ModelParts) -> None:
        """A model needs a discount, and (if nothing else is wrong) state components and actions."""
        ctx = self.ctx
        name_span = ctx.model.name_span
        if parts.discount_span is None:
            ctx.error("E409", "the model declares no discount", name_span,
                      hint="add a line such as 'discount 0.95' (0 < discount <= 1)")
        if not ctx.components and not ctx.diags:
            ctx.error("E206", "the model has no state components", name_span,
                      hint="declare at least one, e.g. 'state x : 1..10 telemetry'")
        if not ctx.actions and not ctx.diags:
            ctx.error("E206", "the model has no actions", name_span,
                      hint="declare at least one, e.g. 'action stay : skip'")

    def model_ir(self, parts: ModelParts) -> ir.ModelIR:
        ctx, m = self.ctx, self.ctx.model
        spans = parts.spans
        if parts.goal_span is not None:
            spans["goal"] = parts.goal_span
        spans["discount"] = parts.discount_span
        spans["model"] = m.name_span
        return ir.ModelIR(
            name=m.name,
            path=ctx.path,
            text=m.text,
            discount=float(parts.discount),
            params=dict(ctx.params),
            sets=dict(ctx.sets),
            tables=dict(ctx.tables),
            components=ctx.components,
            actions=ctx.actions,
            rewards=parts.rewards,
            terminal=parts.terminal,
            init_predicate=parts.init_predicate,
            goals=parts.goals.conditions,
            goal_set=parts.goals.target_set,
            heuristic=parts.heuristic,
            families=dict(ctx.families),
            spans=spans,
            data_files=dict(ctx.data_files),
        )


def resolve(model: ast.Model, params: Optional[dict] = None, base_dir: Optional[Path] = None, *,
            data_root=None) -> ir.ModelIR:
    """Check a parsed model and turn it into IR.

    Parameters
    ----------
    model:
        The AST from :func:`mdpdsl.parse.parse`.
    params:
        Parameter overrides, name -> value (strings are parsed by the
        parameter's declared type, as on the command line).
    base_dir:
        Directory for relative data-file paths (default: the model file's).
    data_root:
        A directory, or several, that every data file must resolve inside (``E806``); ``None``: anywhere.

    Returns
    -------
    ModelIR
        The checked model; :attr:`~mdpdsl.ir.ModelIR.data_files` records the data files it read.

    Raises
    ------
    MdpdslError
        Listing every semantic error found.
    """
    if base_dir is None:
        base_dir = Path(model.path).resolve().parent if model.path not in ("<string>", "") else Path.cwd()
    return Resolver(model, params, base_dir, data_root).run()
