"""numba kernels of the exact bi-level split (imported lazily: numba costs start-up time).

States are pairs ``(z, c)``: ``z`` the telemetry index (clock outermost) and
``c`` the *context*, a mixed-radix number over the targets' own tracking
(target ``j``'s digit ``y_j`` has stride ``cstride[j]``).  A state's key is
``c * nZ + z``.

Everything rests on :class:`FlatStep`, the flat model's one-step dynamics
per telemetry state and target digit (built by :mod:`mdpdsl.bilevel.exact`):
the low levels are solved on it (:func:`low_solve`), the options' models are
computed from it (:func:`option_model`), and the controller's flat steps are
read from it.

The high level's values live in a *table* ``(tkeys, tslot, skey, V, best, n)``:

- dense (when every key fits in memory): ``V`` and ``best`` are indexed by
  the key itself; ``V`` is NaN at a state not discovered yet (so a lookup
  reads one array); ``tkeys``/``tslot`` are unused;
- hashed: ``(tkeys, tslot)`` is a hash from key to slot (see ``_hfind``:
  ``tkeys`` is ``skey``, the keys by slot, and ``tslot`` an open-addressing
  index of slots), ``V``/``best`` are per slot and grow by doubling.

``skey[:n]`` lists the discovered keys in discovery order in both cases.
Every function that may insert returns the (possibly reallocated) arrays.
The controller's exact values are memoised in a second table of the same
kind, ``(mkeys, mslot, mval, mdec, mn)`` (dense: ``mval`` by key, NaN = unknown;
hashed: ``mkeys`` the keys by slot, ``mslot`` their index).

Option ``o`` (of target ``otarget[o]``, or -1 for finish) at ``(z, c)`` runs
from its low-level state ``z * Y + y(c)`` (global id ``g`` after the offset
``loff[o]``; ``y`` the target's digit, ``Y`` their number); it is offered
unless ``stop[g]``, and only in contexts where target ``oreq_t[o]`` (if any)
has digit ``oreq_y[o]``.  Its value is ``Ropt[r] + sum_e Ew[e] * V(end_e)`` (``r`` the row of ``g``,
:func:`~.layout.option_row`):
the option model's end distribution (local low-level states), weighted by
``P * gamma^tau``, ends lifted with ``c`` changed only in the target's digit.
A primitive step (offered where ``prim[z]``) is one flat action with the
flat model's own outcomes.  ``best`` is an option index ``0..NO-1`` or
``NO + a`` for flat action ``a``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

from ..lower.jit import prepare_numba  # noqa: E402

prepare_numba()  # numba's registries without its BLAS probe's import of scipy.linalg (start-up time)

from numba import njit, types  # noqa: E402
from numba.core.options import TargetOptions  # noqa: E402
from numba.typed import Dict  # noqa: E402

__all__ = ["FlatStep", "Dims", "Opts", "Steps", "new_table", "new_memo", "new_lazy", "hl_ensure", "hl_lookup", "ctrl_values", "ctrl_steps",
           "state_q", "step", "low_solve", "low_reach", "option_stops", "option_model", "UNKNOWN"]

from .layout import HASH_MULTIPLIER as _MULT  # noqa: E402
from .layout import TIE_TOLERANCE as _TIE  # noqa: E402
from .layout import UNKNOWN, Dims, FlatStep, Opts, Steps, grow, new_lazy, new_memo, new_table, option_row  # noqa: E402,F401

#: How a leaf helper is compiled (see _LEAF): without reference counting where this numba has its (private)
#: ``_nrt`` switch; a numba without it compiles the same code with reference counting (slower, same values).
_LEAF_OPTIONS = {"_nrt": False} if hasattr(TargetOptions, "_nrt") else {}

# ---------------------------------------------------------------- hashing

@njit(cache=True, nogil=True, inline="always")
def _slot_of(h, mask):
    x = h * _MULT
    return (x ^ (x >> 29)) & mask


# A hash from key to slot is ``(keys, index)``: ``keys[slot]`` the key of each slot (the slots are numbered in
# insertion order, so for the high level's table ``keys`` is ``skey`` itself) and ``index`` an open-addressing
# array of ``slot + 1`` (int32, 0: empty, at most half full): 4 bytes per position where a (key, slot) pair
# took 16, and a hit reads two arrays either way.

@njit(cache=True, nogil=True, inline="always")
def _hfind(keys, index, key):
    mask = index.size - 1
    i = _slot_of(key, mask)
    while True:
        s = index[i]
        if s == 0:
            return -1
        if keys[s - 1] == key:
            return s - 1
        i = (i + 1) & mask


@njit(cache=True, nogil=True, inline="always")
def _hput(keys, index, key, slot):
    """Record ``key`` at ``slot`` (``keys`` has room for it)."""
    keys[slot] = key
    mask = index.size - 1
    i = _slot_of(key, mask)
    while index[i] != 0:
        i = (i + 1) & mask
    index[i] = slot + 1


@njit(cache=True, nogil=True)
def _rehash(keys, index, n, need):
    """An index with room for ``need`` keys, of which the first ``n`` slots of ``keys`` are in use (the old
    index if it has room)."""
    if 2 * need <= index.size:
        return index
    cap = index.size
    while cap < 2 * need:
        cap *= 2
    out = np.zeros(cap, dtype=np.int32)
    mask = cap - 1
    for s in range(n):
        i = _slot_of(keys[s], mask)
        while out[i] != 0:
            i = (i + 1) & mask
        out[i] = s + 1
    return out


_grow = njit(cache=True, nogil=True)(grow)
_row = njit(cache=True, nogil=True)(option_row)


# ---------------------------------------------------------------- the tables, dense or hashed
# ``dense`` is a run-time flag: one compiled variant serves both layouts (a literal flag would make numba
# type-infer every entry point anew in each process, ~0.3 s apiece), and the branch predicts perfectly.

@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _tfind(dense, tkeys, tslot, V, key):
    """Index of ``key`` into ``V``/``best`` (-1 if unknown)."""
    if dense:
        return key if not np.isnan(V[key]) else -1
    else:
        return _hfind(tkeys, tslot, key)


@njit(cache=True, nogil=True)
def _tins(dense, tkeys, tslot, skey, V, key, n):
    """Record a newly discovered key as the ``n``-th (room reserved); returns its index into ``V``/``best``."""
    skey[n] = key
    if dense:
        V[key] = 0.0  # discovered; its value comes in clock order, before anything reads it
        return key
    else:
        _hput(tkeys, tslot, key, n)
        return n


@njit(cache=True, nogil=True)
def _tres(dense, tkeys, tslot, skey, V, best, n, extra):
    """Room for ``extra`` more states."""
    need = n + extra
    if dense:
        return tkeys, tslot, _grow(skey, n, need), V, best
    else:
        skey = _grow(skey, n, need)  # the hash's keys by slot (``tkeys`` is ``skey``)
        return skey, _rehash(skey, tslot, n, need), skey, _grow(V, n, need), _grow(best, n, need)


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _mfind(dense, mkeys, mslot, mval, key):
    """Index of ``key`` into the memo's ``mval`` (-1 if unknown; a dense memo holds NaN there)."""
    if dense:
        return key if not np.isnan(mval[key]) else -1
    else:
        return _hfind(mkeys, mslot, key)


@njit(cache=True, nogil=True)
def _mins(dense, mkeys, mslot, mval, mdec, key, mn):
    """Record ``key`` as the ``mn``-th memo entry, not evaluated yet; returns the (grown) memo arrays."""
    if dense:
        mval[key] = np.inf
        return mkeys, mslot, mval, mdec
    else:
        mkeys = _grow(mkeys, mn, mn + 1)
        mslot = _rehash(mkeys, mslot, mn, mn + 1)
        mval = _grow(mval, mn, mn + 1)
        mdec = _grow(mdec, mn, mn + 1)
        _hput(mkeys, mslot, key, mn)
        mval[mn] = np.nan
        mdec[mn] = -1
        return mkeys, mslot, mval, mdec


# ---------------------------------------------------------------- the flat step, per target
# Helpers take the few arrays they need, never the data tuples: numba copies a large aggregate argument on
# every call, which costs far more than the helper's work.  The per-state functions unpack the tuples once.
#
# _LEAF: helpers called once per state or per step that allocate nothing are compiled without reference
# counting (``_nrt=False``).  Numba increments the count of every array a function receives -- of every member
# of a tuple -- on entry and decrements it on exit, two atomic operations per array and call: with the data
# tuples' ~30 arrays that was 73% of the controller's time (``perf`` on tests/missions/courier7.mdp).  Such a
# helper must not create, keep or return an array (a view it passes on is fine: the caller holds the base).

@njit(cache=True, nogil=True, inline="always")
def _digit(cstride, ysize, c, j):
    return (c // cstride[j]) % ysize[j]


@njit(cache=True, nogil=True, inline="always")
def _digits(cstride, ysize, K, c, dig):
    for j in range(K):
        dig[j] = (c // cstride[j]) % ysize[j]


@njit(cache=True, nogil=True, inline="always")
def _treward(rrow, rrv, z, a, j, v):
    """Target ``j``'s reward for flat action ``a`` at telemetry ``z`` with its digit ``v``."""
    r = rrow[z, a]
    return rrv[r, j, v] if r >= 0 else 0.0


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _step_next(touch, owner, pg, cstride, K, z, a, i, c, dig):
    """Context after outcome ``i`` of flat action ``a`` at telemetry ``z`` (``dig``: the digits of ``c``)."""
    if not touch[z, a]:
        return c
    j = owner[a]
    if j >= 0:  # a target's own action changes only that target's digit
        return c + cstride[j] * (pg[z, a, i, j, dig[j]] - dig[j])
    out = 0
    for j in range(K):
        out += cstride[j] * pg[z, a, i, j, dig[j]]
    return out


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _step_reward(r0, rrow, rrv, K, z, a, dig):
    r = r0[z, a]
    row = rrow[z, a]
    if row >= 0:
        for j in range(K):
            r += rrv[row, j, dig[j]]
    return r


@njit(cache=True, nogil=True, inline="always")
def _action_v(owner, a, dig):
    """The representative digit an action's availability and outcomes are read at (its owner's digit)."""
    j = owner[a]
    return dig[j] if j >= 0 else 0


# ---------------------------------------------------------------- lazily built option models
# The controller's own options (``NO..NC-1``) are consulted only at the states the controller visits, so
# their end distributions are built there, by running the option forward, and memoised per low-level
# state: ``Lz = (gkeys, gindex, ptr, z, y, w, R, n)`` — a hash from the option's global low-level id to a
# row, the rows' ends (telemetry, own digit, weight ``P * gamma^tau``) and option rewards.

@njit(cache=True, nogil=True)
def _lz_build(Dm, Op, St, Lz, o, g, z0, y0):
    """Build (memoised) the rows of option ``o`` from its low-level state ``g`` and from every state it runs
    through on the way (telemetry ``z0``, own digit ``y0`` at ``g``); returns the grown store and g's row.

    A state's row merges its successors' rows (weights times ``gamma * p``), so each state of an option is
    built once however many rows reach it; successors have a larger clock, so a depth-first pass ends.
    """
    tk, ts, ptr, ez, ey, ew, er, nrow = Lz
    t = Op.otarget[o]
    Y = St.ysize[t] if t >= 0 else 1
    base = Op.loff[o]
    gamma = Dm.gamma
    stack = [g]
    acc = Dict.empty(key_type=types.int64, value_type=types.float64)
    while len(stack):
        gg = stack[-1]
        if _hfind(tk, ts, gg) >= 0:
            stack.pop()
            continue
        l = gg - base
        z = l // Y
        y = l % Y
        a = Op.pol[gg]
        missing = False
        for i in range(Dm.n_out):
            if St.pp[z, a, i, y] <= 0.0:
                continue
            z2 = St.pz[z, a, i, y]
            if St.term_z[z2]:
                continue
            g2 = base + z2 * Y + (St.pg[z, a, i, t, y] if t >= 0 else 0)
            if not Op.stop[g2] and _hfind(tk, ts, g2) < 0:
                stack.append(g2)
                missing = True
        if missing:
            continue
        stack.pop()
        acc.clear()
        R = St.r0[z, a] + (_treward(St.rrow, St.rrv, z, a, t, y) if t >= 0 else 0.0)
        for i in range(Dm.n_out):
            p = St.pp[z, a, i, y]
            if p <= 0.0:
                continue
            z2 = St.pz[z, a, i, y]
            if St.term_z[z2]:
                continue
            l2 = z2 * Y + (St.pg[z, a, i, t, y] if t >= 0 else 0)
            if Op.stop[base + l2]:
                acc[l2] = acc.get(l2, 0.0) + gamma * p
            else:
                row = _hfind(tk, ts, base + l2)
                R += gamma * p * er[row]
                for e in range(ptr[row], ptr[row + 1]):
                    h = ez[e] * Y + ey[e]
                    acc[h] = acc.get(h, 0.0) + gamma * p * ew[e]
        ne = ptr[nrow]
        m = len(acc)
        if nrow + 2 > ptr.size:
            ptr = _grow(ptr, nrow + 1, 2 * ptr.size)
        ez = _grow(ez, ne, ne + m)
        ey = _grow(ey, ne, ne + m)
        ew = _grow(ew, ne, ne + m)
        er = _grow(er, nrow, nrow + 1)
        for h, w in acc.items():
            ez[ne] = h // Y
            ey[ne] = h % Y
            ew[ne] = w
            ne += 1
        er[nrow] = R
        ptr[nrow + 1] = ne
        tk = _grow(tk, nrow, nrow + 1)
        ts = _rehash(tk, ts, nrow, nrow + 1)
        _hput(tk, ts, gg, nrow)
        nrow += 1
    return (tk, ts, ptr, ez, ey, ew, er, nrow), _hfind(tk, ts, g)


# ---------------------------------------------------------------- options

@njit(cache=True, nogil=True, inline="always")
def _gid(otarget, loff, cstride, ysize, dig, o, z):
    """Global id of option ``o``'s low-level state at telemetry ``z`` (``dig``: the context's digits), its
    target's digit and that digit's stride."""
    t = otarget[o]
    if t < 0:
        return loff[o] + z, 0, 0
    y = dig[t]
    return loff[o] + z * ysize[t] + y, y, cstride[t]


@njit(cache=True, nogil=True, inline="always")
def _offered(stop, oreq_t, oreq_y, dig, o, g):
    """Option ``o`` may start at global low-level state ``g`` (``dig``: the context's digits).

    ``oreq_t[o] >= 0``: the option is meant for contexts where that other
    target's digit is ``oreq_y[o]`` (its exit value counts on it).
    """
    if stop[g]:
        return False
    j = oreq_t[o]
    return j < 0 or dig[j] == oreq_y[o]


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _push_successors(Dm, Op, St, dense, key, tkeys, tslot, skey, V, stack, top, n, dig, o_lo, o_hi, prims):
    """Discover the unknown non-terminal ends of options ``o_lo..o_hi-1`` from state ``key`` (and, with
    ``prims``, the successors of its primitive steps); returns (top, n)."""
    nZ, K = Dm.nZ, Dm.K
    otarget, oreq_t, oreq_y, loff, stop, Orank, Eptr, Ez, Ey = (Op.otarget, Op.oreq_t, Op.oreq_y, Op.loff, Op.stop,
                                                                Op.Orank, Op.Eptr, Op.Ez, Op.Ey)
    cstride, ysize = St.cstride, St.ysize
    z = key % nZ
    c = key // nZ
    _digits(cstride, ysize, K, c, dig)
    for o in range(o_lo, o_hi):
        g, y, st = _gid(otarget, loff, cstride, ysize, dig, o, z)
        if not _offered(stop, oreq_t, oreq_y, dig, o, g):
            continue
        base = c - y * st
        r = _row(Orank, stop, Op.rshift, g)
        for e in range(Eptr[r], Eptr[r + 1]):
            k2 = (base + Ey[e] * st) * nZ + Ez[e]
            if _tfind(dense, tkeys, tslot, V, k2) < 0:
                _tins(dense, tkeys, tslot, skey, V, k2, n)
                n += 1
                stack[top] = k2
                top += 1
    if prims and St.prim[z]:
        term_z, owner, avail, pp, pz, pg, touch, pact = (St.term_z, St.owner, St.avail, St.pp, St.pz, St.pg, St.touch,
                                                         St.pact)
        for a in range(Dm.n_actions):
            v = _action_v(owner, a, dig)
            if not (pact[z, a] and avail[z, a, v]):
                continue
            for i in range(Dm.n_out):
                if pp[z, a, i, v] <= 0.0:
                    continue
                z2 = pz[z, a, i, v]
                if term_z[z2]:
                    continue
                k2 = _step_next(touch, owner, pg, cstride, K, z, a, i, c, dig) * nZ + z2
                if _tfind(dense, tkeys, tslot, V, k2) < 0:
                    _tins(dense, tkeys, tslot, skey, V, k2, n)
                    n += 1
                    stack[top] = k2
                    top += 1
    return top, n


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _options_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, o_hi, out, Lz):
    """Q of options ``0..o_hi-1`` at ``(z, c)`` into ``out`` (NaN: not offered); every end must be known,
    and for the controller's options (``>= NO``) the lazily built row (:func:`ctrl_ensure`).

    ``dig``: scratch for the context's digits.
    """
    nZ, NO = Dm.nZ, Dm.NO
    otarget, oreq_t, oreq_y, loff, stop, Orank, Eptr, Ez, Ey, Ew, Ropt = (Op.otarget, Op.oreq_t, Op.oreq_y, Op.loff,
                                                                           Op.stop, Op.Orank, Op.Eptr, Op.Ez, Op.Ey,
                                                                           Op.Ew, Op.Ropt)
    cstride, ysize = St.cstride, St.ysize
    lz_tk, lz_ts, lz_ptr, lz_z, lz_y, lz_w, lz_R, _lz_n = Lz
    _digits(cstride, ysize, Dm.K, c, dig)
    for o in range(o_hi):
        g, y, st = _gid(otarget, loff, cstride, ysize, dig, o, z)
        if not _offered(stop, oreq_t, oreq_y, dig, o, g):
            out[o] = np.nan
            continue
        base = c - y * st
        acc = 0.0
        if o < NO:
            r = _row(Orank, stop, Op.rshift, g)
            for e in range(Eptr[r], Eptr[r + 1]):
                acc += Ew[e] * V[_tfind(dense, tkeys, tslot, V, (base + Ey[e] * st) * nZ + Ez[e])]
            out[o] = Ropt[r] + acc
        else:
            row = _hfind(lz_tk, lz_ts, g)
            for e in range(lz_ptr[row], lz_ptr[row + 1]):
                acc += lz_w[e] * V[_tfind(dense, tkeys, tslot, V, (base + lz_y[e] * st) * nZ + lz_z[e])]
            out[o] = lz_R[row] + acc


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _prims_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, out):
    """Q of every primitive step at ``(z, c)`` into ``out`` (NaN: not available)."""
    nZ, K = Dm.nZ, Dm.K
    term_z, owner, avail, pp, pz, pg, touch, r0, rrow, rrv, pact = (St.term_z, St.owner, St.avail, St.pp, St.pz, St.pg,
                                                                    St.touch, St.r0, St.rrow, St.rrv, St.pact)
    cstride, ysize = St.cstride, St.ysize
    gamma = Dm.gamma
    _digits(cstride, ysize, K, c, dig)
    for a in range(Dm.n_actions):
        v = _action_v(owner, a, dig)
        if not (pact[z, a] and avail[z, a, v]):
            out[a] = np.nan
            continue
        acc = 0.0
        for i in range(Dm.n_out):
            p = pp[z, a, i, v]
            if p <= 0.0:
                continue
            z2 = pz[z, a, i, v]
            if term_z[z2]:
                continue
            acc += p * V[_tfind(dense, tkeys, tslot, V, _step_next(touch, owner, pg, cstride, K, z, a, i, c, dig)
                                * nZ + z2)]
        out[a] = _step_reward(r0, rrow, rrv, K, z, a, dig) + gamma * acc


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _decide(Dm, Op, St, dense, key, tkeys, tslot, V, best, dig, qa, o_hi, Lz):
    """(value, best) of state ``key``: the best of options ``0..o_hi-1`` and the primitive steps (first maximum).

    The high level decides with its own options (``o_hi = NO``), the controller with all (``NC``); a
    primitive step ``a`` is ``NC + a`` either way.  ``qa``: scratch of ``NC + n_actions`` values.
    """
    z = key % Dm.nZ
    c = key // Dm.nZ
    if St.term_z[z]:
        return 0.0, -1
    NC = Dm.NC
    _options_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, o_hi, qa, Lz)
    for o in range(o_hi, NC):
        qa[o] = np.nan
    n = NC
    if St.prim[z]:
        _prims_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, qa[NC:])
        n = NC + Dm.n_actions
    bv = -np.inf
    bi = -1
    for o in range(n):
        q = qa[o]
        if not np.isnan(q) and q > bv:
            bv = q
            bi = o
    if bi < 0:
        return 0.0, -1
    return bv, bi


@njit(cache=True, nogil=True, inline="always")
def _clock(nZ, zlayer, key):
    return (key % nZ) // zlayer


@njit(cache=True, nogil=True)
def hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, queries):
    """Discover and solve every state reachable from ``queries`` that the table does not hold.

    Returns the table ``(tkeys, tslot, skey, V, best, n)`` and the number of new states.
    """
    n0 = n
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    qa = np.empty(Dm.NC + Dm.n_actions)
    lz0 = (np.zeros(1, dtype=np.int64), np.zeros(2, dtype=np.int32), np.zeros(1, dtype=np.int64),
           np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), 0)  # unread
    stack = np.empty(max(16, queries.size + Dm.max_succ), dtype=np.int64)
    top = 0
    for q in queries:
        if St.term_z[q % Dm.nZ]:
            continue
        tkeys, tslot, skey, V, best = _tres(dense, tkeys, tslot, skey, V, best, n, 1)
        if _tfind(dense, tkeys, tslot, V, q) >= 0:
            continue
        _tins(dense, tkeys, tslot, skey, V, q, n)
        n += 1
        stack = _grow(stack, top, top + 1)
        stack[top] = q
        top += 1
    while top > 0:
        top -= 1
        key = stack[top]
        tkeys, tslot, skey, V, best = _tres(dense, tkeys, tslot, skey, V, best, n, Dm.max_succ)
        stack = _grow(stack, top, top + Dm.max_succ)
        top, n = _push_successors(Dm, Op, St, dense, key, tkeys, tslot, skey, V, stack, top, n, dig, 0, Dm.NO, True)
    new = n - n0
    if new:
        clocks = np.empty(new, dtype=np.int64)
        for i in range(new):
            clocks[i] = _clock(Dm.nZ, Dm.zlayer, skey[n0 + i])
        order = np.argsort(-clocks, kind="mergesort")
        for i in order:
            key = skey[n0 + i]
            v, b = _decide(Dm, Op, St, dense, key, tkeys, tslot, V, best, dig, qa, Dm.NO, lz0)
            s = _tfind(dense, tkeys, tslot, V, key)
            V[s] = v
            best[s] = b
    return tkeys, tslot, skey, V, best, n, new


@njit(cache=True, nogil=True)
def hl_lookup(dense, tkeys, tslot, V, keys):
    """Indices of ``keys`` into ``V``/``best`` (-1 where unknown)."""
    out = np.empty(keys.size, dtype=np.int64)
    for i in range(keys.size):
        out[i] = _tfind(dense, tkeys, tslot, V, keys[i])
    return out


@njit(cache=True, nogil=True)
def state_q(Dm, Op, St, dense, tkeys, tslot, V, best, key, Lz):
    """Q of every option (``0..NC-1``) and primitive action (``NC+a``) at a state the controller has
    prepared (:func:`ctrl_ensure`); NaN = not offered."""
    z = key % Dm.nZ
    c = key // Dm.nZ
    out = np.full(Dm.NC + Dm.n_actions, np.nan)
    if St.term_z[z]:
        return out
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    _options_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, Dm.NC, out, Lz)
    if St.prim[z]:
        _prims_q(Dm, Op, St, dense, z, c, tkeys, tslot, V, best, dig, out[Dm.NC:])
    return out


# ---------------------------------------------------------------- the controller on the flat model

@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _step(Dm, Op, St, key, b, out_keys, out_p, dig):
    """Flat step of decision ``b`` at ``key``: writes successors (-1 = the flat model ended); returns (count, reward, action)."""
    nZ = Dm.nZ
    z = key % nZ
    c = key // nZ
    m = 0
    K = Dm.K
    _digits(St.cstride, St.ysize, K, c, dig)
    if b < Dm.NC:
        # An option's step is event-free: only its target's digit can change, only its target is paid.
        g, y, st = _gid(Op.otarget, Op.loff, St.cstride, St.ysize, dig, b, z)
        a = Op.pol[g]
        t = Op.otarget[b]
        for i in range(Dm.n_out):
            p = St.pp[z, a, i, y]
            if p <= 0.0:
                continue
            z2 = St.pz[z, a, i, y]
            if St.term_z[z2]:
                out_keys[m] = -1
            elif t >= 0:
                out_keys[m] = (c + (St.pg[z, a, i, t, y] - y) * st) * nZ + z2
            else:
                out_keys[m] = c * nZ + z2
            out_p[m] = p
            m += 1
        r = St.r0[z, a] + (_treward(St.rrow, St.rrv, z, a, t, y) if t >= 0 else 0.0)
        return m, r, a
    a = b - Dm.NC
    v = _action_v(St.owner, a, dig)
    for i in range(Dm.n_out):
        p = St.pp[z, a, i, v]
        if p <= 0.0:
            continue
        z2 = St.pz[z, a, i, v]
        out_keys[m] = -1 if St.term_z[z2] else (
            _step_next(St.touch, St.owner, St.pg, St.cstride, K, z, a, i, c, dig) * nZ + z2)
        out_p[m] = p
        m += 1
    return m, _step_reward(St.r0, St.rrow, St.rrv, K, z, a, dig), a


@njit(cache=True, nogil=True)
def step(Dm, Op, St, key, b):
    """:func:`_step` with its own output arrays: ``(keys, probabilities, reward, flat action)``."""
    ks = np.empty(max(1, Dm.n_out), dtype=np.int64)
    ps = np.empty(max(1, Dm.n_out))
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    m, r, a = _step(Dm, Op, St, key, b, ks, ps, dig)
    return ks[:m].copy(), ps[:m].copy(), r, a


@njit(cache=True, nogil=True)
def ctrl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, keys, Lz):
    """Prepare the controller's decisions at ``keys``: solve the high level there, build the rows of the
    controller's own options (``NO..NC-1``) there, and solve the high level at their ends."""
    tkeys, tslot, skey, V, best, n, _new = hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, keys)
    if Dm.NC == Dm.NO:
        return tkeys, tslot, skey, V, best, n, Lz
    nZ = Dm.nZ
    otarget, oreq_t, oreq_y, loff, stop = Op.otarget, Op.oreq_t, Op.oreq_y, Op.loff, Op.stop
    cstride, ysize = St.cstride, St.ysize
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    fresh = np.empty(16, dtype=np.int64)
    nf = 0
    for key in keys:
        z = key % nZ
        if St.term_z[z]:
            continue
        c = key // nZ
        _digits(cstride, ysize, Dm.K, c, dig)
        for o in range(Dm.NO, Dm.NC):
            g, y, st = _gid(otarget, loff, cstride, ysize, dig, o, z)
            if not _offered(stop, oreq_t, oreq_y, dig, o, g):
                continue
            row = _hfind(Lz[0], Lz[1], g)
            if row < 0:
                Lz, row = _lz_build(Dm, Op, St, Lz, o, g, z, y)
            ptr, ez, ey = Lz[2], Lz[3], Lz[4]
            base = c - y * st
            for e in range(ptr[row], ptr[row + 1]):
                k2 = (base + ey[e] * st) * nZ + ez[e]
                if _tfind(dense, tkeys, tslot, V, k2) < 0:
                    if nf >= fresh.size:
                        fresh = _grow(fresh, nf, nf + 1)
                    fresh[nf] = k2
                    nf += 1
    if nf:
        tkeys, tslot, skey, V, best, n, _new = hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n,
                                                         fresh[:nf].copy())
    return tkeys, tslot, skey, V, best, n, Lz


@njit(cache=True, nogil=True)
def ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, starts):
    """Exact expected return and decision of the controller from each of ``starts`` (memoised in the ``m*`` memo).

    (Long: one numba loop over an explicit stack; splitting it would pass the whole memo state between kernels.)

    The controller's decision at a state: the best option by the high level's values (over all options,
    :func:`_decide`), unless another candidate has a strictly larger exact one-step value
    ``r + gamma * sum p W(s')`` (``W`` the controller's own value afterwards).  The candidates: that
    option's next action, the next actions of the ``Dm.n_alt`` next best options by the high level's
    value (skipping options whose next action is already a candidate), where primitive steps are
    offered (events) every primitive step, and with ``Dm.ties`` every other flat action whose one-step
    value by the high level's values (``r + gamma * sum p V(s')``, :func:`_greedy_q`) is at least that of the best option's
    action (to :data:`~.layout.TIE_TOLERANCE`): a low level breaks ties between moves equally good for its own leg by
    action order, and the legs after it may prefer the other move; with ``Dm.lookahead`` the first flat action whose
    one-step value by the high level's values is strictly the largest, above the best option's action's (a step of
    policy improvement on the high level's values, which the next legs' options may not see).  The best option comes
    first, so ``W`` is never below the
    value of following it (nor below the high level's).  Forward over
    the states this can visit (each solved in the high level first, batch by batch), then backward in
    clock order.
    """
    nZ, NC = Dm.nZ, Dm.NC
    visited = np.empty(max(16, starts.size), dtype=np.int64)
    nvis = 0
    for q in starts:
        if St.term_z[q % nZ] or _mfind(dense, mkeys, mslot, mval, q) >= 0:
            continue
        mkeys, mslot, mval, mdec = _mins(dense, mkeys, mslot, mval, mdec, q, mn)  # visited, not evaluated yet
        mn += 1
        visited = _grow(visited, nvis, nvis + 1)
        visited[nvis] = q
        nvis += 1
    out_keys = np.empty(max(16, Dm.n_out + 1), dtype=np.int64)
    out_p = np.empty(max(16, Dm.n_out + 1))
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    qa = np.empty(NC + Dm.n_actions)
    cand = np.empty(NC + Dm.n_actions + 1, dtype=np.int64)
    seen = np.zeros(max(1, Dm.n_actions), dtype=np.bool_)
    used = np.zeros(max(1, NC), dtype=np.bool_)
    # candidates per visited state (CSR of decisions); their steps are taken again backward, not stored
    st_ptr = np.zeros(max(16, nvis + 1), dtype=np.int64)
    c_dec = np.empty(16, dtype=np.int32)
    nc = 0
    done = 0
    while done < nvis:
        batch = visited[done:nvis].copy()
        tkeys, tslot, skey, V, best, n, Lz = ctrl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, batch, Lz)
        succ = _prim_successors(Dm, Op, St, batch) if Dm.ties or Dm.lookahead else np.zeros(0, dtype=np.int64)
        if succ.size:
            tkeys, tslot, skey, V, best, n, _new = hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, succ)
        for q in batch:
            z = q % nZ
            _v, b = _decide(Dm, Op, St, dense, q, tkeys, tslot, V, best, dig, qa, NC, Lz)
            # the candidates: the best decision, and at an event state every primitive step too
            ncand = 0
            if b >= 0:
                cand[0] = b
                ncand = 1
                seen[:] = False
                seen[_ctrl_action(Dm, Op, St, q, b, dig)] = True
                used[:] = False
                if b < NC:
                    used[b] = True
                extra = 0
                while extra < Dm.n_alt:  # the next best options by Q whose next action is another flat action
                    bo = -1
                    for o in range(NC):
                        if not used[o] and not np.isnan(qa[o]) and (bo < 0 or qa[o] > qa[bo]):
                            bo = o
                    if bo < 0:
                        break
                    used[bo] = True
                    a_o = _ctrl_action(Dm, Op, St, q, bo, dig)
                    if seen[a_o]:
                        continue
                    seen[a_o] = True
                    cand[ncand] = bo
                    ncand += 1
                    extra += 1
                if St.prim[z] and b < NC:
                    for d in range(NC, NC + Dm.n_actions):
                        if not np.isnan(qa[d]):
                            cand[ncand] = d
                            seen[d - NC] = True
                            ncand += 1
                ab = _ctrl_action(Dm, Op, St, q, b, dig)
                gb = _greedy_q(Dm, Op, St, dense, tkeys, tslot, V, q, ab, out_keys, out_p, dig) if (
                    Dm.ties or Dm.lookahead) else 0.0
                for a in range(Dm.n_actions if Dm.ties else 0):
                    if seen[a]:
                        continue
                    g = _greedy_q(Dm, Op, St, dense, tkeys, tslot, V, q, a, out_keys, out_p, dig)
                    if g >= gb - _TIE * max(1.0, abs(gb)):
                        seen[a] = True
                        cand[ncand] = NC + a
                        ncand += 1
                ga = -1
                gv = gb + _TIE * max(1.0, abs(gb))
                for a in range(Dm.n_actions if Dm.lookahead else 0):  # the first strictly best by one step
                    g = _greedy_q(Dm, Op, St, dense, tkeys, tslot, V, q, a, out_keys, out_p, dig)
                    if g > gv:
                        gv = g
                        ga = a
                if ga >= 0 and not seen[ga]:
                    seen[ga] = True
                    cand[ncand] = NC + ga
                    ncand += 1
            for ci in range(ncand):
                d = cand[ci]
                m, _r, _a = _step(Dm, Op, St, q, d, out_keys, out_p, dig)
                if nc >= c_dec.size:  # (a call passing arrays costs their reference counts: only to grow)
                    c_dec = _grow(c_dec, nc, nc + 1)
                c_dec[nc] = d
                for i in range(m):
                    k2 = out_keys[i]
                    if k2 < 0 or _mfind(dense, mkeys, mslot, mval, k2) >= 0:
                        continue
                    if dense:
                        mval[k2] = np.inf  # visited, not evaluated yet (_mins)
                    else:
                        mkeys, mslot, mval, mdec = _mins(dense, mkeys, mslot, mval, mdec, k2, mn)
                    mn += 1
                    if nvis >= visited.size:
                        visited = _grow(visited, nvis, nvis + 1)
                    visited[nvis] = k2
                    nvis += 1
                nc += 1
            done += 1
            if done >= st_ptr.size:
                st_ptr = _grow(st_ptr, done, done + 1)
            st_ptr[done] = nc
    if nvis:
        clocks = np.empty(nvis, dtype=np.int64)
        for i in range(nvis):
            clocks[i] = _clock(Dm.nZ, Dm.zlayer, visited[i])
        order = np.argsort(-clocks, kind="mergesort")
        for i in order:
            bv = -np.inf
            bd = -1
            for ci in range(st_ptr[i], st_ptr[i + 1]):
                d = c_dec[ci]
                m, r, _a = _step(Dm, Op, St, visited[i], d, out_keys, out_p, dig)
                acc = 0.0
                for e in range(m):
                    k2 = out_keys[e]
                    if k2 >= 0:
                        acc += out_p[e] * mval[_mfind(dense, mkeys, mslot, mval, k2)]
                v = r + Dm.gamma * acc
                if bd < 0 or v > bv:
                    bv = v
                    bd = d
            sl = _mfind(dense, mkeys, mslot, mval, visited[i])
            mval[sl] = bv if bd >= 0 else 0.0
            mdec[sl] = bd
    out = np.zeros(starts.size)
    for i in range(starts.size):
        q = starts[i]
        if not St.term_z[q % nZ]:
            out[i] = mval[_mfind(dense, mkeys, mslot, mval, q)]
    return tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, out


@njit(cache=True, nogil=True)
def _prim_successors(Dm, Op, St, batch):
    """Every successor key of every available flat action at the non-terminal states of ``batch``."""
    out = np.empty(16, dtype=np.int64)
    m = 0
    ks = np.empty(max(16, Dm.n_out + 1), dtype=np.int64)
    ps = np.empty(max(16, Dm.n_out + 1))
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    for q in batch:
        z = q % Dm.nZ
        if St.term_z[z]:
            continue
        _digits(St.cstride, St.ysize, Dm.K, q // Dm.nZ, dig)
        for a in range(Dm.n_actions):
            if not St.avail[z, a, _action_v(St.owner, a, dig)]:
                continue
            c, _r, _a = _step(Dm, Op, St, q, Dm.NC + a, ks, ps, dig)
            if m + c > out.size:
                out = _grow(out, m, m + c)
            for i in range(c):
                if ks[i] >= 0:
                    out[m] = ks[i]
                    m += 1
    return out[:m].copy()


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _greedy_q(Dm, Op, St, dense, tkeys, tslot, V, q, a, ks, ps, dig):
    """``r + gamma * sum p V(s')`` of flat action ``a`` at ``q`` by the high level's values (-inf: not available)."""
    z = q % Dm.nZ
    _digits(St.cstride, St.ysize, Dm.K, q // Dm.nZ, dig)
    if a < 0 or not St.avail[z, a, _action_v(St.owner, a, dig)]:
        return -np.inf
    c, r, _a = _step(Dm, Op, St, q, Dm.NC + a, ks, ps, dig)
    acc = 0.0
    for i in range(c):
        if ks[i] >= 0:
            acc += ps[i] * V[_tfind(dense, tkeys, tslot, V, ks[i])]
    return r + Dm.gamma * acc


@njit(cache=True, nogil=True, **_LEAF_OPTIONS)  # a leaf: see _LEAF
def _ctrl_action(Dm, Op, St, key, b, dig):
    """The flat action of decision ``b`` at ``key``."""
    if b >= Dm.NC:
        return b - Dm.NC
    _digits(St.cstride, St.ysize, Dm.K, key // Dm.nZ, dig)
    g, _y, _st = _gid(Op.otarget, Op.loff, St.cstride, St.ysize, dig, b, key % Dm.nZ)
    return Op.pol[g]


@njit(cache=True, nogil=True)
def ctrl_steps(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, keys):
    """The controller's decision at each of ``keys`` (see :func:`ctrl_values`, which it runs first).

    Returns the table, the memo, ``decision`` (``0..NC-1`` an option, ``NC+a`` a primitive step, -1 at
    terminal states) and the flat action.
    """
    res = ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, keys)
    tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, _out = res
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    dec = np.full(keys.size, -1, dtype=np.int64)
    act = np.full(keys.size, -1, dtype=np.int64)
    for i in range(keys.size):
        if St.term_z[keys[i] % Dm.nZ]:
            continue
        b = mdec[_mfind(dense, mkeys, mslot, mval, keys[i])]
        if b < 0:
            continue
        dec[i] = b
        act[i] = _ctrl_action(Dm, Op, St, keys[i], b, dig)
    return tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, dec, act


# ---------------------------------------------------------------- low levels on the flat step
# Target t's low-level state (z, y) is l = z * Y + y (y its own digit, Y their number); finish's is z.
# Successors have a larger clock, hence a larger z: one pass from the last state down solves anything.

@njit(cache=True, nogil=True)
def low_solve(F, t, Y, allowed, exit_h, use_exit, reach, gamma, V, pol):
    """Backward induction of target ``t``'s low level (``t < 0``: finish) on the flat step ``F``.

    ``allowed[a]``: flat action ``a`` belongs to this low level.  With
    ``use_exit``, states where nothing of the target is left (``~reach``) end
    the leg, worth ``exit_h[z]``.  Ties go to the first action.
    """
    term_z, avail, pp, pz, pg, r0, rrow, rrv = F.term_z, F.avail, F.pp, F.pz, F.pg, F.r0, F.rrow, F.rrv
    nA, nO = F.n_actions, F.n_out
    for z in range(F.nZ - 1, -1, -1):
        for y in range(Y):
            l = z * Y + y
            if term_z[z]:
                V[l] = 0.0
                pol[l] = -1
                continue
            if use_exit and not reach[l]:
                V[l] = exit_h[z]
                pol[l] = -1
                continue
            bv = -np.inf
            bi = -1
            for a in range(nA):
                if not allowed[a] or not avail[z, a, y]:
                    continue
                acc = 0.0
                for i in range(nO):
                    p = pp[z, a, i, y]
                    if p <= 0.0:
                        continue
                    z2 = pz[z, a, i, y]
                    if term_z[z2]:
                        continue
                    y2 = pg[z, a, i, t, y] if t >= 0 else 0
                    acc += p * V[z2 * Y + y2]
                q = r0[z, a] + (_treward(rrow, rrv, z, a, t, y) if t >= 0 else 0.0) + gamma * acc
                if q > bv:
                    bv = q
                    bi = a
            V[l] = bv if bi >= 0 else 0.0
            pol[l] = bi


@njit(cache=True, nogil=True)
def low_reach(F, t, Y, allowed, own_event, reach):
    """``own_event[l]``: some own event can happen at ``l`` (an own action, an own tracking change or reward);
    ``reach[l]``: one can still happen from ``l`` (under some policy, with positive probability)."""
    term_z, avail, pp, pz, pg, rrow, rrv, owner = F.term_z, F.avail, F.pp, F.pz, F.pg, F.rrow, F.rrv, F.owner
    nA, nO = F.n_actions, F.n_out
    for z in range(F.nZ - 1, -1, -1):
        for y in range(Y):
            l = z * Y + y
            ev = False
            r = False
            if not term_z[z]:
                for a in range(nA):
                    if not allowed[a] or not avail[z, a, y]:
                        continue
                    if owner[a] == t or _treward(rrow, rrv, z, a, t, y) != 0.0:
                        ev = True
                    for i in range(nO):
                        if pp[z, a, i, y] <= 0.0:
                            continue
                        y2 = pg[z, a, i, t, y]
                        if y2 != y:
                            ev = True
                        z2 = pz[z, a, i, y]
                        if not term_z[z2] and reach[z2 * Y + y2]:
                            r = True
            own_event[l] = ev
            reach[l] = ev or r


@njit(cache=True, nogil=True)
def option_stops(F, t, Y, pol, reach, ev_count, stop):
    """Where an option following ``pol`` hands back control (see :mod:`mdpdsl.bilevel.exact`)."""
    term_z, pp, pg, owner, ev = F.term_z, F.pp, F.pg, F.owner, F.ev
    nO = F.n_out
    for z in range(F.nZ):
        for y in range(Y):
            l = z * Y + y
            a = pol[l]
            if term_z[z] or a < 0:
                stop[l] = True
                continue
            others = ev_count[z, a]
            if t >= 0:
                if not reach[l] or owner[a] == t:
                    stop[l] = True
                    continue
                moved = False
                for i in range(nO):
                    if pp[z, a, i, y] > 0.0 and pg[z, a, i, t, y] != y:
                        moved = True
                if moved:
                    stop[l] = True
                    continue
                if owner[a] < 0 and ev[t, z, a]:
                    others -= 1
            stop[l] = others > 0


@njit(cache=True, nogil=True)
def option_model(F, t, Y, pol, stop, gamma, reward, row_end):
    """End distributions (CSR over local states, weights ``P * gamma^tau``) and rewards of following ``pol``.

    (Long: a numba kernel whose two passes, count then fill, share their loop state.)

    One row per state that does not stop, in state order (the states that stop do not run): writes each row's
    expected discounted reward into ``reward`` and where it ends into ``row_end`` (one entry per row, counted
    from 0): slices of the high level's joined arrays (:data:`~.layout.Opts`), so no copy of them is made;
    returns the ends (local states) and weights.  Ends where the flat model is over are left out (they are
    worth 0).
    """
    term_z, pp, pz, pg, r0, rrow, rrv = F.term_z, F.pp, F.pz, F.pg, F.r0, F.rrow, F.rrv
    nO = F.n_out
    S = stop.size
    # Per state only what merging a row's ends needs (the successors' rows, a weight per end); the rest per
    # row.  Local states and rows fit int32 (the ends are stored as int32); the buffer starts at one end per
    # row, all a deterministic option needs, and doubles where outcomes branch.
    row_of = np.empty(S, dtype=np.int32)
    n_rows = 0
    for s in range(S):
        if not stop[s]:
            row_of[s] = n_rows
            n_rows += 1
    scratch = np.empty(S)
    mark = np.full(S, -1, dtype=np.int32)
    touched = np.empty(16, dtype=np.int32)
    row_start = np.empty(n_rows, dtype=np.int64)
    row_len = row_end  # the rows' lengths until their ends are summed up below
    cap = max(16, n_rows)
    buf_i = np.empty(cap, dtype=np.int32)
    buf_w = np.empty(cap)
    used = 0
    for s in range(S - 1, -1, -1):
        if stop[s]:
            continue
        z = s // Y
        y = s % Y
        a = pol[s]
        nt = 0
        r_next = 0.0
        for i in range(nO):
            p = pp[z, a, i, y]
            if p <= 0.0:
                continue
            z2 = pz[z, a, i, y]
            s2 = z2 * Y + (pg[z, a, i, t, y] if t >= 0 else 0)
            if stop[s2]:
                if term_z[z2]:
                    continue
                if mark[s2] != s:
                    mark[s2] = s
                    scratch[s2] = 0.0
                    touched = _grow(touched, nt, nt + 1)
                    touched[nt] = s2
                    nt += 1
                scratch[s2] += p
            else:
                r2 = row_of[s2]
                r_next += p * reward[r2]
                for f in range(row_start[r2], row_start[r2] + row_len[r2]):
                    h = buf_i[f]
                    if mark[h] != s:
                        mark[h] = s
                        scratch[h] = 0.0
                        touched = _grow(touched, nt, nt + 1)
                        touched[nt] = h
                        nt += 1
                    scratch[h] += p * buf_w[f]
        r = row_of[s]
        reward[r] = r0[z, a] + (_treward(rrow, rrv, z, a, t, y) if t >= 0 else 0.0) + gamma * r_next
        if used + nt > cap:
            while used + nt > cap:
                cap *= 2
            bi = np.empty(cap, dtype=np.int32)
            bi[:used] = buf_i[:used]
            bw = np.empty(cap)
            bw[:used] = buf_w[:used]
            buf_i, buf_w = bi, bw
        row_start[r] = used
        row_len[r] = nt
        if nt > 1:
            touched[:nt] = np.sort(touched[:nt])
        for i in range(nt):
            h = touched[i]
            buf_i[used] = h
            buf_w[used] = gamma * scratch[h]
            used += 1
    eidx = np.empty(used, dtype=np.int32)
    ew = np.empty(used)
    acc = 0
    for r in range(n_rows):
        a0 = row_start[r]
        m = row_len[r]
        for i in range(m):
            eidx[acc + i] = buf_i[a0 + i]
            ew[acc + i] = buf_w[a0 + i]
        acc += m
        row_end[r] = acc
    return eidx, ew


# ---------------------------------------------------------------- building the flat step

@njit(cache=True, nogil=True)
def fill_step(cols, prob, V, z0, tel_fs, tel_sz, tel_zs, trk_ptr, trk_fs, trk_sz, trk_mul, owner, ysize, pz, pg, pp):
    """Decode one chunk of flat successor codes into ``pz``/``pg``/``pp`` (rows ``z0..``).

    ``cols``/``prob``: ``(n * V, A, O)`` successor codes and probabilities of
    the representative states (row ``zi * V + v``).  Returns the first
    ``(row, action, outcome, target)`` where a target's own action changes
    another target's tracking, or ``(-1, -1, -1, -1)``.
    """
    R, A, O = cols.shape
    K = trk_ptr.size - 1
    bad = (-1, -1, -1, -1)
    for r in range(R):
        zi = r // V
        v = r % V
        for a in range(A):
            j0 = owner[a]
            for i in range(O):
                p = prob[r, a, i]
                if p <= 0.0:
                    pp[z0 + zi, a, i, v] = 0.0
                    pz[z0 + zi, a, i, v] = 0
                    for j in range(K):
                        pg[z0 + zi, a, i, j, v] = v
                    continue
                code = cols[r, a, i]
                zn = 0
                for q in range(tel_fs.size):
                    zn += ((code // tel_fs[q]) % tel_sz[q]) * tel_zs[q]
                pp[z0 + zi, a, i, v] = p
                pz[z0 + zi, a, i, v] = zn
                for j in range(K):
                    yj = 0
                    for q in range(trk_ptr[j], trk_ptr[j + 1]):
                        yj += ((code // trk_fs[q]) % trk_sz[q]) * trk_mul[q]
                    if j0 >= 0 and j != j0:
                        if v < ysize[j] and yj != v and bad[0] < 0:
                            bad = (r, a, i, j)
                        yj = v  # an own action leaves the other targets' tracking alone (checked)
                    pg[z0 + zi, a, i, j, v] = yj
    return bad


@njit(cache=True, nogil=True)
def step_events(pp, avail, pg, ysize, owner, rrow, rrv, ev, touch):
    """``ev[j, z, a]``: shared action ``a`` at ``z`` may change target ``j``'s tracking or pay it (for some
    digit); ``touch[z, a]``: the step may change any digit or pay any target."""
    nZ, A, O, V = pp.shape
    K = ysize.size
    for z in range(nZ):
        for a in range(A):
            row = rrow[z, a]
            t = False
            for j in range(K):
                e = False
                for v in range(ysize[j]):
                    if not avail[z, a, v]:
                        continue
                    if row >= 0 and rrv[row, j, v] != 0.0:
                        e = True
                    for i in range(O):
                        if pp[z, a, i, v] > 0.0 and pg[z, a, i, j, v] != v:
                            e = True
                if e:
                    t = True
                    if owner[a] < 0:
                        ev[j, z, a] = True
            touch[z, a] = t


# ---------------------------------------------------------------- plans

@njit(cache=True, nogil=True)
def ctrl_path(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, start, threshold,
              max_steps):
    """The controller's most likely path from ``start`` and the other likely outcomes on the way.

    Returns the table, then per step: state key, decision, flat action,
    reward, probability of the most likely outcome; the key the path ends in
    (-1: the flat model ended); and the alternatives ``(step, key, probability)``
    with probability at least ``threshold`` that do not end the flat model.
    """
    q = np.empty(1, dtype=np.int64)
    q[0] = start
    res = ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, q)
    tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, _out = res
    keys = np.empty(max_steps, dtype=np.int64)
    dec = np.empty(max_steps, dtype=np.int64)
    act = np.empty(max_steps, dtype=np.int64)
    rew = np.empty(max_steps)
    prob = np.empty(max_steps)
    alt_step = np.empty(16, dtype=np.int64)
    alt_key = np.empty(16, dtype=np.int64)
    alt_p = np.empty(16)
    na = 0
    out_keys = np.empty(max(16, Dm.n_out + 1), dtype=np.int64)
    out_p = np.empty(max(16, Dm.n_out + 1))
    dig = np.empty(max(1, Dm.K), dtype=np.int64)
    cur = start
    m = 0
    while m < max_steps and cur >= 0 and not St.term_z[cur % Dm.nZ]:
        b = mdec[_mfind(dense, mkeys, mslot, mval, cur)]  # every state on the way was decided above
        if b < 0:
            break
        cnt, r, a = _step(Dm, Op, St, cur, b, out_keys, out_p, dig)
        j = 0
        for i in range(1, cnt):
            if out_p[i] > out_p[j]:
                j = i
        keys[m] = cur
        dec[m] = b
        act[m] = a
        rew[m] = r
        prob[m] = out_p[j]
        for i in range(cnt):
            if i != j and out_p[i] >= threshold and out_keys[i] >= 0:
                alt_step = _grow(alt_step, na, na + 1)
                alt_key = _grow(alt_key, na, na + 1)
                alt_p = _grow(alt_p, na, na + 1)
                alt_step[na] = m
                alt_key[na] = out_keys[i]
                alt_p[na] = out_p[i]
                na += 1
        m += 1
        cur = out_keys[j]
    return (tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, keys[:m].copy(), dec[:m].copy(),
            act[:m].copy(), rew[:m].copy(), prob[:m].copy(), cur, alt_step[:na].copy(), alt_key[:na].copy(),
            alt_p[:na].copy())


# ---------------------------------------------------------------- saved tables

@njit(cache=True, nogil=True)
def hl_restore(dense, tkeys, tslot, skey, V, best, n, keys, vals, bests):
    """Put saved states (keys with their values and decisions) into a table."""
    tkeys, tslot, skey, V, best = _tres(dense, tkeys, tslot, skey, V, best, n, keys.size)
    for i in range(keys.size):
        if _tfind(dense, tkeys, tslot, V, keys[i]) >= 0:
            continue
        s = _tins(dense, tkeys, tslot, skey, V, keys[i], n)
        n += 1
        V[s] = vals[i]
        best[s] = bests[i]
    return tkeys, tslot, skey, V, best, n


@njit(cache=True, nogil=True)
def memo_restore(dense, mkeys, mslot, mval, mdec, mn, keys, vals, decs):
    """Put saved controller values and decisions into a memo."""
    for i in range(keys.size):
        if _mfind(dense, mkeys, mslot, mval, keys[i]) >= 0:
            continue
        mkeys, mslot, mval, mdec = _mins(dense, mkeys, mslot, mval, mdec, keys[i], mn)
        s = _mfind(dense, mkeys, mslot, mval, keys[i])
        mval[s] = vals[i]
        mdec[s] = decs[i]
        mn += 1
    return mkeys, mslot, mval, mdec, mn


@njit(cache=True, nogil=True)
def memo_items(dense, mkeys, mslot, mval, mdec, mn, candidates):
    """The memoised ``(keys, values, decisions)`` among ``candidates`` (dense memos are indexed by key)."""
    out_k = np.empty(candidates.size, dtype=np.int64)
    out_v = np.empty(candidates.size)
    out_d = np.empty(candidates.size, dtype=np.int32)
    m = 0
    for k in candidates:
        s = _mfind(dense, mkeys, mslot, mval, k)
        if s >= 0 and np.isfinite(mval[s]):
            out_k[m] = k
            out_v[m] = mval[s]
            out_d[m] = mdec[s]
            m += 1
    return out_k[:m].copy(), out_v[:m].copy(), out_d[:m].copy()


@njit(cache=True, nogil=True)
def hl_edges(Dm, Op, St, dense, tkeys, tslot, V, best, keys):
    """Every offered action of every state in ``keys`` (all solved): rows ``(state, action)`` with their reward,
    and the successors ``(row, next key, weight)`` (weights ``P * gamma^tau``; ends of the flat model left out).

    Actions are the high level's options ``0..NO-1`` and primitive steps ``NC + a``.
    """
    nZ, K, NO = Dm.nZ, Dm.K, Dm.NO
    rs = np.empty(16, dtype=np.int64)
    ra = np.empty(16, dtype=np.int64)
    rr = np.empty(16)
    es = np.empty(16, dtype=np.int64)
    ek = np.empty(16, dtype=np.int64)
    ew = np.empty(16)
    nr = 0
    ne = 0
    dig = np.empty(max(1, K), dtype=np.int64)
    out_keys = np.empty(max(16, Dm.n_out + 1), dtype=np.int64)
    out_p = np.empty(max(16, Dm.n_out + 1))
    for si in range(keys.size):
        key = keys[si]
        z = key % nZ
        c = key // nZ
        if St.term_z[z]:
            continue
        _digits(St.cstride, St.ysize, K, c, dig)
        for o in range(NO):  # the high level's own options
            g, y, st = _gid(Op.otarget, Op.loff, St.cstride, St.ysize, dig, o, z)
            if not _offered(Op.stop, Op.oreq_t, Op.oreq_y, dig, o, g):
                continue
            rs = _grow(rs, nr, nr + 1)
            ra = _grow(ra, nr, nr + 1)
            rr = _grow(rr, nr, nr + 1)
            rs[nr] = si
            ra[nr] = o
            r = _row(Op.Orank, Op.stop, Op.rshift, g)
            rr[nr] = Op.Ropt[r]
            base = c - y * st
            for e in range(Op.Eptr[r], Op.Eptr[r + 1]):
                es = _grow(es, ne, ne + 1)
                ek = _grow(ek, ne, ne + 1)
                ew = _grow(ew, ne, ne + 1)
                es[ne] = nr
                ek[ne] = (base + Op.Ey[e] * st) * nZ + Op.Ez[e]
                ew[ne] = Op.Ew[e]
                ne += 1
            nr += 1
        if St.prim[z]:
            for a in range(Dm.n_actions):
                v = _action_v(St.owner, a, dig)
                if not (St.pact[z, a] and St.avail[z, a, v]):
                    continue
                m, r, _a = _step(Dm, Op, St, key, Dm.NC + a, out_keys, out_p, dig)
                _digits(St.cstride, St.ysize, K, c, dig)
                rs = _grow(rs, nr, nr + 1)
                ra = _grow(ra, nr, nr + 1)
                rr = _grow(rr, nr, nr + 1)
                rs[nr] = si
                ra[nr] = Dm.NC + a
                rr[nr] = r
                for i in range(m):
                    if out_keys[i] < 0:
                        continue
                    es = _grow(es, ne, ne + 1)
                    ek = _grow(ek, ne, ne + 1)
                    ew = _grow(ew, ne, ne + 1)
                    es[ne] = nr
                    ek[ne] = out_keys[i]
                    ew[ne] = Dm.gamma * out_p[i]
                    ne += 1
                nr += 1
    return rs[:nr].copy(), ra[:nr].copy(), rr[:nr].copy(), es[:ne].copy(), ek[:ne].copy(), ew[:ne].copy()


@njit(cache=True, nogil=True)
def low_solve_exits(F, t, Y, allowed, H, reach, gamma, V, pol):
    """:func:`low_solve` for several exit values at once (``H[z, m]``: the ``m``-th option's exit value):
    the transitions are read once for all of them.  ``V``/``pol`` are ``(nZ * Y, M)``."""
    term_z, avail, pp, pz, pg, r0, rrow, rrv = F.term_z, F.avail, F.pp, F.pz, F.pg, F.r0, F.rrow, F.rrv
    nA, nO = F.n_actions, F.n_out
    M = H.shape[1]
    bv = np.empty(M)
    q = np.empty(M)
    for z in range(F.nZ - 1, -1, -1):
        for y in range(Y):
            l = z * Y + y
            if term_z[z]:
                for m in range(M):
                    V[l, m] = 0.0
                    pol[l, m] = -1
                continue
            if not reach[l]:
                for m in range(M):
                    V[l, m] = H[z, m]
                    pol[l, m] = -1
                continue
            for m in range(M):
                bv[m] = -np.inf
                pol[l, m] = -1
            for a in range(nA):
                if not allowed[a] or not avail[z, a, y]:
                    continue
                r = r0[z, a] + _treward(rrow, rrv, z, a, t, y)
                for m in range(M):
                    q[m] = 0.0
                for i in range(nO):
                    p = pp[z, a, i, y]
                    if p <= 0.0:
                        continue
                    z2 = pz[z, a, i, y]
                    if term_z[z2]:
                        continue
                    l2 = z2 * Y + pg[z, a, i, t, y]
                    for m in range(M):
                        q[m] += p * V[l2, m]
                for m in range(M):
                    v = r + gamma * q[m]
                    if v > bv[m]:
                        bv[m] = v
                        pol[l, m] = a
            for m in range(M):
                V[l, m] = bv[m] if pol[l, m] >= 0 else 0.0


@njit(cache=True, nogil=True)
def add_term(val, avail, V, a, j, is_obst, owner, ysize, r0, z0, rr):
    """Add one reward term's values ``val`` (per representative state ``zi * V + v``) for flat action ``a``:
    to ``r0`` (obstacle terms, read where the action is available) or to target ``j``'s ``rr``.  Returns
    the first representative row where a target's own action pays another target, or -1."""
    n = val.size // V
    bad = -1
    for zi in range(n):
        if is_obst:
            for v in range(V):
                if avail[zi * V + v, a]:
                    r0[z0 + zi, a] += val[zi * V + v]
                    break
            continue
        for v in range(V):
            r = zi * V + v
            if not avail[r, a]:
                continue
            x = val[r]
            if x == 0.0:
                continue
            if owner[a] >= 0 and owner[a] != j:
                if v < ysize[j] and bad < 0:
                    bad = r
                continue
            rr[zi, a, j, v] += x
    return bad


@njit(cache=True, nogil=True, inline="always")
def _before(t, a, r, bt, ba, br):
    """``(t, a, r)`` comes before ``(bt, ba, br)`` (or there is none yet: ``bt < 0``)."""
    if bt < 0 or t < bt:
        return True
    if t > bt:
        return False
    return a < ba or (a == ba and r < br)


@njit(cache=True, nogil=True)
def fill_chunk(nums, prob, mask, parts, target, obst, applies, V, z0, owner, ysize, pz, pg, pp, avail, r0, ev, touch,
               paid_rows, paid_vals):
    """One chunk of the flat step from the generated kernel's arrays (:func:`mdpdsl.lower.codegen.generate_step`).

    (Long: one fused pass over the chunk, reading each row once, that keeps the first errors in the order the
    separate kernels found them.)

    In one pass: :func:`fill_step` (from successors numbered already: ``nums[r, a, i, 0]`` the telemetry
    index, ``nums[r, a, i, 1 + j]`` target ``j``'s digit), ``avail``, :func:`add_term` for every reward term
    (``parts[term, a]``; ``target[term]`` its target or -1, ``obst[term]``; read where ``applies[term, a]``)
    and :func:`step_events`.  The target rewards of the rows that pay something are written to
    ``paid_rows[m]`` (``zi * A + a``) and ``paid_vals[m]`` (``(K, V)``, as ``rrv``).  The same values, the
    same first errors.

    Returns ``(r, a, i, j)`` of the first own action changing another target's tracking, then ``(term,
    action, row)`` of the first paying another target's reward, in the order one call per term and action
    finds it (``-1`` each: none), then the number of paid rows.
    """
    R, A, O, NB = nums.shape
    K = NB - 1
    T = parts.shape[0]
    n = R // V
    fr, fa, fi, fj = -1, -1, -1, -1
    bt, ba, brow = -1, -1, -1
    moved = np.zeros((A, max(K, 1)), dtype=np.bool_)
    rr = np.zeros((max(K, 1), V))
    m = 0
    for zi in range(n):
        z = z0 + zi
        moved[:, :] = False
        for v in range(V):
            r = zi * V + v
            for a in range(A):
                ok = mask[r, a]
                avail[z, a, v] = ok
                j0 = owner[a]
                for i in range(O):
                    p = prob[r, a, i]
                    if p <= 0.0:
                        pp[z, a, i, v] = 0.0
                        pz[z, a, i, v] = 0
                        for j in range(K):
                            pg[z, a, i, j, v] = v
                        continue
                    pp[z, a, i, v] = p
                    pz[z, a, i, v] = nums[r, a, i, 0]
                    for j in range(K):
                        yj = nums[r, a, i, 1 + j]
                        if j0 >= 0 and j != j0:
                            if v < ysize[j] and yj != v and fr < 0:
                                fr, fa, fi, fj = r, a, i, j
                            yj = v
                        pg[z, a, i, j, v] = yj
                        if ok and yj != v and v < ysize[j]:
                            moved[a, j] = True
        for a in range(A):
            rr[:, :] = 0.0
            for ti in range(T):
                j = target[ti]
                if (j < 0 and not obst[ti]) or not applies[ti, a]:
                    continue
                if obst[ti]:
                    for v in range(V):
                        if mask[zi * V + v, a]:
                            r0[z, a] += parts[ti, a, zi * V + v]
                            break
                    continue
                for v in range(V):
                    r = zi * V + v
                    if not mask[r, a]:
                        continue
                    x = parts[ti, a, r]
                    if x == 0.0:
                        continue
                    if owner[a] >= 0 and owner[a] != j:
                        if v < ysize[j] and _before(ti, a, r, bt, ba, brow):
                            bt, ba, brow = ti, a, r
                        continue
                    rr[j, v] += x
            p = False
            t = False
            for j in range(K):
                e = moved[a, j]
                for v in range(V):
                    if rr[j, v] != 0.0:
                        p = True
                        if v < ysize[j] and avail[z, a, v]:
                            e = True
                if e:
                    t = True
                    if owner[a] < 0:
                        ev[j, z, a] = True
            touch[z, a] = t
            if p:
                paid_rows[m] = zi * A + a
                paid_vals[m] = rr[:K]
                m += 1
    return fr, fa, fi, fj, bt, ba, brow, m
