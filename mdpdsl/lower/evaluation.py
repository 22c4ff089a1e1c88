"""Evaluating a block: terminal states, available actions, successors, probabilities, rewards.

Every guard, probability, update and reward is one numpy expression over
the block's compact component arrays; the ``(n, A, O)`` successor arrays are
written outcome by outcome, broadcasting only there.  An outcome family
(``for r in S: PROB : UPDATES``) is evaluated once for all its members: its
variables are extra axes in front of the states' axes
(:class:`~mdpdsl.ir.FamilyVar`), and it fills one outcome slot per member.
A reward that reads the successor (``x'``) is the expectation over the
outcomes of the reward with each outcome's updates put in
(:func:`expected_successor_reward`), computed in the same pass.  Model checks run on the
way (:mod:`mdpdsl.lower.checks`), in a fixed order, so the first error found
is the same for every build.  :meth:`mdpdsl.lower.Lowering.evaluate` strings
these steps together and returns a :class:`BlockResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .. import ir
from . import checks
from .blocks import Block

__all__ = ["BlockResult", "TransitionArrays", "is_deterministic", "evaluate_terminal", "evaluate_action",
           "evaluate_rewards", "expected_successor_reward", "evaluate_labels", "family_sum",
           "clock_successors"]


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
    labels:
        Label name -> ``(n,)`` the states where the label holds.
    """

    terminal: np.ndarray
    mask: np.ndarray
    cols: Optional[np.ndarray]
    probs: Optional[np.ndarray]
    entries: Optional[np.ndarray]
    R: np.ndarray
    parts: dict
    labels: dict = field(default_factory=dict)


def is_deterministic(mir: ir.ModelIR) -> bool:
    """Every action has one outcome of constant probability 1 (then ``probs`` is not stored)."""
    return all(len(a.outcomes) == 1 and a.outcomes[0].family is None and isinstance(a.outcomes[0].prob, ir.Lit)
               and float(a.outcomes[0].prob.value) == 1.0 for a in mir.actions)


def family_sum(arr, family: Optional[ir.OutcomeFamily], state_ndim: int):
    """The sum over an outcome family's members of a compact array (members on its leading axes).

    An array with no more axes than the states' does not depend on the
    family: every member contributes it.  Along a leading axis of length 1
    (the array does not read that variable) each of the variable's values does.
    """
    arr = np.asarray(arr)
    if family is None:
        return arr
    if arr.ndim <= state_ndim:
        return arr * family.size
    lead = len(family.vars)
    covered = int(np.prod(arr.shape[:lead]))
    out = arr.sum(axis=tuple(range(lead)))
    return out * (family.size // covered) if covered != family.size else out


#: Blocks of at most this many (state, action, outcome) entries fill their successor arrays slot-major,
#: each outcome one contiguous write, and transpose them once at the end: writing an outcome's slot straight
#: into the ``(n, A, O)`` arrays touches a cache line per state for every slot, which is most of what a small
#: block costs.  Larger blocks (the flat compile's) write in place: no second copy of their arrays.
STAGED_ENTRIES = 1 << 18


def _split_leading(arr: np.ndarray, shape: tuple) -> np.ndarray:
    """A view of ``arr`` with its first axis split into ``shape`` (never a copy: it is written through)."""
    view = arr.view()
    view.shape = shape + arr.shape[1:]
    return view


class TransitionArrays:
    """The availability mask and (optionally) the successor arrays of a block, filled action by action.

    Outcomes are written through slot-major arrays (``(A, O) + block shape``):
    for a block of at most :data:`STAGED_ENTRIES` entries, contiguous arrays of
    their own that :meth:`finish` transposes into ``cols``/``probs``/``entries``;
    for a larger one, views of those arrays.  The arrays are the same either way.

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
        self._n_slots = (n, A, O)
        self.mask = np.zeros((n, A), dtype=np.bool_)
        self._mask = self.mask.reshape(shape + (A,))
        self.cols = self.probs = self.entries = None
        self._cols = self._probs = self._entries = None
        self.deterministic = is_deterministic(low.ir)
        self._staged = want_cols and n * A * O <= STAGED_ENTRIES
        if self._staged:
            self._cols = np.zeros((A, O) + shape, dtype=low.index_dtype)
            if not self.deterministic:
                self._probs = np.zeros((A, O) + shape, dtype=np.float64)
                self._entries = np.zeros((A, O) + shape, dtype=np.bool_)
        elif want_cols:
            self.cols = np.zeros((n, A, O), dtype=low.index_dtype)
            self._cols = _slot_major(self.cols, shape)
            if not self.deterministic:
                self.probs = np.zeros((n, A, O), dtype=np.float64)
                self.entries = np.zeros((n, A, O), dtype=np.bool_)
                self._probs = _slot_major(self.probs, shape)
                self._entries = _slot_major(self.entries, shape)
        if want_cols and self.deterministic:
            self.entries = self.mask.reshape(n, A, 1)  # one outcome of probability 1: entries = mask
        self._base = block.base.reshape(shape)
        self._block = block
        self._code_parts: dict = {}

    def set_available(self, aid: int, available) -> None:
        self._mask[..., aid] = available

    def set_outcome(self, aid: int, j: int, delta, prob, relevant, family: Optional[ir.OutcomeFamily] = None) -> None:
        """Outcome slot ``j`` of action ``aid``: successor ``code + delta`` with ``prob`` where ``relevant``.

        An outcome family fills the slots ``j .. j + family.size - 1``, one per
        member (``delta``, ``prob`` and ``relevant`` carry the members on their leading axes).
        """
        if self._cols is None:
            return
        if family is None:
            np.add(self._base, delta, out=self._cols[aid, j], casting="unsafe")
            if not self.deterministic:
                self._probs[aid, j] = prob
                self._entries[aid, j] = relevant
            return
        k = slice(j, j + family.size)
        np.add(self._base, delta, out=_split_leading(self._cols[aid, k], family.shape), casting="unsafe")
        _split_leading(self._probs[aid, k], family.shape)[...] = prob
        _split_leading(self._entries[aid, k], family.shape)[...] = relevant

    def code_part(self, cid: int) -> np.ndarray:
        """Component ``cid``'s part of the block's state codes (its digits times its stride; compact, computed once)."""
        got = self._code_parts.get(cid)
        if got is None:
            low = self._block.lowering
            digits = low.ir.components[cid].digits_of(self._block.comp_value(cid))
            got = self._code_parts[cid] = digits * int(low.strides[cid])
        return got

    def finish(self) -> None:
        """Put the staged outcomes into ``cols``/``probs``/``entries`` (after the last :meth:`set_outcome`)."""
        if not self._staged:
            return
        self._staged = False
        self.cols = _state_major(self._cols, self._n_slots)
        if not self.deterministic:
            self.probs = _state_major(self._probs, self._n_slots)
            self.entries = _state_major(self._entries, self._n_slots)


def _slot_major(arr: np.ndarray, shape: tuple) -> np.ndarray:
    """A ``(A, O) + shape`` view of ``(n, A, O)`` slots."""
    return np.moveaxis(arr.reshape(shape + arr.shape[1:]), (-2, -1), (0, 1))


def _state_major(staged: np.ndarray, n_slots: tuple) -> np.ndarray:
    """``(A, O) + shape`` staged slots as a new C-ordered ``(n, A, O)`` array."""
    return np.ascontiguousarray(np.moveaxis(staged, (0, 1), (-2, -1))).reshape(n_slots)


def evaluate_terminal(block: Block):
    """The block's terminal states (compact boolean array)."""
    mir = block.lowering.ir
    if mir.terminal is None:
        return np.asarray(False)
    checks.check_fault(block, block.ev, mir.terminal, True, "the terminal condition")
    return block.ev.value(mir.terminal)


def evaluate_labels(block: Block) -> dict:
    """Label name -> ``(n,)`` the block's states where the label holds."""
    out = {}
    for label in block.lowering.ir.labels:
        checks.check_fault(block, block.ev, label.node, True, f"label '{label.name}'")
        out[label.name] = block.flat(block.ev.value(label.node), np.bool_).copy()
    return out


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
    slot = 0
    for j, outcome in enumerate(action.outcomes):
        where = f"action '{action.name}'" + (f", outcome {j + 1}" if len(action.outcomes) > 1 else "")
        checks.check_fault(block, ev, outcome.prob, available, f"the probability of {where}")
        prob = np.asarray(ev.value(outcome.prob), dtype=np.float64)
        checks.check_probability_range(block, outcome, where, prob, available)
        if not (isinstance(outcome.prob, ir.Lit) and 0.0 <= prob <= 1.0):  # a constant in [0, 1] stays as it is
            prob = checks.clamp_probability(prob)
        total = total + family_sum(prob, outcome.family, len(block.shape))
        relevant = available & (prob > 0)
        if np.any(relevant):
            delta = _outcome_delta(block, outcome, where, relevant, arrays)
            arrays.set_outcome(action.aid, slot, delta, prob, relevant, outcome.family)
        slot += outcome.count
    checks.check_probability_sum(block, action, total, available)
    if slot > len(action.outcomes):
        ev.forget_family_values()
    return available


def _outcome_delta(block: Block, outcome: ir.OutcomeIR, where: str, relevant, arrays: TransitionArrays):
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
        if not low.update_within_domain(cid, node, value):
            checks.check_update_domain(block, comp, where, value, digits, relevant, node.span or outcome.span)
        delta = delta + (digits * int(low.strides[cid]) - arrays.code_part(cid))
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
        for i, term in enumerate(rewards):
            if term.actions is not None and aid not in term.actions:
                continue
            if isinstance(term.value, ir.Lit) and term.value.value == 0:
                continue
            successors = low.successor_rewards.get((i, aid))
            if successors is not None:
                val = expected_successor_reward(block, ev, term, successors, avail)
            else:
                checks.check_fault(block, ev, term.value, avail, f"reward '{term.name}'")
                val = np.asarray(ev.value(term.value), dtype=np.float64)
            if want_parts:
                parts[term.name][aid] = val
            if acc is None:
                acc = val
            elif low.reward_total_can_overflow(aid):
                with np.errstate(over="ignore"):  # an infinite total is reported below, not warned about
                    acc = acc + val
            else:
                acc = acc + val
        if acc is not None:
            if low.reward_total_can_overflow(aid):
                checks.check_rewards_finite(block, low.ir.actions[aid], acc, avail)
            R_view[..., aid] = np.where(avail, acc, 0.0) if avail.ndim else (acc if bool(avail) else 0.0)
    return R, parts


def expected_successor_reward(block: Block, ev, term: ir.RewardTerm, successors: list, available) -> np.ndarray:
    """``sum over outcomes of p * r(s, s')`` for a reward that reads the successor (``x'``), over the block.

    ``successors`` are ``(outcome, value)`` pairs: the reward with each
    outcome's updates in place of its successor reads (an outcome family's
    members on leading axes, summed over here).
    """
    base = block.ev
    ndim = len(block.shape)
    total = np.asarray(0.0)
    for outcome, node in successors:
        prob = np.asarray(base.value(outcome.prob), dtype=np.float64)
        relevant = available & (prob > 0)
        if not np.any(relevant):
            continue
        checks.check_fault(block, ev, node, relevant, f"reward '{term.name}'")
        value = np.asarray(ev.value(node), dtype=np.float64)
        with np.errstate(invalid="ignore", over="ignore"):  # where the outcome cannot happen, value may be anything
            paid = np.where(relevant, prob * value, 0.0)
        total = total + family_sum(paid, outcome.family, ndim)
        if outcome.family is not None:
            base.forget_family_values()
            ev.forget_family_values()
    return total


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
