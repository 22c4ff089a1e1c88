"""IR rewrites for consumers that need every outcome spelled out (the PRISM-language export).

The compiler itself never expands: it evaluates an outcome family's members
together (their variables on array axes) and takes the expectation of a
successor reward outcome by outcome, in one vectorised pass
(:mod:`mdpdsl.lower.evaluation`).  A target language without those
constructs gets them here as plain IR: one outcome per family member, and a
successor reward as the sum of probability times reward over the outcomes.
Expanded nodes are constant-folded as they are rebuilt.
"""

from __future__ import annotations

import itertools
from typing import Optional

from . import ir
from .resolve.folding import FoldFault, fold

__all__ = ["outcome_members", "expanded_outcomes", "expected_reward"]


def _substitute(node: ir.Node, leaf, tables: dict, memo: dict) -> ir.Node:
    """``node`` with each sub-node ``n`` replaced by ``leaf(n)`` where that is not ``None``, folded bottom-up."""
    got = memo.get(node)
    if got is not None:
        return got
    out = leaf(node)
    if out is None:
        out = ir.rebuild(node, lambda m: None if m is node else _substitute(m, leaf, tables, memo), {})
        try:
            out = fold(out, tables)
        except FoldFault:  # e.g. a division by zero in an outcome of probability 0: leave it to the target
            pass
    memo[node] = out
    return out


def outcome_members(outcome: ir.OutcomeIR, tables: dict) -> list[ir.OutcomeIR]:
    """The outcomes an outcome stands for: itself, or one per member of its family (variables replaced by values)."""
    if outcome.family is None:
        return [outcome]
    out = []
    for combo in itertools.product(*(v.values for v in outcome.family.vars)):
        value = {v: ir.Lit(x, v.ty) for v, x in zip(outcome.family.vars, combo, strict=True)}
        memo: dict = {}

        def leaf(n, value=value):
            return value.get(n) if type(n) is ir.FamilyVar else None

        prob = _substitute(outcome.prob, leaf, tables, memo)
        updates = {cid: _substitute(node, leaf, tables, memo) for cid, node in outcome.updates.items()}
        out.append(ir.OutcomeIR(prob, updates, outcome.span))
    return out


def expanded_outcomes(action: ir.ActionIR, tables: dict) -> list[ir.OutcomeIR]:
    """Every outcome of ``action``, family members one by one."""
    return [m for o in action.outcomes for m in outcome_members(o, tables)]


def expected_reward(value: ir.Node, action: ir.ActionIR, tables: dict) -> Optional[ir.Node]:
    """A reward that reads the successor (``x'``) as the expectation ``sum p * r`` over ``action``'s outcomes.

    Returns ``value`` itself when it reads no successor value.
    """
    if not ir.reads_successor(value):
        return value
    def successor(n, updates):
        if type(n) is not ir.Next:
            return None
        new = updates.get(n.cid)
        return new if new is not None else ir.Comp(n.cid, n.ty)

    terms = []
    for o in expanded_outcomes(action, tables):
        r = _substitute(value, lambda n, u=o.updates: successor(n, u), tables, {})
        if isinstance(r, ir.Lit) and float(r.value) == 0:
            continue
        terms.append(fold(ir.Bin("*", o.prob, r, ir.REAL), tables))
    if not terms:
        return ir.Lit(0.0, ir.REAL)
    acc = terms[0]
    for t in terms[1:]:
        acc = fold(ir.Bin("+", acc, t, ir.REAL), tables)
    return acc
