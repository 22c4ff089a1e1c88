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

from typing import Callable, Optional

import numpy as np

from . import ir

__all__ = ["Evaluator", "eval_const", "Fault"]


class Fault:
    """Where and why an expression cannot be evaluated."""

    def __init__(self, code: str, message: str, node: ir.Node, mask):
        self.code = code
        self.message = message
        self.node = node
        self.mask = mask


def _as_array(value, ty: ir.Ty):
    if ty.kind == "bool":
        return np.asarray(value, dtype=np.bool_)
    if ty.kind == "real":
        return np.asarray(value, dtype=np.float64)
    return np.asarray(value, dtype=np.int64)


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
    """

    def __init__(
        self,
        tables: dict,
        comp_value: Callable[[int], np.ndarray],
        action: Optional[int] = None,
        base: Optional["Evaluator"] = None,
    ):
        self.tables = tables
        self.comp_value = comp_value
        self.action = action
        self.base = base
        self.memo: dict = {}
        self._uses_action: dict = base._uses_action if base is not None else {}
        self._can_fault: dict = base._can_fault if base is not None else {}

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
                or (t is ir.Bin and node.op == "^" and node.ty.kind == "real")
                or (t is ir.Fn and node.name == "sqrt")
                or t is ir.Lookup
                or t is ir.Select
            )
            got = own or any(self.can_fault(c) for c in node.children())
            self._can_fault[node] = got
        return got

    def with_action(self, action: int) -> "Evaluator":
        return Evaluator(self.tables, self.comp_value, action=action, base=self)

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
        raise TypeError(f"cannot evaluate {node!r}")  # pragma: no cover

    def _binary(self, node: ir.Bin):
        a, b = self.value(node.left), self.value(node.right)
        op = node.op
        with np.errstate(all="ignore"):
            if op == "+":
                return a + b
            if op == "-":
                return a - b
            if op == "*":
                return a * b
            if op == "/":
                return np.true_divide(a, b)
            if op == "//":
                if node.ty.kind == "int":
                    safe = np.where(b == 0, 1, b)
                    return np.floor_divide(a, safe)
                return np.floor_divide(a, b)
            if op == "%":
                if node.ty.kind == "int":
                    safe = np.where(b == 0, 1, b)
                    return np.mod(a, safe)
                return np.mod(a, b)
            if op == "^":
                if node.ty.kind == "int":
                    return np.power(a, np.maximum(b, 0))
                return np.power(np.asarray(a, dtype=np.float64), b)
        raise TypeError(op)  # pragma: no cover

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
        raise TypeError(name)  # pragma: no cover

    def _positions(self, node: ir.Lookup):
        table = self.tables[node.table]
        pos, bad = [], None
        for arg, dom in zip(node.args, table.domains, strict=True):
            v = self.value(arg)
            p = v - dom.lo if dom.kind == "range" else v
            p = np.asarray(p, dtype=np.int64)
            out = (p < 0) | (p >= dom.size)
            if out.any():
                bad = out if bad is None else (bad | out)
                p = np.clip(p, 0, dom.size - 1)
            pos.append(p)
        return table, pos, bad

    def _lookup(self, node: ir.Lookup):
        table, pos, bad = self._positions(node)
        return table.array[tuple(pos)], bad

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

    def _own_fault(self, node: ir.Node, cond) -> Optional[Fault]:
        """A fault of ``node`` itself (its operands evaluate cleanly) where ``cond`` holds."""
        t = type(node)
        if t is ir.Bin and node.op in ("/", "//", "%"):
            b = self.value(node.right)
            bad = (b == 0) & cond
            if np.any(bad):
                return Fault("E405", "division by zero", node, bad)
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
        elif t is ir.Lookup:
            _, bad = self._lookup(node)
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
        return None


def eval_const(node: ir.Node, tables: dict):
    """Evaluate a node without state references; returns (python value, fault)."""

    def no_state(cid):  # pragma: no cover - resolve only folds state-free nodes
        raise KeyError(cid)

    ev = Evaluator(tables, no_state)
    fault = ev.find_fault(node, True)
    if fault is not None:
        return None, fault
    v = ev.value(node)
    v = np.asarray(v)
    if v.shape != ():
        v = v.reshape(-1)[0]
    return v.item(), None
