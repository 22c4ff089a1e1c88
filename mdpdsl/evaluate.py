"""Vectorised evaluation of IR expressions.

An :class:`Evaluator` is given, for each state component, an array of its
values; the arrays only need to *broadcast* against each other.  The compiler
hands it arrays that are singleton on every axis but the component's own
(grid mode: an expression over ``x, y, t`` never touches the tracking axes),
the reachability search hands it flat 1-D batches of explicit states (batch
mode).  The same code serves both.

Evaluation itself never raises for division by zero or an out-of-range table
index: :meth:`Evaluator.find_fault` locates such faults afterwards, under the
conditions where a sub-expression is actually used (``if``, ``and`` and
``or`` guard their operands), so that ``x != 0 and 1 / x > 2`` is fine.
"""

from __future__ import annotations

import weakref
from typing import Callable, Optional

import numpy as np

from . import ir
from .numeric import Bounds, Unchecked, overflow_mask, step_overflow_mask

__all__ = ["Evaluator", "eval_const", "Fault", "static_range"]


class Fault:
    """Where and why an expression cannot be evaluated.

    ``span`` is where to point (default: the node's span; a step of a chain
    points at that step).
    """

    def __init__(self, code: str, message: str, node: ir.Node, mask, span=None):
        self.code = code
        self.message = message
        self.node = node
        self.mask = mask
        self.span = span if span is not None else node.span


def _as_array(value, ty: ir.Ty):
    if ty.kind == "string":
        return np.asarray(value)
    if ty.kind == "bool":
        return np.asarray(value, dtype=np.bool_)
    if ty.kind == "real":
        return np.asarray(value, dtype=np.float64)
    return np.asarray(value, dtype=np.int64)


class _StaticFacts:
    """What evaluation asks about a node that holds for every state: the same in every block of a model.

    ``uses_action``: node -> whether it reads ``action``; ``can_fault``: node
    -> whether evaluating it can fault (under the bounds these facts belong
    to); ``checked_indexes``: table lookup -> per index, whether its positions
    can leave the table's domain (else they are not checked).
    """

    __slots__ = ("uses_action", "can_fault", "checked_indexes")

    def __init__(self):
        self.uses_action: dict = {}
        self.can_fault: dict = {}
        self.checked_indexes: dict = {}

    def copy(self) -> "_StaticFacts":
        out = _StaticFacts()
        out.uses_action = dict(self.uses_action)
        out.can_fault = dict(self.can_fault)
        out.checked_indexes = dict(self.checked_indexes)
        return out


#: The static facts of the evaluators over one :class:`~mdpdsl.numeric.Bounds` (a lowering's: every block of a
#: model shares them), gone with the bounds.
_SHARED_FACTS: "weakref.WeakKeyDictionary[Bounds, _StaticFacts]" = weakref.WeakKeyDictionary()


def _shared_facts(bounds: Bounds) -> _StaticFacts:
    got = _SHARED_FACTS.get(bounds)
    if got is None:
        got = _SHARED_FACTS.setdefault(bounds, _StaticFacts())
    return got


class Evaluator:
    """Evaluate IR nodes over broadcastable component arrays.

    Parameters
    ----------
    tables:
        The model's constant tables by name.
    comp_value:
        ``cid -> array`` of that component's *values* (ints, bools, or enum
        ordinals), broadcastable against the other components' arrays.
    action:
        The action id under which ``action == NAME`` tests are evaluated.
    base:
        An evaluator over the same states whose memo serves action-free nodes.
    bounds:
        Static value ranges (:class:`~mdpdsl.numeric.Bounds`), which spare the
        overflow checks of results that cannot leave the numeric range and the
        range checks of table indexes that cannot leave the table's domain
        (default: the base's, or ranges known from literals and tables only).
        The evaluators given the same bounds share what they find out about
        nodes that does not depend on the states (whether a node reads
        ``action``, whether it can fault): a lowering's blocks work it out once.
    state_ndim:
        The number of axes of the states' arrays (``comp_value``'s arrays have
        at most this many).  An outcome family's variables
        (:class:`~mdpdsl.ir.FamilyVar`) are laid out on extra axes in front of them.
    """

    def __init__(
        self,
        tables: dict,
        comp_value: Callable[[int], np.ndarray],
        action: Optional[int] = None,
        base: Optional["Evaluator"] = None,
        bounds: Optional[Bounds] = None,
        state_ndim: int = 0,
    ):
        self.tables = tables
        self.comp_value = comp_value
        self.action = action
        self.base = base
        self.state_ndim = base.state_ndim if base is not None else state_ndim
        self.memo: dict = {}
        if base is not None:
            facts, shared = base._facts, base._facts_shared
        elif bounds is None or isinstance(bounds, Unchecked):  # a bounds object of its own (or everyone's)
            facts, shared = _StaticFacts(), False
        else:
            facts, shared = _shared_facts(bounds), True
        self._facts = facts
        self._facts_shared = shared
        self._uses_action: dict = facts.uses_action
        self._can_fault: dict = facts.can_fault
        #: Table lookup -> its out-of-range positions (``None``: none), found when it is evaluated.
        self._lookup_bad: dict = {}
        if bounds is None:
            bounds = base.bounds if base is not None else Bounds(tables)
        self.bounds = bounds
        self._checks_overflow = not isinstance(bounds, Unchecked)

    # ---------------------------------------------------------------- helpers
    def node_uses_action(self, node: ir.Node) -> bool:
        got = self._uses_action.get(node)
        if got is None:
            got = isinstance(node, ir.ActionIs) or any(self.node_uses_action(c) for c in node.children())
            self._uses_action[node] = got
        return got

    def can_fault(self, node: ir.Node) -> bool:
        """Whether evaluating ``node`` can divide by zero, index out of range, etc."""
        got = self._can_fault.get(node)
        if got is None:
            t = type(node)
            own = (
                (t is ir.Bin and node.op in ("/", "//", "%"))
                or (t is ir.Product and any(op in ("/", "//", "%") for op in node.ops))
                or (t is ir.Bin and node.op == "^" and node.ty.kind == "real")
                or (t is ir.Fn and node.name in _FN_WITH_FAULTS)
                or (t is ir.Lookup and any(self._checked_indexes(node)))
                or t is ir.Select
                or (self._checks_overflow and self.bounds.needs_check(node))
            )
            got = own or any(self.can_fault(c) for c in node.children())
            self._can_fault[node] = got
        return got

    def _checked_indexes(self, node: ir.Lookup) -> tuple:
        """Per index of a table lookup, whether its positions can leave the table's domain (then they are checked).

        An index whose static range (:class:`~mdpdsl.numeric.Bounds`) lies within
        an integer range or enumeration domain cannot; a subset domain is always checked.
        """
        got = self._facts.checked_indexes.get(node)
        if got is None:
            table = self.tables[node.table]
            got = tuple(not _index_within(self.bounds, arg, dom)
                        for arg, dom in zip(node.args, table.domains, strict=True))
            self._facts.checked_indexes[node] = got
        return got

    def assume_fault_free(self, node: ir.Node) -> None:
        """Take ``node`` for one that cannot fault (its values were checked apart), in :meth:`can_fault` of it
        and of the nodes above it asked afterwards (of this evaluator and those it makes from now on)."""
        if self._facts_shared:  # what other evaluators over the same bounds know stays as it is
            self._facts = self._facts.copy()
            self._facts_shared = False
            self._uses_action = self._facts.uses_action
            self._can_fault = self._facts.can_fault
        self._can_fault[node] = False

    def with_action(self, action: int) -> "Evaluator":
        return Evaluator(self.tables, self.comp_value, action=action, base=self, bounds=self.bounds)

    def forget_family_values(self) -> None:
        """Drop the memoised values that carry an outcome family's axes.

        They are the largest arrays a block makes (members times states);
        once an action's outcomes are written they are not needed again, so
        the memory of a block stays that of its successor arrays.
        """
        nd = self.state_ndim
        for key in [k for k, v in self.memo.items() if np.ndim(v) > nd]:
            del self.memo[key]

    def family_values(self, node: ir.FamilyVar) -> np.ndarray:
        """The values of an outcome family's variable on its own axis, in front of the states' axes."""
        shape = [1] * (node.n_axes + self.state_ndim)
        shape[node.axis] = len(node.values)
        return _as_array(node.values, node.ty).reshape(shape)

    # ---------------------------------------------------------------- evaluation
    def value(self, node: ir.Node):
        if self.base is not None and not self.node_uses_action(node):
            return self.base.value(node)
        memo = self.memo
        got = memo.get(node)
        if got is not None:
            return got
        out = self._eval(node)
        memo[node] = out
        return out

    def _eval(self, node: ir.Node):
        t = type(node)
        if t is ir.Lit:
            return _as_array(node.value, node.ty)
        if t is ir.Comp:
            return self.comp_value(node.cid)
        if t is ir.Cmp:
            a, b = self.value(node.left), self.value(node.right)
            op = node.op
            if op == "==":
                return a == b
            if op == "!=":
                return a != b
            if op == "<":
                return a < b
            if op == "<=":
                return a <= b
            if op == ">":
                return a > b
            return a >= b
        if t is ir.And:
            out = self.value(node.items[0])
            for item in node.items[1:]:
                out = out & self.value(item)
            return out
        if t is ir.Or:
            out = self.value(node.items[0])
            for item in node.items[1:]:
                out = out | self.value(item)
            return out
        if t is ir.Un:
            v = self.value(node.operand)
            return ~v if node.op == "not" else -v
        if t is ir.Bin:
            return self._binary(node)
        if t is ir.Sum or t is ir.Product:
            return self._chain(node)
        if t is ir.Cases:
            return self._cases(node)
        if t is ir.If:
            c = self.value(node.test)
            a, b = self.value(node.then), self.value(node.orelse)
            if node.ty.kind == "real":
                a = a.astype(np.float64, copy=False) if isinstance(a, np.ndarray) else a
            return np.where(c, a, b)
        if t is ir.Fn:
            return self._fn(node)
        if t is ir.Lookup:
            return self._lookup(node)[0]
        if t is ir.Select:
            idx = self.value(node.index)
            out = self.value(node.options[0])
            for pos, opt in zip(node.positions[1:], node.options[1:], strict=True):
                out = np.where(idx == pos, self.value(opt), out)
            return out
        if t is ir.InRange:
            x = self.value(node.item)
            return (x >= node.lo) & (x <= node.hi)
        if t is ir.InValues:
            return self._in_values(node)
        if t is ir.ActionIs:
            return np.asarray(self.action in node.actions)
        if t is ir.FamilyVar:
            return self.family_values(node)
        raise TypeError(f"cannot evaluate {node!r}")  # pragma: no cover

    def _binary(self, node: ir.Bin):
        a, b = self.value(node.left), self.value(node.right)
        with np.errstate(all="ignore"):
            return _binary_op(node.op, a, b, node.ty)

    def _chain(self, node):
        """A :class:`~mdpdsl.ir.Sum` or :class:`~mdpdsl.ir.Product`: the binary steps, left to right."""
        items = node.items
        tys = node.step_types()
        value = self.value
        out = value(items[0])
        with np.errstate(all="ignore"):
            for op, item, ty in zip(node.ops, items[1:], tys[1:], strict=True):
                out = _binary_op(op, out, value(item), ty)
        return out

    def _chain_prefixes(self, node):
        """The value before each step of a chain, and each step's type (for the fault checks)."""
        tys = node.step_types()
        before = [self.value(node.items[0])]
        for op, item, ty in zip(node.ops[:-1], node.items[1:-1], tys[1:-1], strict=True):
            before.append(_apply_binary(op, before[-1], self.value(item), ty))
        return before, tys

    def _cases(self, node: ir.Cases):
        out = self.value(node.default)
        real = node.ty.kind == "real"
        if real:
            out = np.asarray(out, dtype=np.float64)
        for test, val in zip(reversed(node.tests), reversed(node.values), strict=True):
            v = self.value(val)
            if real:
                v = np.asarray(v, dtype=np.float64)
            out = np.where(self.value(test), v, out)
        return out

    def _fn(self, node: ir.Fn):
        args = [self.value(a) for a in node.args]
        name = node.name
        if name == "min":
            out = args[0]
            for a in args[1:]:
                out = np.minimum(out, a)
            return out.astype(np.float64) if node.ty.kind == "real" else out
        if name == "max":
            out = args[0]
            for a in args[1:]:
                out = np.maximum(out, a)
            return out.astype(np.float64) if node.ty.kind == "real" else out
        if name == "abs":
            return np.abs(args[0])
        with np.errstate(all="ignore"):
            if name == "sqrt":
                return np.sqrt(np.asarray(args[0], dtype=np.float64))
            if name == "floor":
                return np.floor(args[0]).astype(np.int64)
            if name == "ceil":
                return np.ceil(args[0]).astype(np.int64)
            if name == "round":
                return np.round(args[0]).astype(np.int64)
        if name == "real":
            return np.asarray(args[0], dtype=np.float64)
        return special_function(name, args)

    def _positions(self, node: ir.Lookup):
        table = self.tables[node.table]
        pos, bad = [], None
        for arg, dom, checked in zip(node.args, table.domains, self._checked_indexes(node), strict=True):
            v = self.value(arg)
            if dom.kind == "values":
                p = _subset_positions(dom, v)
            else:
                p = v - dom.lo if dom.kind == "range" else v
            p = np.asarray(p, dtype=np.int64)
            if checked:
                out = (p < 0) | (p >= dom.size)
                if out.any():
                    bad = out if bad is None else (bad | out)
                    p = np.clip(p, 0, dom.size - 1)
            pos.append(p)
        return table, pos, bad

    def _lookup(self, node: ir.Lookup):
        """The values of a table lookup (out-of-range positions clipped) and where its positions are out of range."""
        table, pos, bad = self._positions(node)
        self._lookup_bad[node] = bad
        return table.array[tuple(pos)], bad

    def _lookup_out_of_range(self, node: ir.Lookup):
        """Where a table lookup's positions are out of range (``None``: nowhere), from its evaluation."""
        holder = self
        if self.base is not None and not self.node_uses_action(node):
            holder = self.base  # its value is the base's
        holder.value(node)
        return holder._lookup_bad[node]

    def _in_values(self, node: ir.InValues):
        items = [self.value(i) for i in node.items]
        members = list(node.members)
        if not members:
            return np.zeros(np.broadcast(*items).shape, dtype=np.bool_) if items else np.asarray(False)
        if len(members) <= 8 or not all(isinstance(v, (int, np.integer)) for m in members for v in m):
            out = None
            for m in members:
                term = None
                for x, v in zip(items, m, strict=True):
                    eq = x == v
                    term = eq if term is None else (term & eq)
                out = term if out is None else (out | term)
            return out
        # Many integer members: combine the positions into one key and use isin.
        cols = np.array(members, dtype=np.int64)
        lo, hi = cols.min(axis=0), cols.max(axis=0)
        span = hi - lo + 1
        key = None
        inside = None
        keys = np.zeros(len(members), dtype=np.int64)
        for j, x in enumerate(items):
            ok = (x >= lo[j]) & (x <= hi[j])
            inside = ok if inside is None else (inside & ok)
            part = np.asarray(x, dtype=np.int64) - lo[j]
            key = part if key is None else key * span[j] + part
            keys = keys * span[j] + (cols[:, j] - lo[j])
        return inside & np.isin(key, keys)

    # ---------------------------------------------------------------- faults
    def find_fault(self, node: ir.Node, relevant=True) -> Optional[Fault]:
        """The first fault of ``node`` that occurs where ``relevant`` holds."""
        return self._fault(node, relevant)

    def _fault(self, node: ir.Node, cond) -> Optional[Fault]:
        if not self.can_fault(node):
            return None
        if cond is False or (isinstance(cond, np.ndarray) and not cond.any()):
            return None
        t = type(node)
        if t is ir.If:
            c = self.value(node.test)
            return (
                self._fault(node.test, cond)
                or self._fault(node.then, cond & c)
                or self._fault(node.orelse, cond & ~c)
            )
        if t is ir.Cases:
            return self._cases_fault(node, cond)
        if t is ir.And or t is ir.Or:
            acc = cond
            for item in node.items:
                f = self._fault(item, acc)
                if f is not None:
                    return f
                v = self.value(item)
                acc = acc & v if t is ir.And else acc & ~v
            return None
        for child in node.children():
            f = self._fault(child, cond)
            if f is not None:
                return f
        return self._own_fault(node, cond)

    def _cases_fault(self, node: ir.Cases, cond) -> Optional[Fault]:
        """Faults of an ``if``/``else if`` chain: each test where no earlier one held, each value where its test chose it."""
        rest = cond
        for test, val in zip(node.tests, node.values, strict=True):
            f = self._fault(test, rest)
            if f is not None:
                return f
            c = self.value(test)
            f = self._fault(val, rest & c)
            if f is not None:
                return f
            rest = rest & ~c
        return self._fault(node.default, rest)

    def _overflow_fault(self, node: ir.Node, cond) -> Optional[Fault]:
        """E407 where ``node``'s result leaves the 64-bit integers or the finite reals (see :mod:`mdpdsl.numeric`)."""
        if type(node) is ir.Sum or type(node) is ir.Product:
            before, tys = self._chain_prefixes(node)
            after = before[1:] + [self.value(node)]
            for k, (op, item) in enumerate(zip(node.ops, node.items[1:], strict=True)):
                bad = step_overflow_mask(op, before[k], self.value(item), after[k], tys[k + 1]) & cond
                if np.any(bad):
                    return Fault("E407", _overflow_message(tys[k + 1]), node, bad, node.step_span(k))
            return None
        bad = overflow_mask(node, [self.value(c) for c in node.children()], self.value(node)) & cond
        if not np.any(bad):
            return None
        if type(node) is ir.Fn and node.name != "abs":
            return Fault("E407", f"{node.name}() of a value beyond 64-bit integers", node, bad)
        return Fault("E407", _overflow_message(node.ty), node, bad)

    def _own_fault(self, node: ir.Node, cond) -> Optional[Fault]:
        """A fault of ``node`` itself (its operands evaluate cleanly) where ``cond`` holds."""
        t = type(node)
        if t is ir.Bin and node.op in ("/", "//", "%"):
            b = self.value(node.right)
            bad = (b == 0) & cond
            if np.any(bad):
                return Fault("E405", "division by zero", node, bad)
        elif t is ir.Product:
            for k, (op, item) in enumerate(zip(node.ops, node.items[1:], strict=True)):
                if op in ("/", "//", "%"):
                    bad = (self.value(item) == 0) & cond
                    if np.any(bad):
                        return Fault("E405", "division by zero", node, bad, node.step_span(k))
        elif t is ir.Bin and node.op == "^" and node.ty.kind == "real":
            a, b = self.value(node.left), self.value(node.right)
            bad = ((a == 0) & (b < 0)) & cond
            if np.any(bad):
                return Fault("E405", "division by zero (0 raised to a negative power)", node, bad)
            with np.errstate(all="ignore"):
                frac = np.asarray(b, dtype=np.float64) % 1 != 0
            bad = ((a < 0) & frac) & cond
            if np.any(bad):
                return Fault("E407", "negative number raised to a fractional power", node, bad)
        elif t is ir.Fn and node.name == "sqrt":
            a = self.value(node.args[0])
            bad = (a < 0) & cond
            if np.any(bad):
                return Fault("E407", "square root of a negative number", node, bad)
        elif t is ir.Fn and node.name in _FN_WITH_FAULTS:
            fault = _function_fault(node, [self.value(a) for a in node.args], cond)
            if fault is not None:
                return fault
        elif t is ir.Lookup:
            bad = self._lookup_out_of_range(node)
            if bad is not None:
                bad = bad & cond
                if np.any(bad):
                    return Fault("E406", f"index out of range for table '{node.table}'", node, bad)
        elif t is ir.Select:
            idx = self.value(node.index)
            ok = None
            for pos in node.positions:
                eq = idx == pos
                ok = eq if ok is None else (ok | eq)
            bad = ~ok & cond
            if np.any(bad):
                return Fault("E406", "index out of range for a state family", node, bad)
        if self._checks_overflow and self.bounds.needs_check(node):
            return self._overflow_fault(node, cond)
        return None


_UNCHECKED = Unchecked()


def _overflow_message(ty: ir.Ty) -> str:
    if ty.kind == "real":
        return "real overflow (a value beyond the 64-bit reals, about ±1.8e308)"
    return "integer overflow (a value beyond 64-bit integers)"


def _apply_binary(op: str, a, b, ty: ir.Ty):
    """``a op b`` on arrays, for a result of type ``ty`` (an integer division by zero gives a placeholder: faults are found apart)."""
    with np.errstate(all="ignore"):
        return _binary_op(op, a, b, ty)


def _binary_op(op: str, a, b, ty: ir.Ty):
    """:func:`_apply_binary` without its ``errstate`` (the caller holds one)."""
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return np.true_divide(a, b)
    if op == "//":
        if ty.kind == "int":
            safe = np.where(b == 0, 1, b)
            return np.floor_divide(a, safe)
        return np.floor_divide(a, b)
    if op == "%":
        if ty.kind == "int":
            safe = np.where(b == 0, 1, b)
            return np.mod(a, safe)
        return np.mod(a, b)
    if op == "^":
        if ty.kind == "int":
            return np.power(a, np.maximum(b, 0))
        return np.power(np.asarray(a, dtype=np.float64), b)
    raise TypeError(op)  # pragma: no cover


def static_range(bounds: Bounds, node: ir.Node) -> Optional[tuple]:
    """``(lo, hi)`` bounding every value of an integer or enumeration-valued node (ordinals), or ``None`` if unknown.

    Literals and an outcome family's variables give their values; other
    nodes what ``bounds`` (:class:`~mdpdsl.numeric.Bounds`) shows.
    """
    t = type(node)
    if t is ir.Lit:
        v = node.value
        return (v, v) if _is_int(v) else None
    if t is ir.FamilyVar:
        vals = node.values
        return (min(vals), max(vals)) if vals and all(_is_int(v) for v in vals) else None
    if node.ty.kind in ("int", "enum"):
        return bounds.of(node)
    return None


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _index_within(bounds: Bounds, arg: ir.Node, dom: ir.FiniteSet) -> bool:
    """Whether every value of ``arg`` is a position of an integer range or enumeration domain ``dom`` (by ``bounds``)."""
    if dom.kind == "values":
        return False
    iv = static_range(bounds, arg)
    if iv is None:
        return False
    first = dom.lo if dom.kind == "range" else 0
    return first <= iv[0] and iv[1] <= first + dom.size - 1


def _subset_positions(dom: ir.FiniteSet, v) -> np.ndarray:
    """Positions in a subset index set (integers, or an enumeration's ordinals) of the values ``v``; -1 where ``v`` is no member."""
    members = np.asarray(dom.elements, dtype=np.int64)
    lo = int(members.min()) if members.size else 0
    lut = np.full(int(members.max()) - lo + 1 if members.size else 1, -1, dtype=np.int64)
    lut[members - lo] = np.arange(members.size)
    off = np.asarray(v, dtype=np.int64) - lo
    inside = (off >= 0) & (off < lut.size)
    return np.where(inside, lut[np.clip(off, 0, lut.size - 1)], -1)


#: Builtins whose arguments can be outside their domain (checked by :func:`_function_fault`).
_FN_WITH_FAULTS = frozenset({"sqrt", "exp", "log", "poisson_pmf", "poisson_sf", "binomial_pmf", "binomial_sf"})

#: exp(x) is beyond the largest float for x above this.
_EXP_MAX = float(np.log(np.finfo(np.float64).max))


def _function_fault(node: ir.Fn, args: list, cond) -> Optional[Fault]:
    """A domain error of a builtin (``sqrt`` is handled by its caller) where ``cond`` holds."""
    name = node.name
    checks = []
    if name == "exp":
        checks.append((args[0] > _EXP_MAX, f"exp overflows (its argument is above {_EXP_MAX:.6g})"))
    elif name == "log":
        checks.append((~(args[0] > 0), "logarithm of a number that is not positive"))
    elif name in ("poisson_pmf", "poisson_sf"):
        checks.append((~(args[1] >= 0), f"{name}: the Poisson rate must be >= 0"))
    elif name in ("binomial_pmf", "binomial_sf"):
        checks.append((args[1] < 0, f"{name}: the number of trials must be >= 0"))
        checks.append((~((args[2] >= 0) & (args[2] <= 1)), f"{name}: the success probability must be in [0, 1]"))
    for flagged, message in checks:
        bad = flagged & cond
        if np.any(bad):
            return Fault("E407", message, node, bad)
    return None


def special_function(name: str, args: list) -> np.ndarray:
    """``exp``, ``log`` and the probability helpers, elementwise over broadcasting arguments.

    ``poisson_pmf(k, lam)`` is P(X = k) and ``poisson_sf(k, lam)`` is P(X >= k)
    for X ~ Poisson(lam); ``binomial_pmf(k, n, p)`` and ``binomial_sf(k, n, p)``
    the same for X ~ Binomial(n, p).  Note ``_sf`` is P(X >= k) (the mass
    from ``k`` up, what a truncated distribution puts on its last value),
    not scipy's P(X > k).  Outside their domains (checked before) the values
    are unspecified.
    """
    with np.errstate(all="ignore"):
        if name == "exp":
            return np.exp(np.asarray(args[0], dtype=np.float64))
        if name == "log":
            return np.log(np.asarray(args[0], dtype=np.float64))
        from scipy import special  # imported where used: scipy costs start-up time

        k = np.asarray(args[0], dtype=np.int64)
        if name == "poisson_pmf":
            lam = np.asarray(args[1], dtype=np.float64)
            kf = k.astype(np.float64)
            out = np.exp(special.xlogy(kf, lam) - lam - special.gammaln(kf + 1.0))
            return np.where(k >= 0, out, 0.0)
        if name == "poisson_sf":
            lam = np.asarray(args[1], dtype=np.float64)
            return np.where(k <= 0, 1.0, special.pdtrc(np.maximum(k - 1, 0), lam))
        n = np.asarray(args[1], dtype=np.int64)
        p = np.asarray(args[2], dtype=np.float64)
        if name == "binomial_pmf":
            kf, nf = k.astype(np.float64), n.astype(np.float64)
            inside = (k >= 0) & (k <= n)
            kc = np.where(inside, kf, 0.0)
            log_comb = special.gammaln(nf + 1.0) - special.gammaln(kc + 1.0) - special.gammaln(nf - kc + 1.0)
            out = np.exp(log_comb + special.xlogy(kc, p) + special.xlog1py(nf - kc, -p))
            return np.where(inside, out, 0.0)
        if name == "binomial_sf":
            nn = np.maximum(n, 1)
            kk = np.clip(k - 1, 0, nn - 1)
            tail = special.bdtrc(kk, nn, p)
            return np.where(k <= 0, 1.0, np.where(k > n, 0.0, tail))
    raise TypeError(name)  # pragma: no cover


def eval_const(node: ir.Node, tables: dict, check_overflow: bool = True):
    """Evaluate a node without state references; returns (python value, fault).

    ``check_overflow=False`` leaves results beyond 64-bit integers or the
    finite reals to the caller (constant folding checks them exactly).
    """

    def no_state(cid):  # pragma: no cover - resolve only folds state-free nodes
        raise KeyError(cid)

    ev = Evaluator(tables, no_state, bounds=None if check_overflow else _UNCHECKED)
    fault = ev.find_fault(node, True)
    if fault is not None:
        return None, fault
    v = ev.value(node)
    v = np.asarray(v)
    if v.shape != ():
        v = v.reshape(-1)[0]
    return v.item(), None
