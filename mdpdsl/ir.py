"""The intermediate representation: a checked, fully resolved model.

Produced by :mod:`mdpdsl.resolve`.  Names are gone: state components are
numbered, families and aggregates are expanded, parameters, constants and
formulas are folded in.  What remains are typed expression trees over state
components (:class:`Comp`) and constant tables (:class:`Lookup`), which
:mod:`mdpdsl.evaluate` evaluates as numpy array expressions.

Expression nodes are frozen dataclasses that compare and hash structurally
(spans excluded), so evaluation can memoise common sub-expressions that
formula inlining duplicates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import Span
from .values import ValueDomain

# --------------------------------------------------------------------- types


@dataclass(frozen=True)
class Ty:
    """A value type: ``int``, ``real``, ``bool``, ``enum`` (with its set) or ``tuple``."""

    kind: str
    enum: Optional[str] = None  # the set's name, for enums
    items: tuple = ()  # element types, for tuples

    def __str__(self) -> str:
        if self.kind == "enum":
            return f"element of {self.enum}"
        if self.kind == "tuple":
            return "(" + ", ".join(str(i) for i in self.items) + ")"
        return self.kind

    @property
    def numeric(self) -> bool:
        return self.kind in ("int", "real")


INT = Ty("int")
REAL = Ty("real")
BOOL = Ty("bool")
ERROR = Ty("error")  # already reported; suppresses follow-on errors


def enum_ty(set_name: str) -> Ty:
    return Ty("enum", set_name)


# --------------------------------------------------------------------- sets and tables


@dataclass
class FiniteSet:
    """A finite, constant index set.

    ``kind`` is ``"enum"`` (named symbols, values are ordinals), ``"range"``
    (consecutive integers ``lo..hi``) or ``"values"`` (arbitrary constant
    values, e.g. a literal ``{(5,5), (6,6)}`` used in a membership test).
    """

    name: str
    kind: str
    elements: list  # enum: symbol names; range/values: python values
    lo: int = 0
    span: Optional[Span] = None
    elem_ty: Optional[Ty] = None  # "values" sets: the type of their elements

    @property
    def size(self) -> int:
        return len(self.elements)

    @property
    def ty(self) -> Ty:
        if self.kind == "enum":
            return enum_ty(self.name)
        if self.kind == "range":
            return INT
        return Ty("values")

    def values(self) -> list:
        """The elements as IR values (ordinals for enums)."""
        if self.kind == "enum":
            return list(range(len(self.elements)))
        return list(self.elements)

    def label(self, value) -> str:
        if self.kind == "enum":
            return str(self.elements[value])
        return str(value)

    def position(self, value) -> int:
        if self.kind == "enum":
            return int(value)
        if self.kind == "range":
            return int(value) - self.lo
        return self.elements.index(value)


@dataclass
class Table:
    """A constant table: ``array`` indexed by ``domains`` (ranges or enums)."""

    name: str
    domains: list[FiniteSet]
    array: np.ndarray
    ty: Ty
    span: Optional[Span] = None


# --------------------------------------------------------------------- expressions


class Node:
    """Base of IR expression nodes (structural equality, cached hash)."""

    __slots__ = ()

    ty: Ty
    span: Optional[Span]

    def children(self) -> tuple["Node", ...]:
        return ()

    def __hash__(self) -> int:  # pragma: no cover - overridden by _cached_hash
        raise NotImplementedError


def _node(cls):
    cls = dataclass(frozen=True, eq=True)(cls)
    plain_hash = cls.__hash__

    def cached_hash(self):
        try:
            return object.__getattribute__(self, "_h")
        except AttributeError:
            h = plain_hash(self)
            object.__setattr__(self, "_h", h)
            return h

    def getstate(self):
        # The cached hash depends on this process's string hashing: never ship it.
        return {k: v for k, v in self.__dict__.items() if k != "_h"}

    def setstate(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)

    cls.__hash__ = cached_hash
    cls.__getstate__ = getstate
    cls.__setstate__ = setstate
    return cls


@_node
class Lit(Node):
    value: object
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)


@_node
class Comp(Node):
    """The value of state component ``cid`` (int value, bool, or enum ordinal)."""

    cid: int
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)


@_node
class Lookup(Node):
    """``table[args]`` with at least one state-dependent index."""

    table: str
    args: tuple
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.args


@_node
class Select(Node):
    """Member ``options[index]`` of a state family, with a state-dependent index.

    ``options`` are IR nodes (one per family member, in set order) and
    ``positions`` the index values they correspond to.
    """

    options: tuple
    positions: tuple
    index: Node
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.options + (self.index,)


@_node
class Un(Node):
    op: str  # "neg" | "not"
    operand: Node
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.operand,)


@_node
class Bin(Node):
    op: str  # + - * / // % ^
    left: Node
    right: Node
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.left, self.right)


@_node
class Cmp(Node):
    op: str  # == != < <= > >=
    left: Node
    right: Node
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.left, self.right)


@_node
class And(Node):
    items: tuple
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.items


@_node
class Or(Node):
    items: tuple
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.items


@_node
class If(Node):
    test: Node
    then: Node
    orelse: Node
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.test, self.then, self.orelse)


@_node
class Fn(Node):
    """A builtin: min, max, abs, sqrt, floor, ceil, real."""

    name: str
    args: tuple
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.args


@_node
class InRange(Node):
    """``lo <= item <= hi`` for a constant integer range."""

    item: Node
    lo: int
    hi: int
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.item,)


@_node
class InValues(Node):
    """Membership of a (tuple of) value(s) in a constant finite set of such values."""

    items: tuple  # one node per tuple position
    members: frozenset  # of tuples
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.items


@_node
class ActionIs(Node):
    """True when the action being taken is one of ``actions`` (reward context only)."""

    actions: frozenset
    ty: Ty = BOOL
    span: Optional[Span] = field(default=None, compare=False, repr=False)


def walk(node: Node):
    """Yield ``node`` and all its descendants (pre-order)."""
    stack = [node]
    while stack:
        n = stack.pop()
        yield n
        stack.extend(reversed(n.children()))


def components_read(node: Optional[Node]) -> frozenset[int]:
    """The state components an expression (syntactically) reads."""
    if node is None:
        return frozenset()
    return frozenset(n.cid for n in walk(node) if isinstance(n, Comp))


def uses_action(node: Optional[Node]) -> bool:
    return node is not None and any(isinstance(n, ActionIs) for n in walk(node))


# --------------------------------------------------------------------- model


@dataclass
class Component(ValueDomain):
    """One state component (a scalar ``state`` or one member of a family).

    Values are stored as *digits* ``0..size-1``: ``value - lo`` for ranges,
    ``0/1`` for bools, the ordinal for enums (conversions and printing:
    :class:`mdpdsl.values.ValueDomain`).
    """

    cid: int
    name: str  # e.g. "x", "visited[t1]"
    family: str  # "x", "visited"
    index: tuple  # () or (element label,)
    index_value: tuple  # () or (IR value of the element,)
    index_set: Optional[str]  # the family's index set
    kind: str  # "range" | "bool" | "enum"
    lo: int
    size: int
    enum_set: Optional[str]
    labels: Optional[list[str]]
    tag: Optional[str]  # "telemetry" | "tracking" | None
    is_clock: bool
    init: Optional[np.ndarray]  # allowed digits, or None (= default / all under a predicate)
    span: Optional[Span]
    ty: Ty = INT


@dataclass
class OutcomeIR:
    prob: Node
    updates: dict  # cid -> Node (new value)
    span: Optional[Span]


@dataclass
class ActionIR:
    aid: int
    name: str
    family: str
    index: tuple
    index_value: tuple
    index_set: Optional[str]
    guard: Optional[Node]
    outcomes: list[OutcomeIR]
    span: Optional[Span]
    guard_span: Optional[Span] = None


@dataclass
class RewardTerm:
    name: str  # e.g. "drilling[a]"
    tag: Optional[str]  # "tgts" | "obst" | None
    family: str
    index: tuple
    index_value: tuple
    index_set: Optional[str]
    value: Node  # already multiplied by its guard
    actions: Optional[frozenset]  # None = every action
    span: Optional[Span]


@dataclass
class HeuristicIR:
    discount_mode: str = "per_step"  # or "per_leg"
    reward: Optional[Node] = None
    legs: dict = field(default_factory=dict)  # target value -> OutcomeIR-like {cid: Node}
    finish: Optional[dict] = None
    arrive: dict = field(default_factory=dict)  # target value -> Node
    target_set: Optional[str] = None
    spans: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DataFileRecord:
    """One data file a model read while it was resolved (``const ... = load "..."``).

    Attributes
    ----------
    written:
        The path as written in the model, ``{param}`` placeholders included.
    path:
        The path after ``{param}`` substitution; relative to the model's
        directory unless written absolute.  The key in :attr:`ModelIR.data_files`.
    resolved:
        The absolute path of the file that was read.
    sha256:
        Hex SHA-256 digest of the bytes read.
    """

    written: str
    path: str
    resolved: str
    sha256: str


@dataclass
class ModelIR:
    """A resolved model: what :mod:`mdpdsl.lower` turns into matrices."""

    name: str
    path: str
    text: str
    discount: float
    params: dict
    sets: dict
    tables: dict
    components: list[Component]
    actions: list[ActionIR]
    rewards: list[RewardTerm]
    terminal: Optional[Node]
    init_predicate: Optional[Node]
    goals: dict  # target value -> Node
    goal_set: Optional[str]
    heuristic: Optional[HeuristicIR]
    families: dict  # family name -> list of cids (set order)
    spans: dict = field(default_factory=dict)  # misc spans: "discount", "terminal", "init", goals
    #: The data files read while resolving: path after ``{param}`` substitution -> :class:`DataFileRecord`.
    data_files: dict = field(default_factory=dict)

    @property
    def clock(self) -> Optional[Component]:
        for c in self.components:
            if c.is_clock:
                return c
        return None

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)
