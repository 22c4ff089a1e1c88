"""Running the bi-level policy on the flat model.

:class:`BiLevelController` plugs into :func:`mdpdsl.simulate.simulate` (same
simulator, same seeds as flat policies).  At ``exact`` fidelity it re-decides
at every step (:mod:`.exact`; its exact value is computed there).  At the
other fidelities it runs the chosen option until it ends, and
:func:`evaluate_controller` computes its exact expected return from a
distribution of flat states by propagating the distribution over (flat
state, active option) pairs step by step, evaluating the flat model's IR only
on the states that carry mass.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..model import CompiledModel

__all__ = ["BiLevelController", "evaluate_controller", "choose_actions"]


def choose_actions(bl, codes: np.ndarray, option: np.ndarray):
    """Flat actions for flat states ``codes`` whose active options are ``option`` (-1: decide now).

    Returns ``(actions, option)``: decisions are taken with the high level where
    no option is active or the active one has ended.
    """
    codes = np.asarray(codes, dtype=np.int64)
    option = np.asarray(option, dtype=np.int64).copy()
    digits = bl.codec.digits(codes)
    K = bl.n_targets
    # Options end where their stop condition holds; one-step completion options always end.
    option[option > K] = -1
    for k, low in enumerate(bl.lows):
        sel = option == k
        if sel.any():
            p = low.project(digits[sel])
            ended = bl.option_stops(k)[p]
            if ended.any():
                option[np.flatnonzero(sel)[ended]] = -1
    need = option < 0
    if need.any():
        option[need] = bl.high.best_of(codes[need])
        # A declared high level offers every target in every state (as the reference does), also one
        # whose option has already ended here (goal reached or out of reach), where its low level has no
        # action; the reference then runs that target's low level, which heads for the exit: run the
        # finish option instead.  (Exact and optimistic high levels never offer an ended option.)
        for k in range(K):
            sel = np.flatnonzero(need & (option == k))
            if sel.size:
                ended = bl.option_stops(k)[bl.lows[k].project(digits[sel])]
                option[sel[ended]] = K
    actions = np.full(codes.size, -1, dtype=np.int64)
    for k, low in enumerate(bl.lows):
        sel = option == k
        if not sel.any():
            continue
        p = low.project(digits[sel])
        a = low.policy.actions[p].astype(np.int64)
        actions[sel] = np.where(a >= 0, low.flat_actions[np.maximum(a, 0)], -1)
    done = option > K
    actions[done] = option[done] - K - 1
    return actions, option


class BiLevelController:
    """A :class:`~mdpdsl.simulate.Controller`: high-level decisions, low-level actions."""

    def __init__(self, bl, flat_model: Optional[CompiledModel]):
        self.bl = bl
        self.model = flat_model

    def _codes(self, states):
        if self.model is None:
            return np.asarray(states, dtype=np.int64)
        return self.model.codec.code_of_index(states)

    def reset(self, states):
        return np.full(np.asarray(states).size, -1, dtype=np.int64)

    def act(self, states, memory, alive):
        actions = np.zeros(np.asarray(states).size, dtype=np.int64)
        idx = np.flatnonzero(alive)
        if idx.size and self.bl.exact is not None:
            # Re-decides at every step; the memory records the decision (for labels), nothing depends on it.
            dec, a = self.bl.exact.decide(self.bl.keys_of_codes(self._codes(states[idx])))
            actions[idx] = np.maximum(a, 0)
            memory = memory.copy()
            memory[idx] = dec
            return actions, memory
        if idx.size:
            a, opt = choose_actions(self.bl, self._codes(states[idx]), memory[idx])
            actions[idx] = np.maximum(a, 0)
            memory = memory.copy()
            memory[idx] = opt
        return actions, memory


def evaluate_controller(bl, roots: Optional[np.ndarray] = None, probs: Optional[np.ndarray] = None) -> float:
    """Exact expected discounted return of the bi-level controller from a distribution of flat states."""
    if roots is None:
        roots = bl.roots()
        probs = np.full(roots.size, 1.0 / roots.size)
    codes = np.asarray(roots, dtype=np.int64)
    mass = np.asarray(probs, dtype=np.float64)
    option = np.full(codes.size, -1, dtype=np.int64)
    flat = bl.flat
    gamma = bl.ir.discount
    total = 0.0
    horizon = bl.ir.clock.size + 1
    for _ in range(horizon):
        digits = bl.codec.digits(codes)
        alive = ~bl._flat_terminal(digits)
        codes, mass, option = codes[alive], mass[alive], option[alive]
        if codes.size == 0:
            break
        actions, option = choose_actions(bl, codes, option)
        block = flat.batch_block(codes)
        res = flat.evaluate(block, want_parts=False)
        cols, probs_, entries, R = res.cols, res.probs, res.entries, res.R
        n = codes.size
        ar = np.arange(n)
        total += float(np.dot(mass, R[ar, actions]))
        c = cols[ar, actions]  # (n, O)
        e = entries[ar, actions]
        p = np.ones(e.shape) if probs_ is None else probs_[ar, actions]
        src = np.nonzero(e)
        new_codes = c[src].astype(np.int64)
        new_mass = mass[src[0]] * p[src] * gamma
        new_option = option[src[0]]
        # Merge equal (state, option) pairs.
        key = np.stack([new_codes, new_option], axis=1)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        merged = np.zeros(uniq.shape[0])
        np.add.at(merged, inv, new_mass)
        codes, option, mass = uniq[:, 0], uniq[:, 1], merged
    return total
