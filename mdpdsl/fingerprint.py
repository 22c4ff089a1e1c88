"""Fingerprints of a model's semantics: has a saved policy or mission been solved for *this* model?

A fingerprint digests what a compiled model means, not how it is written:
the resolved IR (state components, actions, their guards, probabilities and
updates, rewards, terminal and initial conditions, goals and heuristics; no
spans, names of formulas or comments), the parameter values, the contents
of every table (so of the data files read) and, for a policy, the shape of
the matrices it was solved on.  A comment or a reformatting leaves it
unchanged; another parameter value, an edited expression or a changed data
file changes it.  It is stored in saved policies, models and missions
(:meth:`mdpdsl.policy.Policy.save`, :meth:`mdpdsl.model.CompiledModel.save`,
:func:`mdpdsl.bilevel.io.save_mission`).
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Optional

import numpy as np

from . import ir
from .errors import Diagnostic, MdpdslError
from .values import format_value

__all__ = ["FINGERPRINT_VERSION", "ir_fingerprint", "model_fingerprint", "policy_mismatch"]

#: Part of every fingerprint: fingerprints of another version are "unknown", not "different".
FINGERPRINT_VERSION = "mdpdsl-semantics-1"


def _scalar(v) -> str:
    """A field value that is not a node, canonically (``1``, ``1.0`` and ``True`` differ)."""
    if hasattr(v, "item") and not isinstance(v, np.ndarray):
        v = v.item()
    if isinstance(v, (frozenset, set)):
        return "{" + ",".join(sorted(_scalar(x) for x in v)) + "}"
    if isinstance(v, tuple):
        return "(" + ",".join(_scalar(x) for x in v) + ")"
    if isinstance(v, ir.Ty):
        return f"Ty({v.kind},{v.enum},{_scalar(v.items)})"
    return f"{type(v).__name__}:{v!r}"


class _Digests:
    """Digests of IR nodes, each computed once (by identity; nodes are immutable), without recursion."""

    def __init__(self):
        self._by_id: dict = {}
        self._keep: list = []  # keeps the digested nodes alive, so their ids stay theirs

    def of(self, node: Optional[ir.Node]) -> str:
        if node is None:
            return "-"
        got = self._by_id.get(id(node))
        if got is not None:
            return got
        stack = [(node, False)]
        while stack:
            n, ready = stack.pop()
            if id(n) in self._by_id:
                continue
            kids = n.children()
            if not ready:
                stack.append((n, True))
                stack.extend((k, False) for k in kids if id(k) not in self._by_id)
                continue
            self._by_id[id(n)] = self._digest(n)
            self._keep.append(n)
        return self._by_id[id(node)]

    def _digest(self, n: ir.Node) -> str:
        h = hashlib.sha256(type(n).__name__.encode())
        for f in dataclasses.fields(n):
            if not f.compare:
                continue
            v = getattr(n, f.name)
            if isinstance(v, ir.Node):
                part = self._by_id[id(v)]
            elif isinstance(v, tuple) and v and all(isinstance(x, ir.Node) for x in v):
                part = "[" + ",".join(self._by_id[id(x)] for x in v) + "]"
            else:
                part = _scalar(v)
            h.update(f"|{f.name}={part}".encode())
        return h.hexdigest()


def _table_digest(t: ir.Table) -> str:
    h = hashlib.sha256(f"{t.name}|{_scalar(t.ty)}".encode())
    for d in t.domains:
        h.update(f"|{d.kind},{d.lo},{d.size},{_scalar(tuple(d.elements))}".encode())
    a = np.ascontiguousarray(t.array)
    h.update(f"|{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def ir_fingerprint(mir: ir.ModelIR) -> str:
    """The fingerprint of a resolved model's semantics (hex SHA-256; see the module docstring)."""
    nodes = _Digests()
    h = hashlib.sha256(FINGERPRINT_VERSION.encode())

    def put(*parts) -> None:
        h.update(("\x1f".join(str(p) for p in parts) + "\x1e").encode())

    put("discount", _scalar(float(mir.discount)))
    for name in sorted(mir.params):
        put("param", name, _scalar(mir.params[name]))
    for c in mir.components:
        init = None if c.init is None else tuple(int(x) for x in np.asarray(c.init).reshape(-1))
        put("component", c.name, c.kind, c.lo, c.size, c.labels, c.tag, c.is_clock, c.family, c.index, init)
    for name in sorted(mir.tables):
        put("table", _table_digest(mir.tables[name]))
    for a in mir.actions:
        put("action", a.name, a.family, a.index, nodes.of(a.guard))
        for o in a.outcomes:
            put("outcome", nodes.of(o.prob), *(f"{cid}:{nodes.of(v)}" for cid, v in sorted(o.updates.items())))
    for r in mir.rewards:
        put("reward", r.name, r.tag, r.family, r.index, nodes.of(r.value),
            None if r.actions is None else sorted(r.actions))
    put("terminal", nodes.of(mir.terminal))
    put("init", nodes.of(mir.init_predicate))
    put("goals", mir.goal_set, *(f"{_scalar(k)}:{nodes.of(v)}" for k, v in sorted(mir.goals.items(), key=lambda kv: _scalar(kv[0]))))
    hz = mir.heuristic
    if hz is not None:
        put("heuristic", hz.discount_mode, nodes.of(hz.reward), hz.target_set,
            *(f"leg {_scalar(k)}:" + ",".join(f"{cid}:{nodes.of(v)}" for cid, v in sorted(leg.items()))
              for k, leg in sorted(hz.legs.items(), key=lambda kv: _scalar(kv[0]))),
            "finish:" + ("-" if hz.finish is None else ",".join(f"{cid}:{nodes.of(v)}" for cid, v in sorted(hz.finish.items()))),
            *(f"arrive {_scalar(k)}:{nodes.of(v)}" for k, v in sorted(hz.arrive.items(), key=lambda kv: _scalar(kv[0]))))
    return h.hexdigest()


def model_fingerprint(mir: ir.ModelIR, n_states: int, n_actions: int) -> str:
    """The fingerprint of a model built with ``n_states`` states and ``n_actions`` actions (what a policy is solved on)."""
    return hashlib.sha256(f"{ir_fingerprint(mir)}|{int(n_states)}|{int(n_actions)}".encode()).hexdigest()


def policy_mismatch(saved: Optional[str], saved_params: Optional[dict], current: str, current_params: dict,
                    what: str) -> Optional[str]:
    """Compare a saved fingerprint with the current model's; ``None`` if they agree.

    Returns a warning when ``saved`` is ``None`` (a file written before
    fingerprints, which cannot be checked).

    Raises
    ------
    MdpdslError
        ``E802`` when they differ, naming the parameters whose values differ, if any.
    """
    if saved is None:
        return (f"{what} carries no model fingerprint (written by an older mdpdsl), so it cannot be checked "
                "against this model beyond its number of states")
    if saved == current:
        return None
    notes = []
    if saved_params is not None:
        for name in sorted(set(saved_params) | set(current_params)):
            old, new = saved_params.get(name), current_params.get(name)
            if old != new:
                notes.append(f"parameter {name} was {_shown(old)} when it was solved, it is {_shown(new)} now")
    if not notes:
        notes.append("the parameters are the same: the model's expressions, its data files or its build "
                     "(--reachable) differ")
    raise MdpdslError(Diagnostic("E802", f"{what} was solved for a different model", notes=tuple(notes),
                                 hint="pass the -p values and data files it was solved with, or solve again"))


def _shown(v) -> str:
    return "unset" if v is None else format_value(v)
