"""The intermediate representation: a checked, fully resolved model.

Produced by :mod:`mdpdsl.resolve`.  Names are gone: state components are
numbered, families and aggregates are expanded, parameters, constants and
formulas are folded in.  What remains are typed expression trees over state
components (:class:`Comp`) and constant tables (:class:`Lookup`), which
:mod:`mdpdsl.evaluate` evaluates as numpy array expressions.

Expression nodes are frozen dataclasses that compare and hash structurally
(spans excluded), so evaluation can memoise common sub-expressions that
formula inlining duplicates.

Chains are n-ary nodes, so that the depth of an expression is the nesting
the user wrote (at most :data:`mdpdsl.nesting.MAX_NESTING`), never the length
of a chain: the resolver builds a chain of three or more operands of ``+``
and ``-`` as one :class:`Sum`, of ``*``, ``/``, ``div`` and ``%`` as one
:class:`Product`, an ``if`` with ``else if`` branches as one :class:`Cases`
(``and``/``or`` chains have always been one :class:`And`/:class:`Or`), and
aggregates over many elements the same way.  Each is evaluated exactly like
the left-nested binary nodes it replaces (same operations, same order, so
the same numbers).  Two operands, or one ``if``, stay a :class:`Bin` or an
:class:`If`, and code that builds nested :class:`Bin`/:class:`If` nodes
keeps working everywhere.
"""

from __future__ import annotations

from dataclasses import field, fields, replace
from typing import Optional

import numpy as np

from .errors import Span
from .records import Record, record
from .values import ValueDomain

# --------------------------------------------------------------------- types


@record(frozen=True)
class Ty(Record):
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
STR = Ty("string")  # compile-time text only: string parameters, literals, comparisons
ERROR = Ty("error")  # already reported; suppresses follow-on errors


def enum_ty(set_name: str) -> Ty:
    return Ty("enum", set_name)


# --------------------------------------------------------------------- sets and tables


@record
class FiniteSet(Record):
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

    @property
    def index_ty(self) -> Ty:
        """The type of the elements as values: an enum's elements, ``int`` for a range, the elements' type otherwise."""
        if self.kind == "values":
            return self.elem_ty if self.elem_ty is not None else INT
        return self.ty

    @property
    def indexes_tables(self) -> bool:
        """Whether a table can be indexed by this set: an enumeration, a range, or a set of integers or of one enumeration's elements."""
        return self.kind != "values" or (self.elem_ty is not None and self.elem_ty.kind in ("int", "enum"))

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


@record
class Table(Record):
    """A constant table: ``array`` indexed by ``domains`` (ranges or enums)."""

    name: str
    domains: list[FiniteSet]
    array: np.ndarray
    ty: Ty
    span: Optional[Span] = None


# --------------------------------------------------------------------- expressions


class Node(Record):
    """Base of IR expression nodes (structural equality, cached hash)."""

    __slots__ = ()

    ty: Ty
    span: Optional[Span]

    def children(self) -> tuple["Node", ...]:
        return ()

    def __hash__(self) -> int:  # pragma: no cover - overridden by _cached_hash
        raise NotImplementedError


def _node(cls):
    cls = record(cls, frozen=True)
    plain_hash = cls.__hash__

    def cached_hash(self):
        try:
            return object.__getattribute__(self, "_h")
        except AttributeError:
            h = plain_hash(self)
            object.__setattr__(self, "_h", h)
            return h

    def getstate(self):
        # Cached values (the hash, which depends on this process's string hashing; a chain's
        # step types) are not shipped: their names start with "_", no field's does.
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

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


def chain_types(items: tuple, ops: tuple) -> list[Ty]:
    """The type after each step of a left-to-right chain (``[type of items[0], after ops[0], ...]``).

    The rules of :class:`Bin`: ``/`` gives a real, the other operators an int
    when both sides are ints, else a real.
    """
    out = [items[0].ty]
    for op, item in zip(ops, items[1:], strict=True):
        prev = out[-1]
        out.append(REAL if op == "/" or prev.kind == "real" or item.ty.kind == "real" else INT)
    return out


class _Chain:
    """What :class:`Sum` and :class:`Product` share: their items are their children, and each step has a span and a type."""

    def children(self):
        return self.items

    def step_span(self, k: int) -> Optional[Span]:
        """Where step ``k`` (``... ops[k] items[k + 1]``) is in the source (the whole chain if unknown)."""
        return self.step_spans[k] if k < len(self.step_spans) else self.span

    def step_types(self) -> list[Ty]:
        """:func:`chain_types` of this chain (computed once)."""
        try:
            return object.__getattribute__(self, "_tys")
        except AttributeError:
            tys = chain_types(self.items, self.ops)
            object.__setattr__(self, "_tys", tys)
            return tys


@_node
class Sum(_Chain, Node):
    """``items[0] ops[0] items[1] ops[1] ...`` with ``ops`` of ``+`` and ``-``, evaluated left to right.

    ``len(ops) == len(items) - 1``; the same value as the left-nested
    :class:`Bin` chain ``((items[0] ops[0] items[1]) ops[1] items[2]) ...``.
    """

    items: tuple
    ops: tuple
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)
    #: The span of each step (``items[0] .. items[k + 1]``), for diagnostics about step ``k``.
    step_spans: tuple = field(default=(), compare=False, repr=False)


@_node
class Product(_Chain, Node):
    """``items[0] ops[0] items[1] ...`` with ``ops`` of ``*``, ``/``, ``//`` and ``%``, evaluated left to right.

    Each step has the type :func:`chain_types` gives it (as the left-nested
    :class:`Bin` chain it stands for would).
    """

    items: tuple
    ops: tuple
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)
    #: The span of each step (``items[0] .. items[k + 1]``), for diagnostics about step ``k``.
    step_spans: tuple = field(default=(), compare=False, repr=False)


@_node
class Cases(Node):
    """``if tests[0] then values[0] else if tests[1] then values[1] ... else default``.

    The first test that holds chooses its value; the same value as the
    nested :class:`If` chain it stands for.
    """

    tests: tuple
    values: tuple
    default: Node
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)

    def children(self):
        return self.tests + self.values + (self.default,)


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
class FamilyVar(Node):
    """The variable of an outcome family (``for r in S: ...``), evaluated for every member at once.

    It takes each of ``values`` (IR values) along its own array axis: axis
    ``axis`` of the ``n_axes`` leading axes an outcome family adds in front of
    the states' axes (see :mod:`mdpdsl.lower.evaluation`).  Two variables with
    the same values on the same axis are the same node, so memoised
    evaluation can share them.
    """

    name: str
    values: tuple
    axis: int
    n_axes: int
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)


@_node
class Next(Node):
    """``x'`` in a reward: the value of state component ``cid`` in the successor state.

    Lowering replaces it, outcome by outcome, by the outcome's update of the
    component (or the component itself when the outcome keeps it), see
    :func:`successor_substitute`.
    """

    cid: int
    ty: Ty
    span: Optional[Span] = field(default=None, compare=False, repr=False)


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
    """The state components an expression (syntactically) reads (computed once per node object)."""
    if node is None:
        return frozenset()
    try:
        return object.__getattribute__(node, "_reads")
    except AttributeError:
        got = frozenset(n.cid for n in walk(node) if isinstance(n, Comp))
        object.__setattr__(node, "_reads", got)  # like the hash: not a field, not compared, not pickled
        return got


def uses_action(node: Optional[Node]) -> bool:
    return node is not None and any(isinstance(n, ActionIs) for n in walk(node))


def reads_successor(node: Optional[Node]) -> bool:
    """Whether an expression reads a successor value (``x'``, :class:`Next`)."""
    return node is not None and any(isinstance(n, Next) for n in walk(node))


def uses_family_var(node: Optional[Node]) -> bool:
    """Whether an expression reads an outcome family's variable (:class:`FamilyVar`)."""
    return node is not None and any(isinstance(n, FamilyVar) for n in walk(node))


def rebuild(node: Node, replace_leaf, memo: Optional[dict] = None) -> Node:
    """``node`` with every sub-node ``n`` for which ``replace_leaf(n)`` is not ``None`` replaced by that value.

    Nodes are rebuilt bottom-up (unchanged sub-trees are kept as they are);
    ``memo`` (node -> rebuilt node) shares work between calls.
    """
    memo = {} if memo is None else memo
    got = memo.get(node)
    if got is not None:
        return got
    out = replace_leaf(node)
    if out is None:
        changes = {}
        for f in fields(node):
            if not f.compare:
                continue
            v = getattr(node, f.name)
            if isinstance(v, Node):
                nv = rebuild(v, replace_leaf, memo)
                if nv is not v:
                    changes[f.name] = nv
            elif isinstance(v, tuple) and v and all(isinstance(x, Node) for x in v):
                nv = tuple(rebuild(x, replace_leaf, memo) for x in v)
                if any(a is not b for a, b in zip(nv, v, strict=True)):
                    changes[f.name] = nv
        out = replace(node, **changes) if changes else node
    memo[node] = out
    return out


def successor_substitute(node: Node, updates: dict, memo: Optional[dict] = None) -> Node:
    """``node`` with each successor read ``Next(cid)`` replaced by ``updates[cid]`` (else by ``Comp(cid)``).

    ``updates`` are an outcome's ``{cid: new value}``; the result is an
    expression of the current state (and the outcome family's variables).
    """
    def leaf(n):
        if type(n) is Next:
            new = updates.get(n.cid)
            return new if new is not None else Comp(n.cid, n.ty, n.span)
        return None

    return rebuild(node, leaf, memo)


# --------------------------------------------------------------------- model


@record
class Component(Record, ValueDomain):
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


@record(frozen=True)
class OutcomeFamily(Record):
    """The variables of an outcome family ``for r in R, q in Q: PROB : UPDATES``, outermost first.

    The family has one member per combination of the variables' values
    (``size`` in all), in row-major order of :attr:`shape`.
    """

    vars: tuple  # of FamilyVar, vars[i].axis == i

    @property
    def shape(self) -> tuple:
        return tuple(len(v.values) for v in self.vars)

    @property
    def size(self) -> int:
        n = 1
        for v in self.vars:
            n *= len(v.values)
        return n


@record
class OutcomeIR(Record):
    prob: Node
    updates: dict  # cid -> Node (new value)
    span: Optional[Span]
    #: An outcome family: ``prob`` and ``updates`` read its :class:`FamilyVar` nodes (``None``: one outcome).
    family: Optional[OutcomeFamily] = None

    @property
    def count(self) -> int:
        """How many outcomes this stands for (the members of a family, else 1)."""
        return 1 if self.family is None else self.family.size


def outcome_slots(action: "ActionIR") -> int:
    """The number of outcomes of an action, each family member counted (the width of its successor arrays)."""
    return sum(o.count for o in action.outcomes)


@record
class ActionIR(Record):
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


@record
class RewardTerm(Record):
    name: str  # e.g. "drilling[a]"
    tag: Optional[str]  # "tgts" | "obst" | None
    family: str
    index: tuple
    index_value: tuple
    index_set: Optional[str]
    value: Node  # already multiplied by its guard
    actions: Optional[frozenset]  # None = every action
    span: Optional[Span]


@record
class LabelIR(Record):
    """One label: a named set of states (``label NAME = EXPR``; one per member of a family ``label NAME[k in S]``).

    ``name`` is the member's name (``sampled[crater]``), ``family`` the declared
    name, ``node`` the boolean condition.
    """

    name: str
    family: str
    index: tuple
    index_value: tuple
    index_set: Optional[str]
    node: Node
    span: Optional[Span]


@record
class HeuristicIR(Record):
    discount_mode: str = "per_step"  # or "per_leg"
    reward: Optional[Node] = None
    legs: dict = field(default_factory=dict)  # target value -> OutcomeIR-like {cid: Node}
    finish: Optional[dict] = None
    arrive: dict = field(default_factory=dict)  # target value -> Node
    target_set: Optional[str] = None
    spans: dict = field(default_factory=dict)


@record(frozen=True)
class DataFileRecord(Record):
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


@record
class ModelIR(Record):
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
    #: The labels, in declaration order (family members in set order).
    labels: list = field(default_factory=list)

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
