"""Generated kernels: a lowered model translated to numba source, one scalar pass per state.

:func:`generate` turns a model's IR (terminal condition, guards, outcome
probabilities, updates, rewards) into the source of a Python module whose
functions, compiled by numba (:mod:`mdpdsl.lower.jit`), walk a range of state
codes and, per state, evaluate every action family's section in declaration
order: its guard, its outcomes' probabilities and successor codes (sorted,
equal successors merged, exactly as :func:`~mdpdsl.lower.assembly.canonical_outcomes`
stores CSR rows) and its reward.  There are no full-size temporaries: each
state's values live in registers, and a mode's only memory traffic is its
outputs.  The modes (one function each):

``count``   terminal, availability, rewards, the number of transitions;
``fill``    the CSR rows (``indptr``, ``indices``, ``data``) at a given offset;
``check``   the model checks only;
``backup``  the Bellman backup of the states from successor values in a
            buffer of clock layers (matrix-free backward induction);
``sweep``   one Jacobi value-iteration sweep (matrix-free, clock-free models).

An outcome family (``for r in S: ...``) is a loop over its members in slot order;
its sub-expressions that read only the family's variables are evaluated by numpy
when generating (:class:`_FamilyConstants`) and read from an array per member.

The arithmetic is the numpy evaluator's (:mod:`mdpdsl.evaluate`), operation by
operation and in the same order, so both give identical matrices.  The model
checks (E400-E407) are *flags*: a function that meets a fault or a violated
check stores the state's code in ``bad`` and returns ``-1``, and the caller
re-evaluates that block with the numpy evaluator, which produces the
diagnostic (or, if the flag was over-cautious, the block's rows).  A
sub-expression that can fault is evaluated only where numpy's fault search
looks at it (``if``/``and``/``or`` guard their operands), so the kernel never
misses a fault and flags clean states only where the numpy search would too.

The generator declines (:class:`Unsupported`) anything it does not know: an
unknown IR node, operator, function or field, or a fault rule of the numpy
evaluator it does not mirror.  The numpy evaluator, the reference
implementation, is then used instead.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Optional

import numpy as np

from .. import ir
from ..evaluate import Evaluator
from .checks import PROB_TOLERANCE

__all__ = ["GENERATOR_VERSION", "MODES", "STEP_MODES", "Unsupported", "KernelSource", "generate", "generate_step",
           "reward_applies"]

#: Bumped whenever the generated code changes meaning (it is part of every kernel's cache key).
GENERATOR_VERSION = 2

#: The generated functions, by mode (see the module docstring).
MODES = ("count", "fill", "check", "backup", "sweep")
#: The function of a flat-step module (:func:`generate_step`).
STEP_MODES = ("step",)

#: ``in {...}`` with more integer members than this is a binary search in a sorted key array.
_INLINE_MEMBERS = 16

#: Fields of the IR dataclasses whose meaning the generator knows.  A field it does not know
#: that carries a value makes it decline: a construct added later must not be compiled wrongly.
_KNOWN_FIELDS = {
    ir.ModelIR: {"name", "path", "text", "discount", "params", "sets", "tables", "components", "actions", "rewards",
                 "terminal", "init_predicate", "goals", "goal_set", "heuristic", "families", "spans", "data_files"},
    ir.Component: {"cid", "name", "family", "index", "index_value", "index_set", "kind", "lo", "size", "enum_set",
                   "labels", "tag", "is_clock", "init", "span", "ty"},
    ir.ActionIR: {"aid", "name", "family", "index", "index_value", "index_set", "guard", "outcomes", "span",
                  "guard_span"},
    ir.OutcomeIR: {"prob", "updates", "span", "family"},
    ir.RewardTerm: {"name", "tag", "family", "index", "index_value", "index_set", "value", "actions", "span"},
}


class Unsupported(Exception):
    """The model uses something the generator does not translate; the numpy evaluator is used instead."""


@dataclass(frozen=True)
class KernelSource:
    """A generated kernel module and what its functions need.

    Attributes
    ----------
    source:
        The module's Python source.
    key:
        Hex SHA-256 of the source: the name of its cache file.
    data:
        Constant arrays (tables, membership keys) passed to every function
        right after ``lo, hi``.
    n_actions, max_outcomes:
        ``A`` and the most outcomes of an action (the scratch size).
    deterministic:
        Every action has one outcome of probability 1 (each row has at most one entry).
    modes:
        The module's functions (:data:`MODES`, or :data:`STEP_MODES` for :func:`generate_step`).
    """

    source: str
    key: str
    data: tuple
    n_actions: int
    max_outcomes: int
    deterministic: bool
    modes: tuple = MODES


# --------------------------------------------------------------------- checks of the IR


def _is_empty(value) -> bool:
    if value is None or value is False:
        return True
    if isinstance(value, np.ndarray):
        return value.size == 0
    try:
        return len(value) == 0
    except TypeError:
        return False


def _check_fields(obj) -> None:
    known = _KNOWN_FIELDS[type(obj)]
    for f in dataclasses.fields(obj):
        if f.name not in known and not _is_empty(getattr(obj, f.name)):
            raise Unsupported(f"{type(obj).__name__}.{f.name} is not supported by the kernel generator")


def _check_model(mir: ir.ModelIR) -> None:
    for obj in [mir, *mir.components, *mir.actions, *(o for a in mir.actions for o in a.outcomes), *mir.rewards]:
        if type(obj) not in _KNOWN_FIELDS:
            raise Unsupported(f"{type(obj).__name__} is not supported by the kernel generator")
        _check_fields(obj)
    for c in mir.components:
        if c.kind not in ("range", "bool", "enum"):
            raise Unsupported(f"component kind {c.kind!r}")
    for a in mir.actions:
        for o in a.outcomes:
            if o.family is not None:
                for var in o.family.vars:
                    _family_values(var)  # declines values it cannot loop over
            for cid, node in o.updates.items():
                comp = mir.components[cid]
                want = {"bool": "bool", "enum": "enum", "range": "int"}[comp.kind]
                if node.ty.kind != want and not (want == "enum" and node.ty.kind == "int"):
                    raise Unsupported(f"update of {comp.name} has type {node.ty}")


_OWN_FAULT = {
    ir.Bin: lambda n: n.op in ("/", "//", "%") or (n.op == "^" and n.ty.kind == "real"),
    ir.Product: lambda n: any(op in ("/", "//", "%") for op in n.ops),
    ir.Fn: lambda n: n.name == "sqrt",
    ir.Lookup: lambda n: True,
    ir.Select: lambda n: True,
}


class _Faults:
    """Which nodes can fault — by the generator's own rules, checked against the numpy evaluator's."""

    def __init__(self, tables: dict, bounds=None):
        self.memo: dict = {}
        # The lowering's static bounds: a result they keep inside the 64-bit range needs no overflow
        # check (E407); one they cannot bound is a fault the generator does not mirror, so it declines.
        self.numpy = Evaluator(tables, _no_state, bounds=bounds)

    def uses_action(self, node: ir.Node) -> bool:
        """Whether ``node`` reads ``action`` (memoised: the emitters ask for every node they meet)."""
        return self.numpy.node_uses_action(node)

    def assume_fault_free(self, node: ir.Node) -> None:
        """A node whose values were evaluated apart (a family constant): it faults nowhere, on either side."""
        self.memo[node] = False
        self.numpy.assume_fault_free(node)

    def faulty(self, node: ir.Node) -> bool:
        got = self.memo.get(node)
        if got is None:
            rule = _OWN_FAULT.get(type(node))
            got = bool(rule is not None and rule(node)) or any(self.faulty(c) for c in node.children())
            self.memo[node] = got
        return got

    def verify(self, node: ir.Node) -> None:
        """Decline when the numpy evaluator knows a fault of ``node`` that the generator does not mirror."""
        if self.numpy.can_fault(node) and not self.faulty(node):
            raise Unsupported("the numpy evaluator checks a fault the kernel generator does not know")


def _no_state(cid):  # pragma: no cover - the fault analysis never evaluates
    raise KeyError(cid)


# --------------------------------------------------------------------- outcome families


def _family_values(var: ir.FamilyVar) -> np.ndarray:
    """The values of an outcome family's variable as an array (integers, enumeration ordinals or bools)."""
    values = var.values
    if var.ty.kind in ("int", "enum") and all(
            isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in values):
        return np.array(values, dtype=np.int64)
    if var.ty.kind == "bool" and all(isinstance(v, (bool, np.bool_)) for v in values):
        return np.array(values, dtype=np.bool_)
    raise Unsupported(f"an outcome family over values of type {var.ty}")


class _FamilyConstants:
    """The sub-expressions of outcome families that read the family's variables and nothing of the state.

    Such a node has one value per member, whatever the state: numpy evaluates it here, once, on the family's
    axes — the very arrays (and operations) the numpy evaluator's block evaluation makes of it — and the kernel
    reads ``data[member]``.  So probability helpers (``binomial_pmf(r, 2, p)``), tables of a family variable
    and all their arithmetic cost the kernel nothing and round as numpy does.  A node that faults at some
    member (E405-E407, wherever numpy's fault search would look) is left to the kernel, which checks it as
    any expression (or declines it).
    """

    def __init__(self, tables: dict, bounds):
        self.numpy = Evaluator(tables, _no_state, bounds=bounds)
        self.axes_memo: dict = {}
        #: node -> (its values, raveled over the family axes it reads, and those axes, ascending)
        self.values: dict[ir.Node, tuple[np.ndarray, tuple]] = {}
        self.seen: set = set()

    def axes(self, node: ir.Node) -> Optional[frozenset]:
        """The family axes ``node`` reads, or ``None`` when it reads the state (or the action, or a successor)."""
        got = self.axes_memo.get(node, False)
        if got is not False:
            return got
        t = type(node)
        if t is ir.FamilyVar:
            got = frozenset((node.axis,))
        elif t is ir.Comp or t is ir.ActionIs or t is ir.Next:
            got = None
        else:
            got = frozenset()
            for c in node.children():
                sub = self.axes(c)
                if sub is None:
                    got = None
                    break
                got = got | sub
        self.axes_memo[node] = got
        return got

    def collect(self, root: ir.Node) -> None:
        """Evaluate the largest fault-free family constants of ``root`` (stack-based: IR trees can be deep)."""
        stack = [root]
        while stack:
            node = stack.pop()
            if node in self.seen:
                continue
            self.seen.add(node)
            axes = self.axes(node)
            if axes and type(node) is not ir.FamilyVar and self._evaluate(node, axes):
                continue
            stack.extend(node.children())

    def _evaluate(self, node: ir.Node, axes: frozenset) -> bool:
        if node.ty.kind not in ("int", "enum", "real", "bool") or self.numpy.find_fault(node, True) is not None:
            return False
        var = next(n for n in ir.walk(node) if type(n) is ir.FamilyVar)
        lengths = {n.axis: len(n.values) for n in ir.walk(node) if type(n) is ir.FamilyVar}
        shape = tuple(lengths.get(a, 1) for a in range(var.n_axes))
        dtype = {"real": np.float64, "bool": np.bool_}.get(node.ty.kind, np.int64)
        value = np.asarray(self.numpy.value(node))
        if value.dtype != dtype and not (dtype is np.int64 and value.dtype.kind == "i"):
            return False  # not the dtype the numpy evaluator computes in: leave it to the kernel
        flat = np.ascontiguousarray(np.broadcast_to(value, shape), dtype=dtype).reshape(-1)
        self.values[node] = (flat, tuple(sorted(axes)))
        return True


# --------------------------------------------------------------------- the model's plan


class _Plan:
    """Model-wide facts the emitters share: layout, constant arrays, which nodes can fault."""

    def __init__(self, low, extra_roots=()):
        mir = low.ir
        self.low = low
        self.mir = mir
        self.comps = mir.components
        self.order = list(low.order)  # outermost first
        self.strides = [int(s) for s in low.strides]
        self.A = low.n_actions
        self.O = max(low.max_outcomes, 1)
        self.faults = _Faults(mir.tables, getattr(low, "bounds", None))
        self.data: list[np.ndarray] = []
        self.data_names: list[str] = []
        self.table_arg: dict[str, str] = {}
        self.keys_arg: dict[ir.Node, str] = {}
        self.powers: dict[ir.Node, tuple] = {}  # constant ^ integer: its table, lowest exponent, size
        self._power_data: dict = {}  # (base, lowest exponent, size) -> the same, one table each
        if any(low.reward_total_can_overflow(aid) for aid in range(self.A)):
            # numpy reports a reward total beyond the 64-bit reals (E407); the kernels do not check sums.
            raise Unsupported("reward totals the static bounds cannot keep finite")
        self.roots = self._roots() + list(extra_roots)
        self.families = _FamilyConstants(mir.tables, getattr(low, "bounds", None))
        self.constants: dict[ir.Node, tuple[str, tuple]] = {}  # family constant -> (its data, its axes)
        self.family_data: dict[ir.FamilyVar, str] = {}  # a family variable's values, unless a range
        self._family_use: dict = {}
        self._family_roots()
        for root in self.roots:
            self.faults.verify(root)
            self._register(root)

    def _family_roots(self) -> None:
        """The family constants (:class:`_FamilyConstants`) of the outcome families' probabilities and updates."""
        for a in self.mir.actions:
            for o in a.outcomes:
                if o.family is None:
                    continue
                for var in o.family.vars:
                    values = _family_values(var)
                    contiguous = values.dtype == np.int64 and np.array_equal(values, values[0] + np.arange(values.size))
                    if not contiguous and var not in self.family_data:
                        self.family_data[var] = self._add(values)
                for node in (o.prob, *o.updates.values()):
                    self.families.collect(node)
        for node, (values, axes) in self.families.values.items():
            self.constants[node] = (self._add(values), axes)
            self.faults.assume_fault_free(node)

    def valid_probability(self, node: ir.Node) -> bool:
        """Whether ``node`` is a family constant whose every member's value is in [0, 1] (no E402 to check)."""
        got = self.constants.get(node)
        if got is None:
            return False
        values = self.families.values[node][0].astype(np.float64)
        return bool(np.all((values >= 0.0) & (values <= 1.0)))

    def uses_family(self, node: ir.Node) -> bool:
        """Whether ``node`` reads an outcome family's variable."""
        got = self._family_use.get(node)
        if got is None:
            got = type(node) is ir.FamilyVar or any(self.uses_family(c) for c in node.children())
            self._family_use[node] = got
        return got

    def walk(self, root: ir.Node):
        """:func:`~mdpdsl.ir.walk` that does not enter family constants (the kernel reads their values)."""
        stack = [root]
        while stack:
            n = stack.pop()
            yield n
            if n not in self.constants:
                stack.extend(reversed(n.children()))

    def _roots(self) -> list[ir.Node]:
        mir = self.mir
        roots = [mir.terminal] if mir.terminal is not None else []
        for a in mir.actions:
            if a.guard is not None:
                roots.append(a.guard)
            for o in a.outcomes:
                roots.append(o.prob)
                roots.extend(o.updates.values())
        roots.extend(t.value for t in mir.rewards)
        return roots

    def _register(self, root: ir.Node) -> None:
        for node in self.walk(root):
            t = type(node)
            if t is ir.Lookup and node.table not in self.table_arg:
                table = self.mir.tables[node.table]
                arr = np.ascontiguousarray(table.array)
                want = {"int": "i", "enum": "i", "real": "f", "bool": "b"}.get(node.ty.kind)
                if arr.ndim != len(table.domains) or want is None or arr.dtype.kind != want:
                    raise Unsupported(f"table {node.table} of dtype {arr.dtype} read as {node.ty}")
                if want == "i" and arr.dtype != np.int64:
                    raise Unsupported(f"table {node.table} of dtype {arr.dtype}")
                self.table_arg[node.table] = self._add(arr)
            elif t is ir.InValues and node not in self.keys_arg and _keyed(node):
                self.keys_arg[node] = self._add(_member_keys(node)[0])
            elif t is ir.Bin and node.op == "^" and node.ty.kind == "real" and node not in self.powers:
                table = _power_table(node, self.low)
                if table is not None:
                    key = (float(node.left.value), table[1], table[0].size)
                    if key not in self._power_data:
                        self._power_data[key] = (self._add(table[0]), table[1], table[0].size)
                    self.powers[node] = self._power_data[key]

    def _add(self, arr: np.ndarray) -> str:
        name = f"data{len(self.data)}"
        self.data.append(arr)
        self.data_names.append(name)
        return name


#: A real power of a constant base is a table when its integer exponent takes at most this many values.
_POWER_TABLE = 1 << 16


def _power_table(node: ir.Bin, low) -> Optional[tuple[np.ndarray, int]]:
    """``base ^ k`` for a constant real base and every integer ``k`` the exponent can take (static bounds),
    computed as the numpy evaluator computes it: numpy's power of a 0-d base and an array of exponents is
    its vectorised routine, which rounds otherwise than libm's ``pow`` (0.8 ^ 2 is 0.64 there,
    0.6400000000000001 from ``pow``).  ``None`` where there is no such table (or 0 may meet a negative
    exponent: E405)."""
    base, exp = node.left, node.right
    bounds = getattr(low, "bounds", None)
    if type(base) is not ir.Lit or base.ty.kind not in ("int", "real") or exp.ty.kind != "int" or bounds is None:
        return None
    got = bounds.of(exp)
    if got is None:
        return None
    lo, hi = int(got[0]), int(got[1])
    if hi - lo + 1 > _POWER_TABLE or (float(base.value) == 0.0 and lo < 0):
        return None
    with np.errstate(all="ignore"):
        table = np.power(np.asarray(base.value, dtype=np.float64), np.arange(lo, hi + 1, dtype=np.int64))
    return np.ascontiguousarray(table, dtype=np.float64), lo


def _keyed(node: ir.InValues) -> bool:
    members = node.members
    return len(members) > _INLINE_MEMBERS and all(
        isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for m in members for v in m)


def _member_keys(node: ir.InValues):
    """Sorted mixed-radix keys of an integer membership set, with each position's ``lo`` and span."""
    cols = np.array(sorted(node.members), dtype=np.int64).reshape(len(node.members), len(node.items))
    lo, hi = cols.min(axis=0), cols.max(axis=0)
    span = hi - lo + 1
    keys = np.zeros(len(cols), dtype=np.int64)
    for j in range(cols.shape[1]):
        keys = keys * span[j] + (cols[:, j] - lo[j])
    return np.unique(keys), lo, span


# --------------------------------------------------------------------- literals and types


def _literal(value, ty: ir.Ty) -> str:
    kind = ty.kind
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_, int, np.integer)):
            raise Unsupported(f"bool literal {value!r}")
        return "True" if bool(value) else "False"
    if kind in ("int", "enum"):
        if isinstance(value, (float, np.floating)):
            if not float(value).is_integer():
                raise Unsupported(f"int literal {value!r}")
            value = int(value)
        if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
            raise Unsupported(f"int literal {value!r}")
        v = int(value)
        if not -(2**63) <= v < 2**63:
            raise Unsupported(f"int literal {v} out of int64 range")
        return f"({v})" if v < 0 else str(v)
    if kind == "real":
        if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, (bool, np.bool_)):
            raise Unsupported(f"real literal {value!r}")
        return _float_literal(float(value))
    raise Unsupported(f"literal of type {ty}")


def _float_literal(x: float) -> str:
    if math.isnan(x):
        return "np.nan"
    if math.isinf(x):
        return "np.inf" if x > 0 else "(-np.inf)"
    text = repr(x)
    return f"({text})" if text.startswith("-") else text


def _number(ty: ir.Ty) -> bool:
    return ty.kind in ("int", "real")


def _within(node: ir.Node, comp: ir.Component, comps) -> bool:
    """Whether an update's value is in its component's domain in every state (so it needs no check)."""
    got = _interval(node, comps)
    return got is not None and comp.lo <= got[0] and got[1] <= comp.lo + comp.size - 1


def _interval(node: ir.Node, comps) -> Optional[tuple[int, int]]:
    """Bounds of an integer expression over every state, when simple interval arithmetic finds them."""
    t = type(node)
    if node.ty.kind not in ("int", "enum"):
        return None
    if t is ir.Lit:
        v = node.value
        return (int(v), int(v)) if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) else None
    if t is ir.Comp:
        c = comps[node.cid]
        return (c.lo, c.lo + c.size - 1) if c.kind in ("range", "enum") else None
    if t is ir.FamilyVar:
        values = [int(v) for v in node.values]
        return (min(values), max(values)) if values else None
    if t is ir.If:
        a, b = _interval(node.then, comps), _interval(node.orelse, comps)
        return None if a is None or b is None else (min(a[0], b[0]), max(a[1], b[1]))
    if t is ir.Fn and node.name in ("min", "max") and node.args:
        got = [_interval(a, comps) for a in node.args]
        if any(g is None for g in got):
            return None
        pick = min if node.name == "min" else max
        return (pick(g[0] for g in got), pick(g[1] for g in got))
    if t is ir.Bin and node.op in ("+", "-"):
        a, b = _interval(node.left, comps), _interval(node.right, comps)
        if a is None or b is None:
            return None
        return (a[0] + b[0], a[1] + b[1]) if node.op == "+" else (a[0] - b[1], a[1] - b[0])
    return None


# --------------------------------------------------------------------- expressions


class _Emitter:
    """Statements of one kernel function: expressions with scoped memoisation, checks as flags."""

    def __init__(self, plan: _Plan, mode: str):
        self.plan = plan
        self.mode = mode
        self.lines: list[str] = []
        self.depth = 0
        self.scopes: list[dict] = [{}]
        self.action: Optional[int] = None  # reward context: the action ActionIs tests
        self.shared: Optional[str] = None  # the successor code's part every outcome shares (_shared_delta)
        self.shared_layer: Optional[str] = None  # ... its clock digit, if the clock is among it
        self.shared_cids: set = set()
        self.pending = False  # a check was emitted since the last settle()
        self.checked = False  # any check was emitted for this state
        self.n_tmp = 0
        self.family_vars: dict[ir.FamilyVar, str] = {}  # inside an outcome family's loops: its variables' names
        self.member_sizes: list[int] = []  # ... and the members along each of its axes (loop ``fm<axis>``)

    # ---------------------------------------------------------------- text
    def w(self, text: str) -> None:
        self.lines.append("    " * self.depth + text)

    def open(self, header: str) -> None:
        """Write ``header`` and indent what follows, in a scope of its own, until :meth:`close`."""
        self.w(header)
        self.depth += 1
        self.scopes.append({})

    def close(self, n: int = 1) -> None:
        """End the ``n`` innermost blocks that :meth:`open` began."""
        for _ in range(n):
            self.scopes.pop()
            self.depth -= 1

    @contextmanager
    def block(self, header: str) -> Iterator[None]:
        self.open(header)
        try:
            yield
        finally:
            self.close()

    def tmp(self) -> str:
        self.n_tmp += 1
        return f"_t{self.n_tmp}"

    def fail_if(self, cond: str) -> None:
        """A model check: flag the state where ``cond`` (branch-free) holds.

        Checks are combined into the state's flag ``f`` and tested at the next
        :meth:`settle`, so a state takes one branch for all of them; whatever
        a flagged state computes meanwhile is memory-safe and thrown away.
        """
        self.w(f"f = f | ({cond})")
        self.pending = self.checked = True

    def fail(self) -> None:
        """Flag the state unconditionally (where this statement is reached)."""
        self.w("f = True")
        self.pending = self.checked = True

    def settle(self, force: bool = False) -> None:
        """Give up a flagged state here (before anything that needs valid values)."""
        if self.pending or (force and self.checked):
            with self.block("if f:"):
                self.w("return _flag(bad, code, 1)")
            self.pending = False

    # ---------------------------------------------------------------- values
    def key(self, node: ir.Node):
        return (node, self.action) if self.plan.faults.uses_action(node) else node

    def val(self, node: ir.Node) -> str:
        """An expression (a name or a literal) for ``node``'s value, emitting what it needs first."""
        t = type(node)
        if t is ir.Lit:
            return _literal(node.value, node.ty)
        if t is ir.Comp:
            return f"v{node.cid}"
        if t is ir.ActionIs:
            return "True" if self.action is not None and self.action in node.actions else "False"
        if t is ir.FamilyVar:
            got = self.family_vars.get(node)
            if got is None:
                raise Unsupported("an outcome family's variable outside its family")
            return got
        key = self.key(node)
        for scope in reversed(self.scopes):
            got = scope.get(key)
            if got is not None:
                return got
        handler = _constant if node in self.plan.constants else _HANDLERS.get(t)
        if handler is None:
            raise Unsupported(f"IR node {t.__name__}")
        expr = handler(self, node)
        name = self.tmp()
        self.w(f"{name} = {expr}")
        self.scopes[-1][key] = name
        return name

    def member_index(self, axes) -> str:
        """The position of the current family member in an array over the family axes ``axes`` (row-major)."""
        terms, stride = [], 1
        for a in sorted(axes, reverse=True):
            terms.append(f"fm{a}" if stride == 1 else f"fm{a} * {stride}")
            stride *= self.member_sizes[a]
        return " + ".join(reversed(terms)) if terms else "0"

    def as_ty(self, expr: str, ty: ir.Ty) -> str:
        return f"float({expr})" if ty.kind == "real" else expr

    def faulty(self, node: ir.Node) -> bool:
        return self.plan.faults.faulty(node)


def _constant(e: _Emitter, n: ir.Node) -> str:
    """A family constant: its value at the current member, evaluated by numpy when generating."""
    data, axes = e.plan.constants[n]
    if not e.member_sizes:
        raise Unsupported("an outcome family's constant outside its family")
    return f"{data}[{e.member_index(axes)}]"


def _cmp(e: _Emitter, n: ir.Cmp) -> str:
    if n.op not in ("==", "!=", "<", "<=", ">", ">="):
        raise Unsupported(f"comparison {n.op}")
    return f"({e.val(n.left)} {n.op} {e.val(n.right)})"


def _logic(e: _Emitter, n) -> str:
    """``and`` / ``or``: short-circuit statements when an operand can fault (numpy looks at item i only
    where the items before it let it matter), else the values of all items combined."""
    if any(i.ty.kind != "bool" for i in n.items):
        raise Unsupported("and/or of non-bool operands")
    word = "and" if type(n) is ir.And else "or"
    if not e.faulty(n):  # no operand can fault: combine all values without branches, as numpy does
        return "(" + (" & " if word == "and" else " | ").join(e.val(i) for i in n.items) + ")"
    res = e.tmp()
    e.w(f"{res} = {e.val(n.items[0])}")
    opened = 0
    for item in n.items[1:]:
        e.open(f"if {res}:" if word == "and" else f"if not {res}:")
        opened += 1
        e.w(f"{res} = {e.val(item)}")
    e.close(opened)
    return res


def _un(e: _Emitter, n: ir.Un) -> str:
    if n.op == "not":
        if n.operand.ty.kind != "bool":
            raise Unsupported("not of a non-bool")
        return f"(not {e.val(n.operand)})"
    if n.op == "neg":
        if not _number(n.operand.ty):
            raise Unsupported("negation of a non-number")
        return f"(-{e.val(n.operand)})"
    raise Unsupported(f"unary {n.op}")


def _bin(e: _Emitter, n: ir.Bin) -> str:
    power = e.plan.powers.get(n)
    if power is not None:  # a constant to an integer power: numpy's value from its table (see _power_table)
        data, lo, size = power
        k = e.val(n.right)  # within the static bounds; clamped all the same, a flagged state reads inside
        return f"{data}[min(max({k} - ({lo}), 0), {size - 1})]"
    return _arith(e, n.op, e.val(n.left), e.val(n.right), n.left.ty, n.right.ty, n.ty)


def _chain(e: _Emitter, n) -> str:
    """A :class:`~mdpdsl.ir.Sum` or :class:`~mdpdsl.ir.Product`: its binary steps left to right, as numpy takes them."""
    tys = n.step_types()
    acc = e.val(n.items[0])
    for k, (op, item) in enumerate(zip(n.ops, n.items[1:], strict=True)):
        step = _arith(e, op, acc, e.val(item), tys[k], item.ty, tys[k + 1])
        if k + 1 < len(n.ops):
            acc = e.tmp()
            e.w(f"{acc} = {step}")
        else:
            acc = step
    return acc


def _cases(e: _Emitter, n: ir.Cases) -> str:
    """``if t0 then v0 else if t1 then v1 ... else d``: the first test that holds picks its value."""
    if any(t.ty.kind != "bool" for t in n.tests):
        raise Unsupported("if of a non-bool test")
    if not e.faulty(n):
        out = e.as_ty(e.val(n.default), n.ty)
        for test, val in zip(reversed(n.tests), reversed(n.values), strict=True):
            out = f"({e.as_ty(e.val(val), n.ty)} if {e.val(test)} else {out})"
        return out
    res = e.tmp()
    opened = 0
    for test, val in zip(n.tests, n.values, strict=True):
        t = e.val(test)
        with e.block(f"if {t}:"):
            e.w(f"{res} = {e.as_ty(e.val(val), n.ty)}")
        e.open("else:")
        opened += 1
    e.w(f"{res} = {e.as_ty(e.val(n.default), n.ty)}")
    e.close(opened)
    return res


def _arith(e: _Emitter, op: str, a: str, b: str, left: ir.Ty, right: ir.Ty, ty: ir.Ty) -> str:
    """``a op b`` for operands of types ``left`` and ``right`` and a result of type ``ty`` (numpy's rules)."""
    if not (_number(left) and _number(right)):
        raise Unsupported(f"arithmetic {op} on {left} and {right}")
    integer = ty.kind == "int"
    if integer and (left.kind != "int" or right.kind != "int"):
        raise Unsupported("integer arithmetic on reals")
    if op in ("+", "-", "*"):
        return f"({a} {op} {b})"
    if op in ("/", "//", "%"):
        e.fail_if(f"{b} == 0")  # E405: division by zero
        return f"({a} {op} {b})"
    if op == "^":
        if integer:
            return f"_ipow({a}, {b})"
        if e.mode == "step":
            # numpy's power of arrays is its own SIMD routine, not libm's pow: 0.8 ^ 2 is 0.64 over an array,
            # 0.6400000000000001 from pow (and from numpy on a scalar).  The flat step must be numpy's.
            raise Unsupported("a real power (numpy's array power rounds otherwise than pow)")
        fa, fb = e.tmp(), e.tmp()
        e.w(f"{fa} = float({a})")
        e.w(f"{fb} = float({b})")
        e.fail_if(f"({fa} == 0.0) & ({fb} < 0.0)")  # E405: 0 to a negative power
        e.fail_if(f"({fa} < 0.0) & (({fb} % 1.0) != 0.0)")  # E407: negative to a fractional power
        return f"({fa} ** {fb})"
    raise Unsupported(f"operator {op}")


def _if(e: _Emitter, n: ir.If) -> str:
    if n.test.ty.kind != "bool":
        raise Unsupported("if of a non-bool test")
    if not e.faulty(n):
        then, orelse = e.as_ty(e.val(n.then), n.ty), e.as_ty(e.val(n.orelse), n.ty)
        return f"({then} if {e.val(n.test)} else {orelse})"
    test = e.val(n.test)
    res = e.tmp()
    with e.block(f"if {test}:"):
        e.w(f"{res} = {e.as_ty(e.val(n.then), n.ty)}")
    with e.block("else:"):
        e.w(f"{res} = {e.as_ty(e.val(n.orelse), n.ty)}")
    return res


def _fn(e: _Emitter, n: ir.Fn) -> str:
    name = n.name
    args = [e.val(a) for a in n.args]
    if name in ("min", "max"):
        if not args or not all(_number(a.ty) for a in n.args):
            raise Unsupported(f"{name} of non-numbers")
        real = n.ty.kind == "real"
        if not real and any(a.ty.kind != "int" for a in n.args):
            raise Unsupported(f"integer {name} of reals")
        pick = ("_fmin" if name == "min" else "_fmax") if real else name
        out = e.as_ty(args[0], n.ty)
        for a in args[1:]:
            out = f"{pick}({out}, {e.as_ty(a, n.ty)})"
        return out
    if len(args) != 1 or not _number(n.args[0].ty):
        raise Unsupported(f"function {name}")
    x = args[0]
    if name == "abs":
        return f"abs({x})"
    if name == "sqrt":
        e.fail_if(f"{x} < 0")  # E407: square root of a negative number
        return f"np.sqrt(float({x}))"
    if name in ("floor", "ceil", "round") and n.args[0].ty.kind == "int":
        return x  # numpy keeps integers as they are
    if name in ("floor", "ceil"):
        return f"np.int64(np.{name}({x}))"
    if name == "round":
        return f"np.int64(np.rint({x}))"
    if name == "real":
        return f"float({x})"
    raise Unsupported(f"function {name}")


def _lookup(e: _Emitter, n: ir.Lookup) -> str:
    table = e.plan.mir.tables[n.table]
    positions = []
    for arg, dom in zip(n.args, table.domains, strict=True):
        if arg.ty.kind not in ("int", "enum"):
            raise Unsupported(f"table index of type {arg.ty}")
        if dom.kind not in ("range", "enum"):
            raise Unsupported(f"table domain {dom.kind}")
        v = e.val(arg)
        p = e.tmp()
        e.w(f"{p} = {v} - {int(dom.lo)}" if dom.kind == "range" else f"{p} = {v}")
        e.fail_if(f"({p} < 0) | ({p} >= {int(dom.size)})")  # E406: table index out of range
        e.w(f"{p} = min(max({p}, 0), {int(dom.size) - 1})")  # a flagged state still reads inside the table
        positions.append(p)
    return f"{e.plan.table_arg[n.table]}[{', '.join(positions)}]"


def _select(e: _Emitter, n: ir.Select) -> str:
    if n.index.ty.kind not in ("int", "enum", "bool"):
        raise Unsupported(f"family index of type {n.index.ty}")
    idx = e.val(n.index)
    # numpy evaluates (and checks) every option under the same condition: so does the kernel.
    options = [e.as_ty(e.val(o), n.ty) for o in n.options]
    res = e.tmp()
    first = True
    for pos, opt in zip(n.positions, options, strict=True):
        with e.block(f"{'if' if first else 'elif'} {idx} == {_position(pos)}:"):
            e.w(f"{res} = {opt}")
        first = False
    with e.block("else:"):
        e.fail()  # E406: no member of the family has this index
        e.w(f"{res} = {options[0]}")
    return res


def _position(pos) -> str:
    if isinstance(pos, (bool, np.bool_)):
        return "True" if pos else "False"
    if isinstance(pos, (int, np.integer)):
        return str(int(pos)) if pos >= 0 else f"({int(pos)})"
    raise Unsupported(f"family position {pos!r}")


def _in_range(e: _Emitter, n: ir.InRange) -> str:
    if not _number(n.item.ty):
        raise Unsupported("range test of a non-number")
    x = e.val(n.item)
    return f"(({x} >= {int(n.lo)}) & ({x} <= {int(n.hi)}))"


def _in_values(e: _Emitter, n: ir.InValues) -> str:
    items = [e.val(i) for i in n.items]
    members = sorted(n.members, key=repr)
    if not members:
        return "False"
    for m in members:
        if len(m) != len(items):
            raise Unsupported("membership tuple of another length")
        for v in m:
            if isinstance(v, (bool, np.bool_, int, np.integer, float, np.floating)):
                continue
            raise Unsupported(f"membership value {v!r}")
    if n in e.plan.keys_arg:
        _, lo, span = _member_keys(n)
        inside = " & ".join(f"({x} >= {int(lo[j])}) & ({x} <= {int(lo[j] + span[j] - 1)})" for j, x in enumerate(items))
        key = "0"
        for j, x in enumerate(items):
            key = f"({key}) * {int(span[j])} + ({x} - {int(lo[j])})"
        return f"(({inside}) and _member({e.plan.keys_arg[n]}, {key}))"  # the key is in range only inside
    if len(members) > 4 * _INLINE_MEMBERS:
        raise Unsupported("a large non-integer membership set")
    terms = []
    for m in members:  # branch-free, as numpy combines them
        eqs = [f"({x} == {_member_literal(v)})" for x, v in zip(items, m, strict=True)]
        terms.append("(" + " & ".join(eqs) + ")" if eqs else "True")
    return "(" + " | ".join(terms) + ")"


def _member_literal(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return f"({int(v)})" if v < 0 else str(int(v))
    return _float_literal(float(v))


_HANDLERS = {
    ir.Cmp: _cmp, ir.And: _logic, ir.Or: _logic, ir.Un: _un, ir.Bin: _bin, ir.If: _if, ir.Fn: _fn,
    ir.Sum: _chain, ir.Product: _chain, ir.Cases: _cases,
    ir.Lookup: _lookup, ir.Select: _select, ir.InRange: _in_range, ir.InValues: _in_values,
}


# --------------------------------------------------------------------- the per-state body


def _postorder(roots, leaves=()) -> list[ir.Node]:
    """Every node of ``roots`` once, children before parents (iterative: IR trees can be deep), not
    entering the nodes ``leaves``."""
    seen: set = set()
    out: list[ir.Node] = []
    for root in roots:
        stack = [(root, False)]
        while stack:
            node, expanded = stack.pop()
            if expanded:
                if node not in seen:
                    seen.add(node)
                    out.append(node)
                continue
            if node in seen:
                continue
            stack.append((node, True))
            if node not in leaves:
                stack.extend((c, False) for c in reversed(node.children()))
    return out


def reward_applies(term: ir.RewardTerm, aid: int) -> bool:
    """Whether reward term ``term`` can pay anything for action ``aid`` (the numpy evaluator skips it otherwise)."""
    if term.actions is not None and aid not in term.actions:
        return False
    return not (isinstance(term.value, ir.Lit) and term.value.value == 0)


_applies = reward_applies


def _mode_roots(plan: _Plan, mode: str) -> list[ir.Node]:
    """The expressions a mode evaluates, a reward term once per action it applies to."""
    roots: list[ir.Node] = []
    rewards = mode in ("count", "check", "backup", "sweep", "step")
    for a in plan.mir.actions:
        if a.guard is not None:
            roots.append(a.guard)
        successors = mode != "count" or ir.outcome_slots(a) > 1
        for o in a.outcomes:
            roots.append(o.prob)
            if successors:
                roots.extend(o.updates.values())
        if rewards:
            roots.extend(t.value for t in plan.mir.rewards if _applies(t, a.aid))
    return roots


def _hoist(e: _Emitter, mode: str) -> None:
    """Evaluate, once per state, the fault-free action-independent sub-expressions used more than once."""
    roots = _mode_roots(e.plan, mode)
    uses: dict = {}
    plan = e.plan
    for root in roots:
        for node in plan.walk(root):
            uses[node] = uses.get(node, 0) + 1
    for node in _postorder(roots, plan.constants):
        if (uses[node] >= 2 and type(node) not in (ir.Lit, ir.Comp, ir.ActionIs) and not e.faulty(node)
                and not plan.faults.uses_action(node) and not plan.uses_family(node)):
            e.val(node)


def _terminal(e: _Emitter, mode: str) -> None:
    mir, A = e.plan.mir, e.plan.A
    term = e.val(mir.terminal) if mir.terminal is not None else "False"
    if mode == "count":
        e.w(f"terminal[i] = {term}")
    if term == "False":
        return
    with e.block(f"if {term}:"):
        e.settle(force=True)
        for a in range(A):
            if mode == "count":
                e.w(f"mask[i, {a}] = False")
                e.w(f"R[i, {a}] = 0.0")
            elif mode == "fill":
                e.w(f"indptr[i * {A} + {a}] = pos")
        if mode in ("backup", "sweep"):
            e.w("V_out[i] = 0.0")
            e.w("pol_out[i] = -1")
        if mode == "sweep":
            e.w("res = max(res, abs(0.0 - V_in[code]))")
        e.w("continue")


def _common_updates(plan: _Plan) -> list[tuple[int, ir.Node]]:
    """The updates ``(cid, node)`` that every outcome of every action makes (fault-free ones only): their
    share of the successor code is computed once per state, not once per outcome."""
    outcomes = [o for a in plan.mir.actions for o in a.outcomes]
    if len(outcomes) < 2:
        return []
    first = outcomes[0].updates
    return [(cid, node) for cid, node in first.items()
            if all(o.updates.get(cid) == node for o in outcomes[1:]) and not plan.faults.faulty(node)
            and not plan.uses_family(node)]


def _update_term(e: _Emitter, cid: int, node: ir.Node) -> tuple[str, str, str]:
    """``(term, value, digit)`` of one update: its share of the successor code (domain checked)."""
    delta, value, digit = _digit_delta(e, cid, node)
    return f"{delta} * {e.plan.strides[cid]}", value, digit


def _digit_delta(e: _Emitter, cid: int, node: ir.Node) -> tuple[str, str, str]:
    """``(delta, value, digit)`` of one update: how much it moves the component's digit (domain checked)."""
    plan = e.plan
    comp = plan.comps[cid]
    gained = _gained(node, cid)
    if comp.kind == "bool" and gained is not None and not comp.is_clock:
        # b' = b or X moves the digit by (X and not b): the term rewards such as "X and not b" compute anyway.
        return f"(1 if {e.val(gained)} else 0)", "", ""
    value = e.val(node)
    digit = e.tmp()
    if comp.kind == "bool":
        e.w(f"{digit} = 1 if {value} else 0")
    else:
        e.w(f"{digit} = {value} - {int(comp.lo)}" if comp.kind == "range" else f"{digit} = {value}")
        if not _within(node, comp, plan.comps):
            e.fail_if(f"({digit} < 0) | ({digit} >= {int(comp.size)})")  # E400: the update leaves the domain
    return f"({digit} - d{cid})", value, digit


def _gained(node: ir.Node, cid: int) -> Optional[ir.Node]:
    """For an update ``b' = b or X`` of bool component ``cid``: the node ``X and not b``, else ``None``."""
    if type(node) is not ir.Or or not any(type(i) is ir.Comp and i.cid == cid for i in node.items):
        return None
    own = next(i for i in node.items if type(i) is ir.Comp and i.cid == cid)
    rest = tuple(i for i in node.items if i is not own)
    if not rest:
        return None
    other = rest[0] if len(rest) == 1 else ir.Or(rest)
    return ir.And((other, ir.Un("not", own, ir.BOOL)))


def _clock_check(e: _Emitter, new_clock: Optional[str]) -> None:
    clock = e.plan.mir.clock
    if new_clock is None:
        e.fail()  # E404: the clock keeps its value
    else:
        e.fail_if(f"not ({new_clock} > v{clock.cid})")  # E404: the clock does not increase


def _shared_delta(e: _Emitter) -> None:
    """The part of the successor code every outcome shares (see :func:`_common_updates`), once per state."""
    common = _common_updates(e.plan)
    if not common:
        return
    clock = e.plan.mir.clock
    terms, e.shared_layer, e.shared_cids = [], None, {cid for cid, _ in common}
    for cid, node in common:
        term, value, digit = _update_term(e, cid, node)
        terms.append(term)
        if clock is not None and cid == clock.cid:
            _clock_check(e, value)
            e.shared_layer = digit
    e.shared = e.tmp()
    e.w(f"{e.shared} = " + " + ".join(terms))


def _successor(e: _Emitter, outcome: ir.OutcomeIR) -> tuple[str, Optional[str]]:
    """The successor code of an outcome (its updates checked against their domains and the clock),
    and the name of its clock digit (the successor's clock layer) if the clock is updated."""
    clock = e.plan.mir.clock
    shared = e.shared
    terms = [shared] if shared is not None else []
    skip = e.shared_cids
    new_clock = None
    layer = e.shared_layer
    for cid, node in outcome.updates.items():
        if cid in skip:
            continue
        term, value, digit = _update_term(e, cid, node)
        terms.append(term)
        if clock is not None and cid == clock.cid:
            new_clock, layer = value, digit
    if clock is not None and clock.cid not in skip:
        _clock_check(e, new_clock)
    succ = e.tmp()
    e.w(f"{succ} = code + " + (" + ".join(terms) if terms else "0"))
    return succ, layer


def _entry(e: _Emitter, mode: str, succ: str, prob: str, layer: Optional[str] = None) -> None:
    """What a mode does with one (merged) transition entry (``layer``: the successor's clock digit, if known)."""
    if mode == "count":
        e.w("cnt += 1")
    elif mode == "fill":
        e.w(f"indices[pos] = {succ}")
        e.w(f"vals[pos] = {prob}")
        e.w("pos += 1")
    elif mode == "backup":
        at, L = e.tmp(), int(e.plan.low.layer_size)
        if layer is None:
            layer = e.tmp()
            e.w(f"{layer} = {succ} // {L}")
        e.settle()  # from here on the successor is a valid state: its layer indexes base
        e.w(f"{at} = base[{layer}]")
        with e.block(f"if {at} < 0:"):
            e.w("return _flag(bad, code, 2)")  # a successor in a layer the buffer does not hold
        # Unsigned: the offset is known to be >= 0, and numba then skips negative-index wrapping.
        e.w(f"acc += {prob} * buf[np.uint64({at} + {succ} - {layer} * {L})]")
    elif mode == "sweep":
        e.settle()
        e.w(f"acc += {prob} * V_in[np.uint64({succ})]")


@contextmanager
def _members(e: _Emitter, family: ir.OutcomeFamily) -> Iterator[str]:
    """Loops over an outcome family's members in slot order (row-major over its variables): inside, its
    variables have their member's values; yields the member's number within the family."""
    assert not e.member_sizes, "outcome families do not nest"
    sizes = [len(var.values) for var in family.vars]
    for a, var in enumerate(family.vars):
        e.open(f"for fm{a} in range({sizes[a]}):")
        data = e.plan.family_data.get(var)
        if data is not None:
            e.w(f"fv{a} = {data}[fm{a}]")
        else:  # a range of integers
            e.w(f"fv{a} = fm{a} + {_literal(var.values[0], ir.INT)}")
        e.family_vars[var] = f"fv{a}"
    e.member_sizes = sizes
    try:
        yield e.member_index(range(len(sizes)))
    finally:
        e.close(len(sizes))
        e.family_vars = {}
        e.member_sizes = []


def _sum_tolerance(action: ir.ActionIR) -> float:
    """How far from 1 the kernel lets an action's probabilities add up before it flags the state (E401).

    Plain outcomes are added in numpy's order; a family's members numpy adds as one array reduction (pairwise,
    or a multiple of a sum), which rounds otherwise than adding them one by one.  Both sums are within
    ``(n - 1) * eps`` of the exact one for ``n`` terms in [0, 1] adding up to about 1, so narrowing the
    tolerance by that much twice over flags every state numpy rejects (and, rarely, one it accepts: numpy
    then gives the rows)."""
    if all(o.family is None for o in action.outcomes):
        return PROB_TOLERANCE
    return PROB_TOLERANCE - 4.0 * (ir.outcome_slots(action) + 2) * 2.0**-52


def _each_outcome(e: _Emitter, action: ir.ActionIR, body, preamble=()) -> None:
    """An available action's outcome probabilities in slot order, checked as the numpy evaluator checks them:
    each in [0, 1] (E402), their sum 1 (E401); ``body(outcome, prob, slot)`` emits what an outcome of positive
    probability does (``slot``: an expression of its outcome slot; an outcome family's members take one each).
    ``preamble``: statements after the sum is started."""
    outs = action.outcomes
    check_sum = not (ir.outcome_slots(action) <= 1 and all(isinstance(o.prob, ir.Lit) for o in outs))
    if check_sum:
        e.w("tot = 0.0")
    for line in preamble:
        e.w(line)
    slot = 0
    for o in outs:
        if o.family is None:
            _one_outcome(e, o, str(slot), check_sum, body)
        else:
            with _members(e, o.family) as member:
                _one_outcome(e, o, f"{slot} + {member}" if slot else member, check_sum, body)
        slot += o.count
    if check_sum:
        e.fail_if(f"abs(tot - 1.0) > {_sum_tolerance(action)!r}")  # E401


def _one_outcome(e: _Emitter, o: ir.OutcomeIR, slot: str, check_sum: bool, body) -> None:
    prob = e.tmp()
    e.w(f"{prob} = {e.as_ty(e.val(o.prob), ir.REAL)}")
    if not isinstance(o.prob, ir.Lit) and not e.plan.valid_probability(o.prob):
        e.fail_if(f"({prob} < 0.0) | ({prob} > 1.0) | ({prob} != {prob})")  # E402
    if check_sum:
        e.w(f"tot = tot + {prob}")
    if isinstance(o.prob, ir.Lit) and not float(o.prob.value) > 0:
        return  # never a transition
    with e.block("if True:" if isinstance(o.prob, ir.Lit) else f"if {prob} > 0.0:"):
        body(o, prob, slot)


def _outcomes(e: _Emitter, action: ir.ActionIR, mode: str) -> None:
    """An available action's outcomes: probabilities (checked), successors, entries in CSR order."""
    multi = ir.outcome_slots(action) > 1
    successors = mode != "count" or multi

    def body(o, prob, _slot):
        if not successors:
            e.w("cnt += 1")
            return
        succ, layer = _successor(e, o)
        if multi:
            e.w(f"sb[n] = {succ}")
            e.w(f"pb[n] = {prob}")
            e.w("n += 1")
        else:
            _entry(e, mode, succ, prob, layer)

    preamble = (["n = 0"] if multi and successors else []) + (["acc = 0.0"] if mode in ("backup", "sweep") else [])
    _each_outcome(e, action, body, preamble)
    if multi and successors:
        e.w(f"m = {'_canon_sorted' if ir.outcome_slots(action) > _INSERTION_MAX else '_canon'}(sb, pb, n)")
        if mode == "count":
            e.w("cnt += m")
        elif mode != "check":
            with e.block("for k in range(m):"):
                _entry(e, mode, "sb[k]", "pb[k]")


#: Integers below this are exact in float64, and so is every float sum of them that stays below it.
_EXACT_INT = 2**53


def _reward_runs(e: _Emitter, aid: int) -> list[list]:
    """The terms of action ``aid``'s reward in declaration order, consecutive integer-valued ones with
    known bounds grouped into ``["int", [values], bound]`` runs (the rest ``["real", value]``)."""
    runs: list[list] = []
    for term in e.plan.mir.rewards:
        if not _applies(term, aid):
            continue
        value = e.val(term.value)
        iv = _interval(term.value, e.plan.comps) if term.value.ty.kind == "int" else None
        bound = max(abs(iv[0]), abs(iv[1])) if iv is not None else None
        if bound is not None and runs and runs[-1][0] == "int" and runs[-1][2] + bound < _EXACT_INT:
            runs[-1][1].append(value)
            runs[-1][2] += bound
        elif bound is not None and bound < _EXACT_INT:
            runs.append(["int", [value], bound])
        else:
            runs.append(["real", e.as_ty(value, term.value.ty if term.value.ty.kind == "real" else ir.REAL)])
    return runs


def _reward(e: _Emitter, aid: int) -> str:
    """The expected immediate reward of action ``aid``: the terms summed in declaration order, in float64,
    as numpy sums them.  A run of integer terms whose partial sums stay exact in float64 is summed in
    integers and converted once — the same number, with integer additions."""
    e.action = aid
    acc = None
    for run in _reward_runs(e, aid):
        value = f"float({' + '.join(run[1])})" if run[0] == "int" else run[1]
        if acc is None:
            acc = e.tmp()
            e.w(f"{acc} = {value}")
        else:
            e.w(f"{acc} = {acc} + {value}")
    e.action = None
    return acc or "0.0"


def _action(e: _Emitter, action: ir.ActionIR, mode: str) -> None:
    """One action family member's section of the state body."""
    aid, A = action.aid, e.plan.A
    guard = e.val(action.guard) if action.guard is not None else "True"
    with e.block(f"if {guard}:"):
        e.w("anyav = True")
        _outcomes(e, action, mode)
        if mode == "count":
            e.w(f"mask[i, {aid}] = True")
            e.w(f"R[i, {aid}] = {_reward(e, aid)}")
        elif mode == "fill":
            e.w(f"indptr[i * {A} + {aid}] = pos")
        elif mode == "check":
            _reward(e, aid)
        else:
            e.w(f"q = {_reward(e, aid)} + gamma * acc")
            with e.block("if q > best:"):
                e.w("best = q")
                e.w(f"arg = {aid}")
    if guard == "True" or mode not in ("count", "fill"):
        return
    with e.block("else:"):
        if mode == "count":
            e.w(f"mask[i, {aid}] = False")
            e.w(f"R[i, {aid}] = 0.0")
        else:
            e.w(f"indptr[i * {A} + {aid}] = pos")


def _state_body(plan: _Plan, mode: str) -> list[str]:
    e = _Emitter(plan, mode)
    e.depth = 3
    e.w("f = False")
    _terminal(e, mode)
    _hoist(e, mode)
    if mode != "count" or any(ir.outcome_slots(a) > 1 for a in plan.mir.actions):
        _shared_delta(e)
    e.w("anyav = False")
    if mode in ("backup", "sweep"):
        e.w("best = -np.inf")
        e.w("arg = -1")
    for action in plan.mir.actions:
        _action(e, action, mode)
    e.fail_if("not anyav")  # E403: a non-terminal state without an available action
    e.settle(force=True)
    if mode in ("backup", "sweep"):
        e.w("V_out[i] = best")
        e.w("pol_out[i] = arg")
    if mode == "sweep":
        e.w("res = max(res, abs(best - V_in[code]))")
    return e.lines


# --------------------------------------------------------------------- the module


def _value_line(comp: ir.Component) -> str:
    if comp.kind == "range":
        return f"v{comp.cid} = d{comp.cid} + {int(comp.lo)}"
    if comp.kind == "bool":
        return f"v{comp.cid} = d{comp.cid} != 0"
    return f"v{comp.cid} = d{comp.cid}"


def _decode(plan: _Plan) -> list[str]:
    """Digits and values of the outer components (all but the innermost) of state ``lo``."""
    lines = [f"r = lo // {int(plan.comps[plan.order[-1]].size)}"] if plan.order else []
    for cid in reversed(plan.order[:-1]):
        size = int(plan.comps[cid].size)
        lines += [f"d{cid} = r % {size}", f"r = r // {size}"]
    lines += [_value_line(plan.comps[cid]) for cid in plan.order[:-1]]
    return lines


def _advance(plan: _Plan) -> list[str]:
    """Advance the outer digits to the next row (an odometer, innermost first) and the values that changed."""
    outer = list(reversed(plan.order[:-1]))
    lines: list[str] = []

    def emit(k: int, depth: int) -> None:
        cid = outer[k]
        pad = "    " * depth
        lines.append(f"{pad}d{cid} += 1")
        if k + 1 < len(outer):
            lines.append(f"{pad}if d{cid} == {int(plan.comps[cid].size)}:")
            lines.append(f"{pad}    d{cid} = 0")
            emit(k + 1, depth + 1)
        lines.append(pad + _value_line(plan.comps[cid]))

    if outer:
        emit(0, 0)
    return lines


_SIGNATURES = {
    "count": ("terminal, mask, R, bad", "cnt = 0", "return cnt"),
    "fill": ("pos, indptr, indices, vals, bad", "", "return pos"),
    "check": ("bad", "", "return 0"),
    "backup": ("gamma, buf, base, V_out, pol_out, bad", "", "return 0"),
    "sweep": ("gamma, V_in, V_out, pol_out, bad", "res = 0.0", "return res"),
}


def _function(plan: _Plan, mode: str) -> str:
    """One mode's function: rows of the innermost component (its loop inside, so that everything the
    other components decide is computed once per row), the state body inside that loop."""
    args, pre, post = _SIGNATURES[mode]
    data = "".join(f"{d}, " for d in plan.data_names)
    inner = plan.order[-1]
    n0 = int(plan.comps[inner].size)
    lines = ["@njit(**_JIT)", f"def {mode}(lo, hi, {data}{args}):"]
    body = [pre] if pre else []
    if any(ir.outcome_slots(a) > 1 for a in plan.mir.actions):
        body += [f"sb = np.empty({plan.O}, np.int64)", f"pb = np.empty({plan.O}, np.float64)"]
    body += _decode(plan)
    body += ["code = lo", "while code < hi:", f"    first = code % {n0}", "    row = code - first",
             f"    last = min({n0}, first + hi - code)", f"    for d{inner} in range(first, last):",
             f"        code = row + d{inner}", "        i = code - lo",
             "        " + _value_line(plan.comps[inner])]
    lines += ["    " + line for line in body]
    lines += _state_body(plan, mode)
    lines += ["        " + line for line in ["code = row + last"] + _advance(plan)]
    lines.append("    " + post)
    return "\n".join(lines) + "\n"


_PRELUDE = '''
import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy", boundscheck=False)


@njit(**_JIT)
def _flag(bad, code, kind):
    bad[0] = code
    bad[1] = kind
    return -1


@njit(**_JIT)
def _ipow(a, b):
    out = 1
    while b > 0:
        if b & 1:
            out *= a
        a *= a
        b >>= 1
    return out


@njit(**_JIT)
def _fmin(a, b):
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@njit(**_JIT)
def _fmax(a, b):
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@njit(**_JIT)
def _member(keys, key):
    j = np.searchsorted(keys, key)
    return j < keys.size and keys[j] == key


@njit(**_JIT)
def _merge_runs(sb, pb, n):
    # sb[:n] sorted: merge equal successors, summing right to left (canonical_outcomes).
    m = 0
    k = 0
    while k < n:
        last = k
        while last + 1 < n and sb[last + 1] == sb[k]:
            last += 1
        acc = pb[last]
        for j in range(last - 1, k - 1, -1):
            acc = pb[j] + acc
        sb[m] = sb[k]
        pb[m] = acc
        m += 1
        k = last + 1
    return m


@njit(**_JIT)
def _canon(sb, pb, n):
    # Stable sort by successor, then merge equal successors.
    for k in range(1, n):
        s = sb[k]
        p = pb[k]
        j = k - 1
        while j >= 0 and sb[j] > s:
            sb[j + 1] = sb[j]
            pb[j + 1] = pb[j]
            j -= 1
        sb[j + 1] = s
        pb[j + 1] = p
    return _merge_runs(sb, pb, n)
'''


#: Actions with more outcome slots than this merge their successors with :data:`_CANON_SORTED` (a family's
#: members can be hundreds: insertion sort is quadratic in them).
_INSERTION_MAX = 32

_CANON_SORTED = '''

@njit(**_JIT)
def _canon_sorted(sb, pb, n):
    # _canon with a stable merge sort: the same order, so the same merged sums.
    order = np.argsort(sb[:n], kind="mergesort")
    sb[:n] = sb[:n][order]
    pb[:n] = pb[:n][order]
    return _merge_runs(sb, pb, n)
'''


def generate(low) -> KernelSource:
    """The kernel module of a :class:`~mdpdsl.lower.Lowering`'s model.

    Raises
    ------
    Unsupported
        If the model uses something the generator does not translate.
    """
    from .evaluation import is_deterministic

    mir = low.ir
    _check_model(mir)
    plan = _Plan(low)
    header = (f"# Generated by mdpdsl (kernel generator {GENERATOR_VERSION}) for model {mir.name!r}.\n"
              f"# Do not edit: the file name is the hash of this text.\n")
    prelude = _PRELUDE + (_CANON_SORTED if any(ir.outcome_slots(a) > _INSERTION_MAX for a in mir.actions) else "")
    source = header + prelude + "".join("\n\n" + _function(plan, mode) for mode in MODES)
    key = hashlib.sha256(source.encode("utf-8")).hexdigest()
    return KernelSource(source, key, tuple(plan.data), plan.A, plan.O, is_deterministic(mir))


# --------------------------------------------------------------------- the flat step of the bi-level split


def _step_deltas(e: _Emitter, updates) -> tuple[dict, Optional[str], bool]:
    """Digit deltas (names, by cid) of ``updates`` (domain checked); the new clock value if updated."""
    clock = e.plan.mir.clock
    out, new_clock, has_clock = {}, None, False
    for cid, node in updates:
        delta, value, _digit = _digit_delta(e, cid, node)
        name = e.tmp()
        e.w(f"{name} = {delta}")
        out[cid] = name
        if clock is not None and cid == clock.cid:
            new_clock, has_clock = value, True
    return out, new_clock, has_clock


def _step_outcomes(e: _Emitter, action: ir.ActionIR, numberings, shared: dict) -> None:
    """An available action's outcomes, one slot each in declaration order (an outcome family's members in
    theirs) and not merged, as the numpy evaluator's ``(n, A, O)`` arrays hold them (``probs`` stays 0 where
    an outcome cannot happen); each successor as its number in every numbering (``nums[i, a, slot, k]``)."""
    aid = action.aid
    clock = e.plan.mir.clock

    def body(o, prob, slot):
        own, new_clock, has_clock = _step_deltas(e, [(c, n) for c, n in o.updates.items() if c not in shared])
        if clock is not None and clock.cid not in shared:
            _clock_check(e, new_clock if has_clock else None)
        deltas = {**shared, **own}
        for k, strides in enumerate(numberings):
            terms = [f"{name} * {int(strides[cid])}" for cid, name in deltas.items() if int(strides[cid])]
            e.w(f"nums[i, {aid}, {slot}, {k}] = " + " + ".join([f"b{k}"] + terms))
        e.w(f"probs[i, {aid}, {slot}] = {prob}")

    _each_outcome(e, action, body)


def _step_body(plan: _Plan, goals, numberings) -> list[str]:
    """One state of the flat step: goals, terminal, then per available action its outcomes and each reward
    term's value (``parts[term, action, i]``, as the numpy evaluator's parts before they are summed)."""
    e = _Emitter(plan, "step")
    e.depth = 2
    e.w("f = False")
    for j, goal in enumerate(goals):
        e.w(f"goals[i, {j}] = {e.val(goal)}")
    mir = plan.mir
    term = e.val(mir.terminal) if mir.terminal is not None else "False"
    e.w(f"terminal[i] = {term}")
    if term != "False":
        with e.block(f"if {term}:"):
            e.settle(force=True)
            e.w("continue")
    _hoist(e, "step")
    for k, strides in enumerate(numberings):
        e.w(f"b{k} = " + " + ".join(["0"] + [f"d{cid} * {int(st)}" for cid, st in enumerate(strides) if int(st)]))
    common = _common_updates(plan)
    shared, new_clock, has_clock = _step_deltas(e, common)
    if has_clock:
        _clock_check(e, new_clock)
    e.w("anyav = False")
    for action in mir.actions:
        aid = action.aid
        guard = e.val(action.guard) if action.guard is not None else "True"
        with e.block(f"if {guard}:"):
            e.w("anyav = True")
            e.w(f"mask[i, {aid}] = True")
            _step_outcomes(e, action, numberings, shared)
            e.action = aid
            for ti, t in enumerate(mir.rewards):
                if reward_applies(t, aid):
                    e.w(f"parts[{ti}, {aid}, i] = {e.as_ty(e.val(t.value), ir.REAL)}")
            e.action = None
    e.fail_if("not anyav")  # E403: a non-terminal state without an available action
    e.settle(force=True)
    return e.lines


def _step_function(plan: _Plan, goals, numberings) -> str:
    """``step(lo, hi, data..., codes, terminal, mask, nums, probs, parts, goals, bad)``: the states
    ``codes[lo:hi]`` (any codes, in any order) into rows ``0..hi-lo-1`` of the outputs."""
    data = "".join(f"{d}, " for d in plan.data_names)
    lines = ["@njit(**_JIT)", f"def step(lo, hi, {data}codes, terminal, mask, nums, probs, parts, goals, bad):",
             "    for at in range(lo, hi):", "        code = codes[at]", "        i = at - lo"]
    for cid in plan.order:
        comp = plan.comps[cid]
        lines.append(f"        d{cid} = (code // {plan.strides[cid]}) % {int(comp.size)}")
        lines.append("        " + _value_line(comp))
    lines += _step_body(plan, goals, numberings)
    lines.append("    return 0")
    return "\n".join(lines) + "\n"


def generate_step(low, goals, numberings) -> KernelSource:
    """The flat-step module of a :class:`~mdpdsl.lower.Lowering`'s model (:data:`STEP_MODES`).

    Its function evaluates explicit state codes as :meth:`~mdpdsl.lower.Lowering.evaluate` does (terminal,
    availability, the ``(n, A, O)`` outcomes in declaration order, each reward term's value per action) and
    the boolean expressions ``goals`` (the bi-level split's targets' goals, evaluated at every state), with
    the same model checks as flags.  Successors are written as their numbers in each of ``numberings``
    (per component, in cid order, the stride of its digit: ``sum digit * stride``; 0 leaves it out), not
    as flat codes.

    Raises
    ------
    Unsupported
        If the model uses something the generator does not translate, or a goal can fault.
    """
    from .evaluation import is_deterministic

    mir = low.ir
    _check_model(mir)
    goals = tuple(goals)
    plan = _Plan(low, extra_roots=goals)
    for goal in goals:
        if goal.ty.kind != "bool" or plan.faults.faulty(goal) or plan.faults.numpy.can_fault(goal):
            raise Unsupported("a goal that is not a fault-free condition")
    header = (f"# Generated by mdpdsl (kernel generator {GENERATOR_VERSION}, flat step) for model {mir.name!r}.\n"
              f"# Do not edit: the file name is the hash of this text.\n")
    numberings = [[int(x) for x in strides] for strides in numberings]
    if any(len(strides) != len(mir.components) for strides in numberings):
        raise ValueError("a numbering gives one stride per component")
    source = header + _PRELUDE + "\n\n" + _step_function(plan, goals, numberings)
    key = hashlib.sha256(source.encode("utf-8")).hexdigest()
    return KernelSource(source, key, tuple(plan.data), plan.A, plan.O, is_deterministic(mir), STEP_MODES)
