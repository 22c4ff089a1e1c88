"""Small independent MDP solvers for the tests (plain numpy, no mdpdsl code).

They take per-action dense transition matrices ``P[a]`` (S x S), rewards
``R`` (S x A) and the availability ``mask`` (S x A); states with no available
action are worth 0 (terminal).
"""

from __future__ import annotations

import itertools

import numpy as np


def dense_model(model):
    """``(P, R, mask)`` of a compiled model as dense arrays (``P`` is ``(A, S, S)``)."""
    P = np.stack([model.transition(a).toarray() for a in range(model.n_actions)])
    return P, np.asarray(model.R, dtype=float), np.asarray(model.mask, dtype=bool)


def q_values(P, R, mask, gamma, V):
    Q = R + gamma * np.einsum("ast,t->sa", P, V)
    return np.where(mask, Q, -np.inf)


def value_iteration(P, R, mask, gamma, tol=1e-13, max_iter=1_000_000):
    """Synchronous value iteration until the largest change is below ``tol``."""
    S = R.shape[0]
    live = mask.any(axis=1)
    V = np.zeros(S)
    for _ in range(max_iter):
        Q = q_values(P, R, mask, gamma, V)
        new = np.where(live, Q.max(axis=1, initial=-np.inf, where=mask), 0.0)
        if np.max(np.abs(new - V)) < tol:
            return new
        V = new
    raise AssertionError("value iteration did not converge")


def evaluate_policy(P, R, policy, gamma, live):
    """Exact value of a deterministic policy: solve (I - gamma P_pi) v = r_pi on the live states."""
    S = R.shape[0]
    idx = np.arange(S)
    Ppi = np.where(live[:, None], P[policy, idx, :], 0.0)
    rpi = np.where(live, R[idx, policy], 0.0)
    return np.linalg.solve(np.eye(S) - gamma * Ppi, rpi)


def best_over_policies(P, R, mask, gamma):
    """Optimal values by exhaustive policy evaluation (tiny models only)."""
    live = mask.any(axis=1)
    choices = [np.flatnonzero(mask[s]) if live[s] else np.array([0]) for s in range(R.shape[0])]
    best = None
    for pol in itertools.product(*choices):
        v = evaluate_policy(P, R, np.asarray(pol), gamma, live)
        best = v if best is None else np.maximum(best, v)
    return best
