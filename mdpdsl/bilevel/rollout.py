"""Rollouts of the exact controller: rounds of policy improvement on it, each by the previous round's own values.

The exact fidelity's controller (:class:`~mdpdsl.bilevel.exact.ExactHighLevel`, "the base") weighs a few
candidates at every step — its options' next actions, primitive steps at events, moves chosen by one step on
the high level's values. Where the optimum waits or detours (for a site worth more later, around a hazard),
the high level's values under-rate the state that move leads to, and no candidate proposes it, although the
base itself does well from there. The rollout weighs **every** flat action by one step on the base's own
exact values, ``r + gamma * sum p W(s')``, and takes the strictly best one (above the base's own action's,
to :data:`~mdpdsl.bilevel.layout.TIE_TOLERANCE` relative), else the base's decision; then it follows the
rollout again from the next state. By the policy improvement theorem its exact value is at least the base's
from every state (tested on every audited state).  A second round is the rollout of the first (every
action weighed by one step on the first round's values), and so on: each round can only raise the value, and
costs more (the previous round is evaluated from every successor of every action of the states it reaches).

Its value is computed as the base's: forward over the states the rollout reaches from the queried ones, one
generation at a time (the base's values at every successor of every action, from the engine, batched), then
backward one clock layer at a time, the latest first — every step advances the clock. Everything here is
numpy on arrays both engines give bit-identically (the base's values, the flat step), so the rollout is the
same to the last bit whichever engine runs the base. Known states are kept in a store (sorted keys), so a
plan, a simulation and an audit of the same mission share the work.
"""

from __future__ import annotations

import numpy as np

from .layout import TIE_TOLERANCE, unique_ints
from .nphigh import all_steps, most_likely_path

_I64 = np.int64


class RolloutStore:
    """A round's known states: sorted ``keys`` with their exact ``values``, ``decisions`` (``0..NC-1`` an
    option, ``NC+a`` flat action ``a``, -1 where nothing is offered) and flat ``actions``."""

    def __init__(self):
        self.keys = np.zeros(0, dtype=_I64)
        self.values = np.zeros(0)
        self.decisions = np.zeros(0, dtype=_I64)
        self.actions = np.zeros(0, dtype=_I64)

    def find(self, keys) -> tuple:
        """``(found, index)`` of each key (``index`` is meaningful only where found)."""
        keys = np.asarray(keys, dtype=_I64)
        if not self.keys.size:
            return np.zeros(keys.shape, dtype=bool), np.zeros(keys.shape, dtype=_I64)
        i = np.minimum(np.searchsorted(self.keys, keys), self.keys.size - 1)
        return self.keys[i] == keys, i

    def add(self, keys, values, decisions, actions) -> None:
        """Insert new keys (not in the store yet)."""
        k = np.concatenate([self.keys, keys])
        order = np.argsort(k, kind="stable")
        self.keys = k[order]
        self.values = np.concatenate([self.values, values])[order]
        self.decisions = np.concatenate([self.decisions, decisions])[order]
        self.actions = np.concatenate([self.actions, actions])[order]


class BaseController:
    """The controller the first round improves on: the exact controller itself (``hl.base_values``,
    ``hl.base_decide``)."""

    def __init__(self, hl):
        self.hl = hl

    def values(self, keys) -> np.ndarray:
        return self.hl.base_values(keys)

    def decide(self, keys) -> tuple:
        return self.hl.base_decide(keys)


def rounds_of(hl, rounds: int):
    """The last of ``rounds`` rounds of rollout over ``hl``'s exact controller (None for none)."""
    inner, last = BaseController(hl), None
    for _ in range(int(rounds)):
        last = inner = Rollout(hl, inner)
    return last


class Rollout:
    """One round of rollout over ``inner`` (the exact controller, or the previous round): ``hl`` (an
    :class:`~mdpdsl.bilevel.exact.ExactHighLevel`) provides ``data`` (``Dims, Opts, Steps``) and
    ``step(key, decision)``; ``inner`` provides ``values(keys)`` and ``decide(keys)``.
    """

    def __init__(self, hl, inner):
        self.hl = hl
        self.inner = inner
        self.store = RolloutStore()

    def chain(self) -> list:
        """Every round up to this one, the first first."""
        out = self.inner.chain() if isinstance(self.inner, Rollout) else []
        return out + [self]

    # ---------------------------------------------------------------- values
    def values(self, keys) -> np.ndarray:
        """Exact expected discounted return of this round from each key (0 at terminal keys)."""
        Dm, _Op, St = self.hl.data
        keys = np.asarray(keys, dtype=_I64)
        live = ~St.term_z[keys % int(Dm.nZ)]
        self._evaluate(keys[live])
        out = np.zeros(keys.size)
        _found, i = self.store.find(keys[live])
        out[live] = self.store.values[i]
        return out

    def decide(self, keys) -> tuple:
        """``(decision, flat action)`` of this round at each key (-1 at terminal keys)."""
        Dm, _Op, St = self.hl.data
        keys = np.asarray(keys, dtype=_I64)
        live = np.flatnonzero(~St.term_z[keys % int(Dm.nZ)])
        self._evaluate(keys[live])
        dec = np.full(keys.size, -1, dtype=_I64)
        act = np.full(keys.size, -1, dtype=_I64)
        _found, i = self.store.find(keys[live])
        dec[live] = self.store.decisions[i]
        act[live] = self.store.actions[i]
        return dec, act

    def path(self, key: int, threshold: float, max_steps: int):
        """This round's most likely path from ``key``, as :meth:`ExactHighLevel.path` returns it."""
        Dm, _Op, St = self.hl.data
        nZ = int(Dm.nZ)
        self._evaluate(np.array([key], dtype=_I64))

        def decision_of(cur):  # every state on the way was evaluated above
            return int(self.store.decisions[self.store.find(np.array([cur], dtype=_I64))[1][0]])

        return most_likely_path(decision_of, self.hl.step, lambda cur: bool(St.term_z[cur % nZ]), key, threshold,
                                max_steps)

    # ---------------------------------------------------------------- saved missions
    def items(self) -> tuple:
        """``(keys, values, decisions, actions)`` of every state evaluated so far."""
        s = self.store
        return s.keys.copy(), s.values.copy(), s.decisions.astype(np.int32), s.actions.astype(np.int32)

    def restore(self, keys, values, decisions, actions) -> None:
        """Fill the store from saved arrays (see :mod:`mdpdsl.bilevel.io`); the first of repeated keys counts."""
        keys = np.asarray(keys, dtype=_I64)
        _u, first = unique_ints(keys, return_index=True)
        found, _i = self.store.find(keys[first])
        first = first[~found]
        self.store.add(keys[first], np.asarray(values, dtype=np.float64)[first],
                       np.asarray(decisions, dtype=_I64)[first], np.asarray(actions, dtype=_I64)[first])

    # ---------------------------------------------------------------- the evaluation
    def _evaluate(self, starts) -> None:
        """Evaluate this round at the non-terminal ``starts`` and every state it reaches from them."""
        found, _i = self.store.find(starts)
        frontier = unique_ints(starts[~found])
        visited = np.zeros(0, dtype=_I64)
        gens = []
        while frontier.size:
            visited = unique_ints(np.concatenate((visited, frontier)))  # np.union1d, without numpy.ma
            gen = self._generation(frontier)
            gens.append(gen)
            _keys, dec, _act, okey, oprob, _rew = gen
            nxt = okey[(oprob > 0.0) & (okey >= 0) & (dec >= 0)[:, None]]
            nxt = unique_ints(nxt)
            found, _i = self.store.find(nxt)
            frontier = np.setdiff1d(nxt[~found], visited, assume_unique=True)
        if gens:
            self._backward(gens)

    def _generation(self, frontier) -> tuple:
        """Decide at ``frontier``: ``(keys, decisions, actions, successors, probabilities, rewards)`` of the
        chosen steps (the successors -1 where the flat model ends, probabilities 0 where an outcome does not count)."""
        Dm, Op, St = self.hl.data
        NC, gamma = int(Dm.NC), Dm.gamma
        avail, okey, oprob, rew = all_steps(Dm, Op, St, frontier)
        use = avail[:, :, None] & (oprob > 0.0) & (okey >= 0)
        succ = unique_ints(okey[use])
        W = self.inner.values(succ) if succ.size else np.zeros(0)
        bdec, bact = self.inner.decide(frontier)
        acc = np.zeros(avail.shape)
        for i in range(okey.shape[2]):  # the outcomes in order, as the base sums them
            u = use[:, :, i]
            at = np.searchsorted(succ, np.where(u, okey[:, :, i], 0))
            w = W[np.minimum(at, max(succ.size - 1, 0))] if succ.size else np.zeros(at.shape)
            acc = acc + np.where(u, oprob[:, :, i] * w, 0.0)
        Q = np.where(avail, rew + gamma * acc, -np.inf)
        rows = np.arange(frontier.size)
        has = bdec >= 0
        qb = Q[rows, np.maximum(bact, 0)]
        tol = TIE_TOLERANCE * np.maximum(1.0, np.abs(qb))
        above = np.where(Q > (qb + tol)[:, None], Q, -np.inf)
        better = np.argmax(above, axis=1)  # the first strictly largest
        switch = has & (above[rows, better] > -np.inf)
        act = np.where(switch, better, np.maximum(bact, 0))
        dec = np.where(switch, NC + better, bdec).astype(_I64)
        ok = use[rows, act] & has[:, None]
        return frontier, dec, np.where(has, act, -1), np.where(ok, okey[rows, act], -1), \
            np.where(ok, oprob[rows, act], 0.0), np.where(has, rew[rows, act], 0.0)

    def _backward(self, gens) -> None:
        """The values of the states of ``gens`` (from :meth:`_generation`), the latest clock first."""
        Dm, _Op, _St = self.hl.data
        nZ, zlayer, gamma = int(Dm.nZ), int(Dm.zlayer), Dm.gamma
        keys, dec, act, okey, oprob, rew = (np.concatenate([g[f] for g in gens]) for f in range(6))
        self.store.add(keys, np.full(keys.size, np.nan), dec, act)
        clock = (keys % nZ) // zlayer
        for ck in unique_ints(clock)[::-1]:
            layer = np.flatnonzero(clock == ck)
            acc = np.zeros(layer.size)
            for i in range(okey.shape[1]):
                p = oprob[layer, i]
                u = p > 0.0
                _found, at = self.store.find(np.where(u, okey[layer, i], 0))
                acc = acc + np.where(u, p * self.store.values[at], 0.0)
            v = np.where(dec[layer] >= 0, rew[layer] + gamma * acc, 0.0)
            _found, at = self.store.find(keys[layer])
            self.store.values[at] = v
