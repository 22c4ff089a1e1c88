"""The abstract syntax tree of a ``.mdp`` file: plain dataclasses, one per construct.

Produced by :mod:`mdpdsl.parse`, consumed by :mod:`mdpdsl.resolve` (to the IR)
and :mod:`mdpdsl.fmt` (back to text).  Every node carries the :class:`Span` of
the source it came from so later stages can point at it.
"""

from __future__ import annotations

from dataclasses import field
from typing import Optional, Union

from .errors import Span
from .records import Record, record

# --------------------------------------------------------------------- expressions


@record
class Name(Record):
    ident: str
    span: Span


@record
class IntLit(Record):
    value: int
    span: Span


@record
class RealLit(Record):
    value: float
    text: str
    span: Span


@record
class BoolLit(Record):
    value: bool
    span: Span


@record
class ActionVar(Record):
    """The keyword ``action`` inside a reward: the action being taken."""

    span: Span


@record
class Call(Record):
    fn: str
    args: list["Expr"]
    span: Span
    fn_span: Span


@record
class Index(Record):
    """``name[args]``: a table lookup or a member of a state family."""

    name: str
    args: list["Expr"]
    span: Span
    name_span: Span


@record
class Unary(Record):
    op: str  # "-" or "not"
    operand: "Expr"
    span: Span


@record
class Binary(Record):
    op: str  # + - * / // % ^ and or
    left: "Expr"
    right: "Expr"
    span: Span


@record
class Compare(Record):
    op: str
    left: "Expr"
    right: "Expr"
    span: Span


@record
class Member(Record):
    item: "Expr"
    container: "SetExpr"
    span: Span


@record
class Cond(Record):
    test: "Expr"
    then: "Expr"
    orelse: "Expr"
    span: Span


@record
class Aggregate(Record):
    kind: str  # sum exists forall count min max
    var: str
    domain: "SetExpr"
    body: "Expr"
    span: Span


@record
class Tuple(Record):
    items: list["Expr"]
    span: Span


@record
class StrLit(Record):
    """A string literal ``"..."`` (compile-time text: string parameters, comparisons)."""

    value: str
    span: Span


@record
class Primed(Record):
    """``x'`` or ``visited[k]'`` in an expression: the component's value in the successor state (rewards only)."""

    name: str
    args: list["Expr"]
    span: Span
    name_span: Span


Expr = Union[Name, IntLit, RealLit, BoolLit, ActionVar, Call, Index, Unary, Binary, Compare, Member, Cond, Aggregate, Tuple,
             StrLit, Primed]

# --------------------------------------------------------------------- set expressions


@record
class SetNamed(Record):
    """A lone expression in set position: a set's name, or a single value."""

    expr: Expr
    span: Span


@record
class SetRange(Record):
    lo: Expr
    hi: Expr
    span: Span


@record
class SetLiteral(Record):
    items: list[Expr]
    span: Span


SetExpr = Union[SetNamed, SetRange, SetLiteral]

# --------------------------------------------------------------------- declarations


@record
class Binder(Record):
    var: str
    domain: SetExpr
    span: Span


@record
class Discount(Record):
    expr: Expr
    span: Span


@record
class Param(Record):
    name: str
    expr: Expr
    span: Span
    name_span: Span


@record
class SetDecl(Record):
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


@record
class MapEntry(Record):
    key: object  # str | int | tuple | ELSE
    value: Expr
    span: Span


@record
class Mapping(Record):
    entries: list[MapEntry]
    span: Span


@record
class ArrayLit(Record):
    items: list[object]  # Expr | ArrayLit
    span: Span


@record
class Load(Record):
    path: str
    column: Optional[str]
    rows: Optional["SetExpr"]
    span: Span


@record
class ConstDecl(Record):
    name: str
    domains: list[tuple[Optional[str], SetExpr]]
    value: object  # Expr | Mapping | ArrayLit | Load
    span: Span
    name_span: Span


@record
class Formula(Record):
    name: str
    params: list[str]
    body: Expr
    span: Span
    name_span: Span


@record
class BoolDomain(Record):
    span: Span


@record
class StateDecl(Record):
    name: str
    binder: Optional[Binder]
    domain: Union[BoolDomain, SetExpr]
    tags: list[tuple[str, Span]]
    clock: Optional[Span]
    init: Optional[SetExpr]
    span: Span
    name_span: Span


@record
class InitDecl(Record):
    expr: Expr
    span: Span


@record
class Assign(Record):
    target: str
    target_args: list[Expr]
    value: Expr
    span: Span
    target_span: Span


@record
class ForUpdate(Record):
    var: str
    domain: SetExpr
    updates: list["Update"]
    span: Span


@record
class Skip(Record):
    span: Span


Update = Union[Assign, ForUpdate, Skip]


@record
class FamilyVar(Record):
    """One variable of an outcome family: ``r in SET``."""

    var: str
    domain: SetExpr
    span: Span


@record
class Outcome(Record):
    prob: Optional[Expr]
    updates: list[Update]
    span: Span
    #: An outcome family ``for r in S, ...: PROB : UPDATES`` has its variables here (one outcome per combination).
    family: list[FamilyVar] = field(default_factory=list)


@record
class ActionDecl(Record):
    name: str
    binder: Optional[Binder]
    guard: Optional[Expr]
    outcomes: list[Outcome]
    span: Span
    name_span: Span


@record
class TerminalDecl(Record):
    expr: Expr
    span: Span


@record
class ActionRef(Record):
    name: str
    args: list[Expr]
    span: Span


@record
class RewardDecl(Record):
    tag: Optional[str]
    tag_span: Optional[Span]
    name: str
    binder: Optional[Binder]
    value: Expr
    guard: Optional[Expr]
    on: list[ActionRef]
    span: Span
    name_span: Span


@record
class LabelDecl(Record):
    """``label NAME = EXPR`` or ``label NAME[k in S] = EXPR``: a named set of states, for exports and the API."""

    name: str
    binder: Optional[Binder]
    expr: Expr
    span: Span
    name_span: Span


@record
class GoalDecl(Record):
    binder: Binder
    expr: Expr
    span: Span


@record
class HeuristicDiscount(Record):
    mode: str
    span: Span
    mode_span: Span


@record
class HeuristicReward(Record):
    expr: Expr
    span: Span


@record
class HeuristicLeg(Record):
    binder: Binder
    updates: list[Update]
    span: Span


@record
class HeuristicFinish(Record):
    updates: list[Update]
    span: Span


@record
class HeuristicArrive(Record):
    binder: Binder
    expr: Expr
    span: Span


Item = Union[
    Discount, Param, SetDecl, ConstDecl, Formula, StateDecl, InitDecl, ActionDecl,
    TerminalDecl, RewardDecl, GoalDecl, HeuristicDiscount, HeuristicReward,
    HeuristicLeg, HeuristicFinish, HeuristicArrive, LabelDecl,
]


@record
class Model(Record):
    name: str
    items: list[Item]
    span: Span
    name_span: Span
    path: str = "<string>"
    text: str = field(default="", repr=False)
