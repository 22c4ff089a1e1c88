"""Evaluating a block: terminal states, available actions, successors, probabilities, rewards.

Every guard, probability, update and reward is one numpy expression over
the block's compact component arrays; the ``(n, A, O)`` successor arrays are
written outcome by outcome, broadcasting only there.  Model checks run on the
way (:mod:`mdpdsl.lower.checks`), in a fixed order, so the first error found
is the same for every build.  :meth:`mdpdsl.lower.Lowering.evaluate` strings
these steps together and returns a :class:`BlockResult`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import ir
from . import checks
from .blocks import Block

__all__ = ["BlockResult", "TransitionArrays", "is_deterministic", "evaluate_terminal", "evaluate_action",
           "evaluate_rewards", "clock_successors"]


@dataclass
class BlockResult:
    """Everything evaluating a block of ``n`` states gives (``A`` actions, ``O`` outcome slots).

    Attributes
    ----------
    terminal:
        ``(n,)`` terminal states.
    mask:
        ``(n, A)`` available actions (none in terminal states).
    cols:
        ``(n, A, O)`` successor codes; ``None`` when evaluated without columns.
    probs:
        ``(n, A, O)`` outcome probabilities; ``None`` when every entry has
        probability 1 (a deterministic model) or without columns.
    entries:
        ``(n, A, O)`` which ``cols``/``probs`` entries are transitions
        (available action, positive probability); ``None`` without columns.
    R:
        ``(n, A)`` expected immediate rewards (0 where unavailable).
    parts:
        Reward term name -> per action, the term's compact array over the
        block (broadcastable to its shape), or ``None`` where the term pays
        nothing; all ``None`` when evaluated without parts.
    """

    terminal: np.ndarray
    mask: np.ndarray
    cols: Optional[np.ndarray]
    probs: Optional[np.ndarray]
    entries: Optional[np.ndarray]
    R: np.ndarray
    parts: dict


def is_deterministic(mir: ir.ModelIR) -> bool:
    """Every action has one outcome of constant probability 1 (then ``probs`` is not stored)."""
    return all(len(a.outcomes) == 1 and isinstance(a.outcomes[0].prob, ir.Lit) and float(a.outcomes[0].prob.value) == 1.0
               for a in mir.actions)


class TransitionArrays:
    """The availability mask and (optionally) the successor arrays of a block, filled action by action.

    Parameters
    ----------
    block:
        The block.
    want_cols:
        Allocate ``cols``/``probs``/``entries`` (else they stay ``None``).
    """

    def __init__(self, block: Block, want_cols: bool):
        low = block.lowering
        n, A, O, shape = block.n, low.n_actions, low.max_outcomes, block.shape
        self.mask = np.zeros((n, A), dtype=np.bool_)
        self._mask = self.mask.reshape(shape + (A,))
        self.cols = self.probs = self.entries = None
        self.deterministic = is_deterministic(low.ir)
        if want_cols:
            self.cols = np.zeros((n, A, O), dtype=low.index_dtype)
            self._cols = self.cols.reshape(shape + (A, O))
            if self.deterministic:
                self.entries = self.mask.reshape(n, A, 1)  # one outcome of probability 1: entries = mask
            else:
                self.probs = np.zeros((n, A, O), dtype=np.float64)
                self.entries = np.zeros((n, A, O), dtype=np.bool_)
                self._probs = self.probs.reshape(shape + (A, O))
                self._entries = self.entries.reshape(shape + (A, O))
        self._base = block.base.reshape(shape)

    def set_available(self, aid: int, available) -> None:
        self._mask[..., aid] = available

    def set_outcome(self, aid: int, j: int, delta, prob, relevant) -> None:
        """Outcome ``j`` of action ``aid``: successor ``code + delta`` with ``prob`` where ``relevant``."""
        if self.cols is None:
            return
        np.add(self._base, delta, out=self._cols[..., aid, j], casting="unsafe")
        if not self.deterministic:
            self._probs[..., aid, j] = prob
            self._entries[..., aid, j] = relevant


def evaluate_terminal(block: Block):
    """The block's terminal states (compact boolean array)."""
    mir = block.lowering.ir
    if mir.terminal is None:
        return np.asarray(False)
    checks.check_fault(block, block.ev, mir.terminal, True, "the terminal condition")
    return block.ev.value(mir.terminal)


def evaluate_action(block: Block, action: ir.ActionIR, nonterminal, arrays: TransitionArrays):
    """Evaluate one action over the block; its availability (compact), or ``None`` if it is nowhere available."""
    ev = block.ev
    if action.guard is not None:
        checks.check_fault(block, ev, action.guard, nonterminal, f"the guard of action '{action.name}'")
        available = ev.value(action.guard) & nonterminal
    else:
        available = nonterminal
    if not np.any(available):
        return None
    arrays.set_available(action.aid, available)
    total = 0.0
    for j, outcome in enumerate(action.outcomes):
        where = f"action '{action.name}'" + (f", outcome {j + 1}" if len(action.outcomes) > 1 else "")
        checks.check_fault(block, ev, outcome.prob, available, f"the probability of {where}")
        prob = np.asarray(ev.value(outcome.prob), dtype=np.float64)
        checks.check_probability_range(block, outcome, where, prob, available)
        total = total + prob
        relevant = available & (prob > 0)
        if not np.any(relevant):
            continue
        delta = _outcome_delta(block, outcome, where, relevant)
        arrays.set_outcome(action.aid, j, delta, prob, relevant)
    checks.check_probability_sum(block, action, total, available)
    return available


def _outcome_delta(block: Block, outcome: ir.OutcomeIR, where: str, relevant):
    """How an outcome changes the state code (compact), after the domain and clock checks."""
    low = block.lowering
    ev = block.ev
    clock = low.ir.clock
    delta = np.asarray(0, dtype=np.int64)
    new_clock = None
    for cid, node in outcome.updates.items():
        comp = low.ir.components[cid]
        checks.check_fault(block, ev, node, relevant, f"the update of '{comp.name}' in {where}")
        value = ev.value(node)
        digits = comp.digits_of(value)
        checks.check_update_domain(block, comp, where, value, digits, relevant, node.span or outcome.span)
        delta = delta + (digits - comp.digits_of(block.comp_value(cid))) * int(low.strides[cid])
        if clock is not None and cid == clock.cid:
            new_clock = value
    if clock is not None:
        checks.check_clock_increases(block, where, outcome, new_clock, relevant)
    return delta


def evaluate_rewards(block: Block, available: dict, want_parts: bool) -> tuple[np.ndarray, dict]:
    """``(R, parts)`` of the block (see :class:`BlockResult`); ``available``: action id -> compact availability."""
    low = block.lowering
    rewards = low.ir.rewards
    A = low.n_actions
    R = np.zeros((block.n, A), dtype=np.float64)
    R_view = R.reshape(block.shape + (A,))
    parts: dict[str, list] = {t.name: [None] * A for t in rewards}
    for aid, avail in available.items():
        ev = block.ev.with_action(aid)
        acc = None
        for term in rewards:
            if term.actions is not None and aid not in term.actions:
                continue
            if isinstance(term.value, ir.Lit) and term.value.value == 0:
                continue
            checks.check_fault(block, ev, term.value, avail, f"reward '{term.name}'")
            val = np.asarray(ev.value(term.value), dtype=np.float64)
            if want_parts:
                parts[term.name][aid] = val
            acc = val if acc is None else acc + val
        if acc is not None:
            R_view[..., aid] = np.where(avail, acc, 0.0) if avail.ndim else (acc if bool(avail) else 0.0)
    return R, parts


def clock_successors(block: Block, t: int) -> np.ndarray:
    """Clock digits that the states of a block of clock layer ``t`` can move to (no checks, no matrices)."""
    mir = block.lowering.ir
    clock = mir.clock
    ev = block.ev
    term = ev.value(mir.terminal) if mir.terminal is not None else np.asarray(False)
    out = set()
    with np.errstate(all="ignore"):
        for a in mir.actions:
            avail = (ev.value(a.guard) & ~term) if a.guard is not None else ~term
            if not np.any(avail):
                continue
            for o in a.outcomes:
                p = np.asarray(ev.value(o.prob), dtype=np.float64)
                rel = np.asarray(avail & (p > 0))
                if not rel.any():
                    continue
                node = o.updates.get(clock.cid)
                if node is None:
                    out.add(t)
                    continue
                # Broadcast only over the axes the two compact arrays read, not the whole layer.
                v, rel = np.broadcast_arrays(np.asarray(ev.value(node)), rel)
                out.update(clock.digits_of(np.unique(v[rel])).tolist())
    return np.array(sorted(out), dtype=np.int64)
