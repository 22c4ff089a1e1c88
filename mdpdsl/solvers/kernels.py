"""numba kernels over raw CSR arrays (imported lazily: numba costs start-up time).

All kernels use the model layout of :class:`mdpdsl.model.CompiledModel`:
CSR ``(indptr, indices, data)`` with row ``s*A + a``, rewards ``R (S, A)``,
availability ``mask (S, A)``.  Q-values are computed as
``R[s, a] + gamma * sum_j data[j] * V[indices[j]]`` (summing in column order),
and the greedy action is the *first* action with the strictly largest Q —
the reference implementation's tie-breaking.  Compiled with ``cache=True`` so
a process pays the JIT cost once per machine, not once per run.
"""

from __future__ import annotations

import os

# Idle OpenMP threads should sleep, not spin: several solves may run at once
# (bi-level low levels in a thread pool) and other programs share the cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

__all__ = [
    "bellman_sweep",
    "gauss_seidel_sweep",
    "greedy",
    "policy_rows_eval",
    "td_learn",
]


@njit(cache=True, nogil=True)
def _backup(s, A, indptr, indices, data, R, mask, gamma, V):
    best = -np.inf
    arg = -1
    for a in range(A):
        if not mask[s, a]:
            continue
        row = s * A + a
        acc = 0.0
        for j in range(indptr[row], indptr[row + 1]):
            acc += data[j] * V[indices[j]]
        q = R[s, a] + gamma * acc
        if q > best:
            best = q
            arg = a
    if arg < 0:
        best = 0.0
    return best, arg


@njit(cache=True, parallel=True, nogil=True)
def bellman_sweep(indptr, indices, data, R, mask, gamma, V_in, V_out, pol, lo, hi):
    """One synchronous (Jacobi) Bellman backup of states ``lo..hi-1``; returns max |ΔV|.

    ``V_in`` and ``V_out`` may be the same array when no state in the range
    reads another state of the range (e.g. one clock layer).
    """
    A = R.shape[1]
    n = hi - lo
    nchunks = min(max(n // 4096, 1), 256)
    res = np.zeros(nchunks)
    for c in prange(nchunks):
        start = lo + (n * c) // nchunks
        stop = lo + (n * (c + 1)) // nchunks
        local = 0.0
        for s in range(start, stop):
            v, a = _backup(s, A, indptr, indices, data, R, mask, gamma, V_in)
            d = abs(v - V_in[s])
            if d > local:
                local = d
            V_out[s] = v
            pol[s] = a
        res[c] = local
    return res.max() if nchunks > 0 else 0.0


@njit(cache=True, nogil=True)
def gauss_seidel_sweep(indptr, indices, data, R, mask, gamma, V, pol):
    """One in-place Gauss-Seidel sweep in state-index order; returns max |ΔV|."""
    A = R.shape[1]
    S = R.shape[0]
    res = 0.0
    for s in range(S):
        v, a = _backup(s, A, indptr, indices, data, R, mask, gamma, V)
        d = abs(v - V[s])
        if d > res:
            res = d
        V[s] = v
        pol[s] = a
    return res


@njit(cache=True, parallel=True, nogil=True)
def greedy(indptr, indices, data, R, mask, gamma, V, pol, Vq):
    """Greedy actions (and their Q) with respect to fixed values ``V``."""
    A = R.shape[1]
    S = R.shape[0]
    for s in prange(S):
        v, a = _backup(s, A, indptr, indices, data, R, mask, gamma, V)
        pol[s] = a
        Vq[s] = v


@njit(cache=True, nogil=True)
def policy_rows_eval(indptr, indices, data, R, pol, gamma, V, lo, hi):
    """Values of a fixed policy on states ``lo..hi-1`` whose successors are already valued."""
    A = R.shape[1]
    for s in range(lo, hi):
        a = pol[s]
        if a < 0:
            V[s] = 0.0
            continue
        row = s * A + a
        acc = 0.0
        for j in range(indptr[row], indptr[row + 1]):
            acc += data[j] * V[indices[j]]
        V[s] = R[s, a] + gamma * acc


# ---------------------------------------------------------------- model-free learning


@njit(cache=True, nogil=True)
def _sample_row(indptr, indices, data, row, u):
    start = indptr[row]
    stop = indptr[row + 1]
    acc = 0.0
    for j in range(start, stop):
        acc += data[j]
        if u < acc:
            return indices[j]
    return indices[stop - 1]


@njit(cache=True, nogil=True)
def _greedy_q(Q, mask, s):
    best = -np.inf
    arg = -1
    for a in range(Q.shape[1]):
        if mask[s, a] and Q[s, a] > best:
            best = Q[s, a]
            arg = a
    return arg


@njit(cache=True, nogil=True)
def _eps_greedy(Q, mask, s, eps):
    if np.random.random() < eps:
        n = 0
        for a in range(Q.shape[1]):
            if mask[s, a]:
                n += 1
        if n == 0:
            return -1
        k = np.random.randint(n)
        for a in range(Q.shape[1]):
            if mask[s, a]:
                if k == 0:
                    return a
                k -= 1
    return _greedy_q(Q, mask, s)


@njit(cache=True, nogil=True)
def _sample_init(init_index, init_cum):
    u = np.random.random() * init_cum[-1]
    for i in range(init_cum.size):
        if u < init_cum[i]:
            return init_index[i]
    return init_index[-1]


@njit(cache=True, nogil=True)
def td_learn(indptr, indices, data, R, mask, terminal, gamma, init_index, init_cum, Q,
             n_episodes, max_len, alpha, eps, sarsa, eval_every, n_eval, eval_len, seed, curve):
    """Tabular Q-learning (``sarsa=False``) or SARSA with constant ε-greedy exploration.

    Mirrors TabularTDLearning.jl: episodes start from the initial distribution
    and stop at a terminal state or after ``max_len`` steps; every
    ``eval_every`` episodes ``n_eval`` greedy rollouts of ``eval_len`` steps are
    run (their mean discounted return is stored in ``curve``).  Returns the
    number of learning steps taken.
    """
    np.random.seed(seed)
    A = R.shape[1]
    steps = 0
    n_curve = 0
    for ep in range(n_episodes):
        s = _sample_init(init_index, init_cum)
        a = -1
        if sarsa:
            a = _eps_greedy(Q, mask, s, eps)
        t = 0
        while not terminal[s] and t < max_len:
            if not sarsa:
                a = _eps_greedy(Q, mask, s, eps)
            if a < 0:
                break
            sp = _sample_row(indptr, indices, data, s * A + a, np.random.random())
            r = R[s, a]
            steps += 1
            if sarsa:
                ap = _eps_greedy(Q, mask, sp, eps) if not terminal[sp] else -1
                nxt = Q[sp, ap] if ap >= 0 else 0.0
                Q[s, a] += alpha * (r + gamma * nxt - Q[s, a])
                s = sp
                a = ap
            else:
                best = -np.inf
                for b in range(A):
                    if mask[sp, b] and Q[sp, b] > best:
                        best = Q[sp, b]
                if best == -np.inf:
                    best = 0.0
                Q[s, a] += alpha * (r + gamma * best - Q[s, a])
                s = sp
            t += 1
        if eval_every > 0 and (ep + 1) % eval_every == 0 and n_curve < curve.size:
            total = 0.0
            for _ in range(n_eval):
                x = _sample_init(init_index, init_cum)
                disc = 1.0
                ret = 0.0
                k = 0
                while not terminal[x] and k < eval_len:
                    b = _greedy_q(Q, mask, x)
                    if b < 0:
                        break
                    ret += disc * R[x, b]
                    disc *= gamma
                    x = _sample_row(indptr, indices, data, x * A + b, np.random.random())
                    k += 1
                total += ret
            curve[n_curve] = total / max(n_eval, 1)
            n_curve += 1
    return steps


#: Blocks with fewer (state, action) pairs than this are backed up on one thread:
#: starting a parallel region costs more than it saves, and it oversubscribes
#: the cores when several solves run at once.
PARALLEL_MIN = 1 << 17


def backup_block(indptr, indices, data, R, mask, gamma, V, V_out, pol_out):
    """Bellman backup of a block of states whose successors all lie outside it.

    ``R``, ``mask``, ``V_out`` and ``pol_out`` are the block's own rows;
    ``indptr`` holds the block's ``n*A + 1`` row pointers (absolute offsets into
    ``indices``/``data`` are fine); ``V`` is read at the successors' indices.
    Runs in parallel for large blocks, on one thread for small ones.
    """
    kernel = _backup_block_parallel if R.size >= PARALLEL_MIN else _backup_block_serial
    kernel(indptr, indices, data, R, mask, gamma, V, V_out, pol_out)


@njit(cache=True, nogil=True)
def _backup_block_serial(indptr, indices, data, R, mask, gamma, V, V_out, pol_out):
    n, A = R.shape
    for i in range(n):
        V_out[i], pol_out[i] = _backup(i, A, indptr, indices, data, R, mask, gamma, V)


@njit(cache=True, parallel=True, nogil=True)
def _backup_block_parallel(indptr, indices, data, R, mask, gamma, V, V_out, pol_out):
    n, A = R.shape
    for i in prange(n):
        V_out[i], pol_out[i] = _backup(i, A, indptr, indices, data, R, mask, gamma, V)


@njit(cache=True, parallel=True, nogil=True)
def backup_dense_layered(cols, probs, entries, R, mask, gamma, buf, base, L, unit, V_out, pol_out, bad):
    """Backup over fixed-width rows ``cols (n, A, O)`` reading successors from a layer buffer.

    With ``unit`` every entry has probability 1 (``probs`` is ignored).  A
    successor in a layer missing from the buffer sets ``bad[i]``.
    """
    n, A = R.shape
    O = cols.shape[2]
    for i in prange(n):
        best = -np.inf
        arg = -1
        for a in range(A):
            if not mask[i, a]:
                continue
            acc = 0.0
            for o in range(O):
                if not entries[i, a, o]:
                    continue
                g = cols[i, a, o]
                u = g // L
                if base[u] < 0:
                    bad[i] = True
                    continue
                v = buf[base[u] + g - u * L]
                acc += v if unit else probs[i, a, o] * v
            q = R[i, a] + gamma * acc
            if q > best:
                best = q
                arg = a
        if arg < 0:
            best = 0.0
        V_out[i] = best
        pol_out[i] = arg
