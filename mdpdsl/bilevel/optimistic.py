"""The ``optimistic`` fidelity: shortest time to the goal in the low-level graph.

Penalties are ignored: from each low-level state the option is assumed to
reach ``goal[k]`` along a shortest path of the transition graph (any action,
any outcome with positive probability), arriving deterministically after
``tau`` steps, discounted by ``gamma^tau``; its reward is the target's own
``tgts`` reward collected along that path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lowlevel import LowLevel

__all__ = ["OptimisticOption", "optimistic_option"]


@dataclass
class OptimisticOption:
    reachable: np.ndarray
    end_state: np.ndarray
    end_weight: np.ndarray
    reward: np.ndarray
    duration: np.ndarray
    end = None


def optimistic_option(low: LowLevel) -> OptimisticOption:
    m = low.model
    S, A, gamma = m.n_states, m.n_actions, m.discount
    P = m.P
    tgts = np.zeros((S, A))
    for name in m.reward_parts.by_tag("tgts"):
        tgts += m.reward_parts[name]
    INF = np.iinfo(np.int64).max // 4
    tau = np.where(low.goal, 0, INF).astype(np.int64)
    end = np.where(low.goal, np.arange(S), -1)
    reward = np.zeros(S)
    layers = m.layers
    counts = np.diff(P.indptr)
    row_state = np.repeat(np.arange(S * A) // A, counts)
    row_action = np.repeat(np.arange(S * A) % A, counts)
    for i in range(layers.size - 2, -1, -1):
        lo, hi = int(layers[i]), int(layers[i + 1])
        if hi <= lo:
            continue
        a0, a1 = P.indptr[lo * A], P.indptr[hi * A]
        if a1 <= a0:
            continue
        s = row_state[a0:a1]
        a = row_action[a0:a1]
        nxt = P.indices[a0:a1].astype(np.int64)
        cand = np.where(tau[nxt] < INF, tau[nxt] + 1, INF)
        ok = ~low.goal[s] & ~m.terminal[s]
        cand = np.where(ok, cand, INF)
        # First (state, action, successor) achieving the minimum, in row order.
        order = np.lexsort((np.arange(s.size), cand, s))
        first = np.ones(order.size, dtype=bool)
        first[1:] = s[order][1:] != s[order][:-1]
        pick = order[first]
        ps = s[pick]
        better = cand[pick] < tau[ps]
        ps, pick = ps[better], pick[better]
        tau[ps] = cand[pick]
        nx = nxt[pick]
        end[ps] = end[nx]
        reward[ps] = tgts[ps, a[pick]] + gamma * reward[nx]
    reachable = tau < INF
    weight = np.where(reachable, gamma ** np.minimum(tau, 10_000).astype(np.float64), 0.0)
    return OptimisticOption(reachable & ~low.goal, np.where(reachable, end, -1), weight, np.where(reachable, reward, 0.0),
                            np.where(reachable, tau, 0).astype(np.float64))
