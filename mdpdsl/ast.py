"""The abstract syntax tree of a ``.mdp`` file: plain dataclasses, one per construct.

Produced by :mod:`mdpdsl.parse`, consumed by :mod:`mdpdsl.resolve` (to the IR)
and :mod:`mdpdsl.fmt` (back to text).  Every node carries the :class:`Span` of
the source it came from so later stages can point at it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Union

from .errors import Span

# --------------------------------------------------------------------- expressions


@dataclass
class Name:
    ident: str
    span: Span


@dataclass
class IntLit:
    value: int
    span: Span


@dataclass
class RealLit:
    value: float
    text: str
    span: Span


@dataclass
class BoolLit:
    value: bool
    span: Span


@dataclass
class ActionVar:
    """The keyword ``action`` inside a reward: the action being taken."""

    span: Span


@dataclass
class Call:
    fn: str
    args: list["Expr"]
    span: Span
    fn_span: Span


@dataclass
class Index:
    """``name[args]``: a table lookup or a member of a state family."""

    name: str
    args: list["Expr"]
    span: Span
    name_span: Span


@dataclass
class Unary:
    op: str  # "-" or "not"
    operand: "Expr"
    span: Span


@dataclass
class Binary:
    op: str  # + - * / // % ^ and or
    left: "Expr"
    right: "Expr"
    span: Span


@dataclass
class Compare:
    op: str
    left: "Expr"
    right: "Expr"
    span: Span


@dataclass
class Member:
    item: "Expr"
    container: "SetExpr"
    span: Span


@dataclass
class Cond:
    test: "Expr"
    then: "Expr"
    orelse: "Expr"
    span: Span


@dataclass
class Aggregate:
    kind: str  # sum exists forall count min max
    var: str
    domain: "SetExpr"
    body: "Expr"
    span: Span


@dataclass
class Tuple:
    items: list["Expr"]
    span: Span


@dataclass
class StrLit:
    """A string literal ``"..."`` (compile-time text: string parameters, comparisons)."""

    value: str
    span: Span


@dataclass
class Primed:
    """``x'`` or ``visited[k]'`` in an expression: the component's value in the successor state (rewards only)."""

    name: str
    args: list["Expr"]
    span: Span
    name_span: Span


Expr = Union[Name, IntLit, RealLit, BoolLit, ActionVar, Call, Index, Unary, Binary, Compare, Member, Cond, Aggregate, Tuple,
             StrLit, Primed]

# --------------------------------------------------------------------- set expressions


@dataclass
class SetNamed:
    """A lone expression in set position: a set's name, or a single value."""

    expr: Expr
    span: Span


@dataclass
class SetRange:
    lo: Expr
    hi: Expr
    span: Span


@dataclass
class SetLiteral:
    items: list[Expr]
    span: Span


SetExpr = Union[SetNamed, SetRange, SetLiteral]

# --------------------------------------------------------------------- declarations


@dataclass
class Binder:
    var: str
    domain: SetExpr
    span: Span


@dataclass
class Discount:
    expr: Expr
    span: Span


@dataclass
class Param:
    name: str
    expr: Expr
    span: Span
    name_span: Span


@dataclass
class SetDecl:
    name: str
    value: Union[SetExpr, "Load"]  # a Load: the elements come from a data file's column
    span: Span
    name_span: Span


class ElseKey:
    """The key of a mapping's default entry, ``else: EXPR`` (one instance, :data:`ELSE`)."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "else"

    def __reduce__(self):
        return (ElseKey, ())


#: The key of ``else: EXPR`` in a mapping.
ELSE = ElseKey()


@dataclass
class MapEntry:
    key: object  # str | int | tuple | ELSE
    value: Expr
    span: Span


@dataclass
class Mapping:
    entries: list[MapEntry]
    span: Span


@dataclass
class ArrayLit:
    items: list[object]  # Expr | ArrayLit
    span: Span


@dataclass
class Load:
    path: str
    column: Optional[str]
    rows: Optional["SetExpr"]
    span: Span


@dataclass
class ConstDecl:
    name: str
    domains: list[tuple[Optional[str], SetExpr]]
    value: object  # Expr | Mapping | ArrayLit | Load
    span: Span
    name_span: Span


@dataclass
class Formula:
    name: str
    params: list[str]
    body: Expr
    span: Span
    name_span: Span


@dataclass
class BoolDomain:
    span: Span


@dataclass
class StateDecl:
    name: str
    binder: Optional[Binder]
    domain: Union[BoolDomain, SetExpr]
    tags: list[tuple[str, Span]]
    clock: Optional[Span]
    init: Optional[SetExpr]
    span: Span
    name_span: Span


@dataclass
class InitDecl:
    expr: Expr
    span: Span


@dataclass
class Assign:
    target: str
    target_args: list[Expr]
    value: Expr
    span: Span
    target_span: Span


@dataclass
class ForUpdate:
    var: str
    domain: SetExpr
    updates: list["Update"]
    span: Span


@dataclass
class Skip:
    span: Span


Update = Union[Assign, ForUpdate, Skip]


@dataclass
class FamilyVar:
    """One variable of an outcome family: ``r in SET``."""

    var: str
    domain: SetExpr
    span: Span


@dataclass
class Outcome:
    prob: Optional[Expr]
    updates: list[Update]
    span: Span
    #: An outcome family ``for r in S, ...: PROB : UPDATES`` has its variables here (one outcome per combination).
    family: list[FamilyVar] = field(default_factory=list)


@dataclass
class ActionDecl:
    name: str
    binder: Optional[Binder]
    guard: Optional[Expr]
    outcomes: list[Outcome]
    span: Span
    name_span: Span


@dataclass
class TerminalDecl:
    expr: Expr
    span: Span


@dataclass
class ActionRef:
    name: str
    args: list[Expr]
    span: Span


@dataclass
class RewardDecl:
    tag: Optional[str]
    tag_span: Optional[Span]
    name: str
    binder: Optional[Binder]
    value: Expr
    guard: Optional[Expr]
    on: list[ActionRef]
    span: Span
    name_span: Span


@dataclass
class LabelDecl:
    """``label NAME = EXPR`` or ``label NAME[k in S] = EXPR``: a named set of states, for exports and the API."""

    name: str
    binder: Optional[Binder]
    expr: Expr
    span: Span
    name_span: Span


@dataclass
class GoalDecl:
    binder: Binder
    expr: Expr
    span: Span


@dataclass
class HeuristicDiscount:
    mode: str
    span: Span
    mode_span: Span


@dataclass
class HeuristicReward:
    expr: Expr
    span: Span


@dataclass
class HeuristicLeg:
    binder: Binder
    updates: list[Update]
    span: Span


@dataclass
class HeuristicFinish:
    updates: list[Update]
    span: Span


@dataclass
class HeuristicArrive:
    binder: Binder
    expr: Expr
    span: Span


Item = Union[
    Discount, Param, SetDecl, ConstDecl, Formula, StateDecl, InitDecl, ActionDecl,
    TerminalDecl, RewardDecl, GoalDecl, HeuristicDiscount, HeuristicReward,
    HeuristicLeg, HeuristicFinish, HeuristicArrive, LabelDecl,
]


@dataclass
class Model:
    name: str
    items: list[Item]
    span: Span
    name_span: Span
    path: str = "<string>"
    text: str = field(default="", repr=False)
