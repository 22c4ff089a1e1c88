"""numpy engine, high-level side: the high level's table, the controller and plans
(the functions of the same names in :mod:`.kernels`; see :mod:`.engines`).

Dense tables only (the numpy engine is chosen only then): ``V``/``best`` and the memo's ``mval``/``mdec`` are
indexed by key, ``V``/``mval`` NaN where unknown.  The numba kernels walk states one at a time (a depth-first
stack, descending clock); here every step is vectorised over a *set* of states: discovery goes breadth-first,
one generation at a time, and solving goes one clock layer at a time (the clock strictly increases on every
non-terminal transition, so a layer's states read only later layers).

The floating-point operations are the kernels', in the kernels' order, so every value and decision is the
same to the last bit: a sum over outcomes is a Python loop over the outcome axis, a sum over a variable-length
row (an option's ends) is :func:`numpy.bincount` with weights, which adds the entries into their bins one
after another in input order, starting from 0.0 (the kernels' ``acc = 0.0; acc += ...``).

Only the *discovery order* ``skey[:n]`` differs from the kernels' (breadth-first here, depth-first there):
the same set of states with the same values, listed in another order.  Nothing reads meaning into that
order: :meth:`~.exact.ExactHighLevel.known` and saved missions list the states with their values (a mission
saved by either engine loads into either), and :func:`memo_items` follows it.
"""

from __future__ import annotations

import numpy as np

from .layout import TIE_TOLERANCE, unique_ints
from .layout import grow as _grow

__all__ = ["new_lazy", "hl_ensure", "hl_lookup", "state_q", "ctrl_ensure", "ctrl_values", "ctrl_steps", "step",
           "ctrl_path", "hl_restore", "memo_restore", "memo_items", "hl_edges"]

_I64 = np.int64


# ---------------------------------------------------------------- small helpers

def _append(a, n, values):
    """``a`` with ``values`` written after its first ``n`` entries (grown if needed)."""
    a = _grow(a, n, n + values.size)
    a[n:n + values.size] = values
    return a


def _expand(starts, counts):
    """CSR gather: for rows starting at ``starts`` with ``counts`` entries, each entry's row (position in
    ``starts``) and index, rows in order and each row's entries in order."""
    counts = counts.astype(_I64)
    owner = np.repeat(np.arange(counts.size, dtype=_I64), counts)
    first = np.cumsum(counts) - counts
    idx = np.arange(owner.size, dtype=_I64) + np.repeat(starts.astype(_I64) - first, counts)
    return owner, idx


def _digits(St, K, c):
    """Each target's digit of the contexts ``c`` (one array per target)."""
    return [(c // St.cstride[j]) % St.ysize[j] for j in range(K)]


def _gid(Op, St, dig, o, z):
    """Global low-level id of option ``o`` at telemetry ``z``, its target's digit and that digit's stride."""
    t = int(Op.otarget[o])
    if t < 0:
        return Op.loff[o] + z, np.zeros(z.size, dtype=_I64), _I64(0)
    y = dig[t]
    return Op.loff[o] + z * St.ysize[t] + y, y, _I64(St.cstride[t])


def _offered(Op, dig, o, g):
    ok = ~Op.stop[g]
    j = int(Op.oreq_t[o])
    if j >= 0:
        ok &= dig[j] == Op.oreq_y[o]
    return ok


def _action_v(St, dig, a, m):
    j = int(St.owner[a])
    return dig[j] if j >= 0 else np.zeros(m, dtype=_I64)


def _treward(St, z, a, t, y):
    r = St.rrow[z, a]
    return np.where(r >= 0, St.rrv[np.maximum(r, 0), t, y], 0.0)


def _step_reward(St, K, z, a, dig):
    r = St.r0[z, a].astype(np.float64)
    row = St.rrow[z, a]
    paid = row >= 0
    row = np.maximum(row, 0)
    for j in range(K):  # the kernel adds the targets' rewards one after another
        r = np.where(paid, r + St.rrv[row, j, dig[j]], r)
    return r


def _step_next(St, K, z, a, i, c, dig):
    """Contexts after outcome ``i`` of flat action ``a`` (an int) at telemetry ``z``, contexts ``c``."""
    j = int(St.owner[a])
    if j >= 0:
        nxt = c + St.cstride[j] * (St.pg[z, a, i, j, dig[j]].astype(_I64) - dig[j])
    else:
        nxt = np.zeros(c.size, dtype=_I64)
        for k in range(K):
            nxt += St.cstride[k] * St.pg[z, a, i, k, dig[k]].astype(_I64)
    return np.where(St.touch[z, a], nxt, c)


def _digit_matrix(St, K, c):
    """The digits of the contexts ``c`` as a ``(states, targets)`` matrix (one column of zeros if no target)."""
    if K == 0:
        return np.zeros((c.size, 1), dtype=_I64)
    return (c[:, None] // St.cstride[None, :K]) % St.ysize[None, :K]


_STATIC: dict = {}


def _option_static(Op, St, o_lo, o_hi):
    """The per-option arrays :func:`_option_table` reads (computed once per option block of a split)."""
    key = (id(Op), id(St), o_lo, o_hi)
    hit = _STATIC.get(key)
    if hit is not None and hit[0] is Op and hit[1] is St:
        return hit[2]
    t = Op.otarget[o_lo:o_hi]
    own = t >= 0
    tt = np.maximum(t, 0)
    rt = Op.oreq_t[o_lo:o_hi]
    out = (own, tt, np.where(own, St.ysize[tt], 1), np.where(own, St.cstride[tt], 0), Op.loff[o_lo:o_hi],
           bool((rt >= 0).any()), rt < 0, np.maximum(rt, 0), Op.oreq_y[o_lo:o_hi])
    if len(_STATIC) >= 4:  # it holds its split's arrays: keep only the split in use (2 option blocks)
        _STATIC.clear()
    _STATIC[key] = (Op, St, out)
    return out


_ROWS: dict = {}


def _rows(Op, g):
    """The rows (:data:`~.layout.Opts`) of the high level's option states ``g`` that run: this engine keeps the
    row of every state (computed once per split; its splits are small) instead of counting within blocks."""
    hit = _ROWS.get(id(Op))
    if hit is None or hit[0] is not Op:
        n = min(Op.stop.size, Op.Orank.size << int(Op.rshift))
        rows = np.cumsum(~Op.stop[:n], dtype=_I64) - 1
        if len(_ROWS) >= 2:  # it holds its split's arrays: keep only the split in use
            _ROWS.clear()
        hit = _ROWS[id(Op)] = (Op, rows)
    return hit[1][g]


def _option_table(Op, St, z, D, o_lo, o_hi):
    """Options ``o_lo..o_hi-1`` at states ``z`` (digits ``D``): ``(states, options)`` matrices of the global
    low-level id, the target's digit and whether the option is offered, and each option's digit stride."""
    own, tt, Ysz, st, loff, req, free, rt, ry = _option_static(Op, St, o_lo, o_hi)
    y = D[:, tt] * own
    g = loff + z[:, None] * Ysz + y
    offered = ~Op.stop[g]
    if req:
        offered &= free | (D[:, rt] == ry)
    return g, y, st, offered


def _eager_ends(Op, g, y, st, c, nZ):
    """Ends of the high level's options at the (state, option) pairs with global ids ``g`` (digit ``y``,
    stride ``st``, context ``c``): each end's pair, key and weight, pairs in order, each pair's ends in order."""
    r = _rows(Op, g)
    owner, idx = _expand(Op.Eptr[r], Op.Eptr[r + 1] - Op.Eptr[r])
    base = (c - y * st)[owner]
    return owner, (base + Op.Ey[idx].astype(_I64) * st[owner]) * nZ + Op.Ez[idx], Op.Ew[idx]


def _action_table(Dm, St, z, c, D):
    """Every flat action's step at states ``(z, c)`` (digits ``D``), as ``(states, actions)`` matrices:
    available, reward, and per outcome ``i`` the probability, next telemetry and next context (lists over ``i``)."""
    K, A = int(Dm.K), int(Dm.n_actions)
    ar = np.arange(A)
    owner = St.owner
    owned = owner >= 0
    ow = np.maximum(owner, 0)
    zc = z[:, None]
    v = np.where(owned, D[:, ow], 0)
    avail = St.avail[zc, ar, v]
    r = St.r0[z].astype(np.float64)
    row = St.rrow[z]
    paid = row >= 0
    row = np.maximum(row, 0)
    for j in range(K):  # the kernel adds the targets' rewards one after another
        r = np.where(paid, r + St.rrv[row, j, D[:, j:j + 1]], r)
    touch = St.touch[z]
    shared = bool((touch & ~owned).any())
    ps, z2s, cs = [], [], []
    for i in range(int(Dm.n_out)):
        ps.append(St.pp[zc, ar, i, v])
        z2s.append(St.pz[zc, ar, i, v].astype(_I64))
        nxt = c[:, None] + St.cstride[ow] * (St.pg[zc, ar, i, ow, v].astype(_I64) - v)
        if shared:
            other = np.zeros(nxt.shape, dtype=_I64)
            for j in range(K):
                other += St.cstride[j] * St.pg[zc, ar, i, j, D[:, j:j + 1]].astype(_I64)
            nxt = np.where(owned, nxt, other)
        cs.append(np.where(touch, nxt, c[:, None]))
    return avail, r, ps, z2s, cs


def _prim_table(Dm, St, z, c, D):
    """The primitive steps at states ``(z, c)`` (digits ``D``), as :func:`_action_table` gives them, available
    only where they are offered (the events)."""
    avail, r, ps, z2s, cs = _action_table(Dm, St, z, c, D)
    return St.pact[z] & avail, r, ps, z2s, cs


# ---------------------------------------------------------------- the lazily built rows of the controller's options
# ``Lz = (row, ptr, ez, ey, ew, er, nrow)``: ``row[g]`` (int32) the row of global low-level id ``g`` (-1: not built;
# allocated on first use, one entry per low-level state of every option), the rows' ends (telemetry, own
# digit, weight ``P * gamma^tau``) in CSR ``ptr``, and the option rewards ``er``.

def new_lazy(capacity: int = 1024):
    """An empty store of the controller's lazily built option rows (this engine's own layout)."""
    return (np.zeros(0, dtype=np.int32), np.zeros(capacity + 1, dtype=_I64), np.zeros(capacity, dtype=_I64),
            np.zeros(capacity, dtype=_I64), np.zeros(capacity), np.zeros(capacity), 0)


def _lz_states(Op, St, g):
    """Per global low-level id ``g`` of the controller's options: target (or -1), number of own digits,
    offset of the option's states, telemetry, own digit and the policy's flat action."""
    o = np.searchsorted(Op.loff, g, side="right") - 1
    t = Op.otarget[o]
    own = t >= 0
    tt = np.maximum(t, 0)
    Y = np.where(own, St.ysize[tt], 1)
    base = Op.loff[o]
    l = g - base
    return own, tt, Y, base, l // Y, l % Y, Op.pol[g].astype(_I64)


def _lz_outcome(St, own, tt, Y, z, y, a, i):
    """Outcome ``i`` of the options' actions at local states ``(z, y)``: probability, whether it counts
    (positive, not ending the flat model) and the successor's local id."""
    p = St.pp[z, a, i, y]
    z2 = St.pz[z, a, i, y].astype(_I64)
    ok = (p > 0.0) & ~St.term_z[z2]
    l2 = z2 * Y + np.where(own, St.pg[z, a, i, tt, y].astype(_I64), 0)
    return p, ok, l2


def _lz_closure(Dm, Op, St, row, starts):
    """The low-level states to build: ``starts`` and every non-stop state they run through that has no row yet."""
    inset = np.zeros(int(Op.loff[-1]), dtype=bool)
    inset[starts] = True
    frontier = starts
    while frontier.size:
        own, tt, Y, base, z, y, a = _lz_states(Op, St, frontier)
        found = []
        for i in range(int(Dm.n_out)):
            _p, ok, l2 = _lz_outcome(St, own, tt, Y, z, y, a, i)
            g2 = (base + l2)[ok]
            g2 = g2[~Op.stop[g2] & (row[g2] < 0) & ~inset[g2]]
            inset[g2] = True
            found.append(g2)
        frontier = unique_ints(np.concatenate(found))
    return np.flatnonzero(inset).astype(_I64)


def _lz_build(Dm, Op, St, Lz, starts):
    """Build the rows of the controller's options from the low-level states ``starts`` (global ids without a
    row) and from every state they run through, later clock layers first; returns the grown store.

    A state's row merges its successors' rows in the kernel's order: outcomes in order, each contributing
    its own end (a stopping successor) or its successor's row's ends; ends keep the order of their first
    contribution (the kernel's insertion-ordered dict) and their weights add up in contribution order.
    """
    row, ptr, ez, ey, ew, er, nrow = Lz
    gamma = Dm.gamma
    n_out = int(Dm.n_out)
    HN = int(Dm.nZ) * int(St.ysize.max(initial=1))
    todo = _lz_closure(Dm, Op, St, row, starts)
    own, tt, Y, base, z, y, a = _lz_states(Op, St, todo)
    clock = z // int(Dm.zlayer)
    for ck in unique_ints(clock)[::-1]:
        at = np.flatnonzero(clock == ck)
        G = todo[at]
        m = G.size
        o_, t_, Y_, b_, z_, y_, a_ = own[at], tt[at], Y[at], base[at], z[at], y[at], a[at]
        R = St.r0[z_, a_] + np.where(o_, _treward(St, z_, a_, t_, y_), 0.0)
        e_state, e_ord, e_h, e_w = [], [], [], []
        for i in range(n_out):
            p, ok, l2 = _lz_outcome(St, o_, t_, Y_, z_, y_, a_, i)
            gp = gamma * p
            stops = Op.stop[b_ + l2]
            s = np.flatnonzero(ok & stops)
            e_state.append(s)
            e_ord.append(s * n_out + i)
            e_h.append(l2[s])
            e_w.append(gp[s])
            s = np.flatnonzero(ok & ~stops)
            r2 = row[b_[s] + l2[s]]
            R[s] = R[s] + gp[s] * er[r2]
            owner, idx = _expand(ptr[r2], ptr[r2 + 1] - ptr[r2])
            st = s[owner]
            e_state.append(st)
            e_ord.append(st * n_out + i)
            e_h.append(ez[idx] * Y_[st] + ey[idx])
            e_w.append(gp[st] * ew[idx])
        srt = np.argsort(np.concatenate(e_ord), kind="stable")
        state = np.concatenate(e_state)[srt]
        h = np.concatenate(e_h)[srt]
        w = np.concatenate(e_w)[srt]
        uniq, first, inv = unique_ints(state * HN + h, return_index=True, return_inverse=True)
        sums = np.bincount(inv.reshape(-1), weights=w, minlength=uniq.size)
        order = np.argsort(first, kind="stable")
        uniq, sums = uniq[order], sums[order]
        gstate, gh = uniq // HN, uniq % HN
        gY = Y_[gstate]
        counts = np.bincount(gstate, minlength=m)
        ne = int(ptr[nrow])
        ptr = _grow(ptr, nrow + 1, nrow + m + 1)
        ptr[nrow + 1:nrow + m + 1] = ne + np.cumsum(counts)
        ez = _append(ez, ne, gh // gY)
        ey = _append(ey, ne, gh % gY)
        ew = _append(ew, ne, sums)
        er = _append(er, nrow, R)
        row[G] = nrow + np.arange(m, dtype=_I64)
        nrow += m
    return row, ptr, ez, ey, ew, er, nrow


# ---------------------------------------------------------------- Q values and decisions

def _options_q(Dm, Op, St, V, z, c, D, o_hi, out, Lz):
    """Q of options ``0..o_hi-1`` at states ``(z, c)`` (digits ``D``) into the columns of ``out`` (NaN: not
    offered): ``R + sum_e w_e V(end_e)``, each pair's ends added in order."""
    nZ, NO = int(Dm.nZ), int(Dm.NO)
    for lo, hi in ((0, min(o_hi, NO)), (NO, o_hi)):
        if hi <= lo:
            continue
        g, y, st, offered = _option_table(Op, St, z, D, lo, hi)
        s, o = np.nonzero(offered)
        g, y, st = g[s, o], y[s, o], st[o]
        if lo < NO:
            owner, k2, w = _eager_ends(Op, g, y, st, c[s], nZ)
            R = Op.Ropt[_rows(Op, g)]
        else:
            lrow, lptr = Lz[0], Lz[1]
            r = lrow[g]
            owner, idx = _expand(lptr[r], lptr[r + 1] - lptr[r])
            base = (c[s] - y * st)[owner]
            k2 = (base + Lz[3][idx] * st[owner]) * nZ + Lz[2][idx]
            w, R = Lz[4][idx], Lz[5][r]
        acc = np.bincount(owner, weights=w * V[k2], minlength=s.size)
        out[s, lo + o] = R + acc


def _prims_q(Dm, St, V, z, c, D, out):
    """Q of every primitive step at states ``(z, c)`` into ``out`` (NaN: not available)."""
    nZ = int(Dm.nZ)
    ok, r, ps, z2s, cs = _prim_table(Dm, St, z, c, D)
    acc = np.zeros(ok.shape)
    for p, z2, c2 in zip(ps, z2s, cs, strict=True):  # outcomes in order
        use = ok & (p > 0.0) & ~St.term_z[z2]
        k2 = np.where(use, c2 * nZ + z2, 0)
        acc = np.where(use, acc + p * V[k2], acc)
    out[:] = np.where(ok, r + Dm.gamma * acc, np.nan)


def _q_matrix(Dm, Op, St, V, keys, o_hi, Lz):
    """Q of options ``0..o_hi-1`` (then NaN up to ``NC``) and of the primitive steps (``NC + a``, NaN where no
    primitive step is offered) at non-terminal ``keys``."""
    nZ, NC = int(Dm.nZ), int(Dm.NC)
    z, c = keys % nZ, keys // nZ
    D = _digit_matrix(St, int(Dm.K), c)
    qa = np.full((keys.size, NC + int(Dm.n_actions)), np.nan)
    _options_q(Dm, Op, St, V, z, c, D, o_hi, qa, Lz)
    p = np.flatnonzero(St.prim[z])
    if p.size:
        sub = np.empty((p.size, int(Dm.n_actions)))
        _prims_q(Dm, St, V, z[p], c[p], D[p], sub)
        qa[p, NC:] = sub
    return qa


def _decide(Dm, Op, St, V, keys, o_hi, Lz):
    """(values, best, Q) at ``keys``: the first maximum (strict ``>`` from -inf, NaN never chosen) over
    options ``0..o_hi-1`` and the primitive steps; value 0.0 and -1 at terminal states and where nothing
    is offered.  ``Q`` has a row per key (NaN at terminal ones)."""
    nZ = int(Dm.nZ)
    term = St.term_z[keys % nZ]
    if not term.any():
        qa = _q_matrix(Dm, Op, St, V, keys, o_hi, Lz)
    else:
        qa = np.full((keys.size, int(Dm.NC) + int(Dm.n_actions)), np.nan)
        live = np.flatnonzero(~term)
        if live.size:
            qa[live] = _q_matrix(Dm, Op, St, V, keys[live], o_hi, Lz)
    # The kernel's scan (``q > best`` from -inf) keeps the first column that attains the maximum.
    q = np.where(np.isnan(qa), -np.inf, qa)
    top = q.max(axis=1, initial=-np.inf)
    bi = np.argmax(q == top[:, None], axis=1) if q.shape[1] else np.zeros(keys.size, dtype=_I64)
    found = top > -np.inf
    v = np.where(found, q[np.arange(keys.size), bi] if q.shape[1] else 0.0, 0.0)
    return v, np.where(found, bi, -1).astype(_I64), qa


# ---------------------------------------------------------------- the high level

def _successors(Dm, Op, St, keys):
    """Every key the high level's options and the primitive steps lead to from ``keys``, with the index of
    the key it comes from (pairs with repeats; like the kernel, options' ends are taken as they are and the
    primitive steps' ends of the flat model left out): exactly the keys :func:`_decide` reads."""
    nZ = int(Dm.nZ)
    z, c = keys % nZ, keys // nZ
    D = _digit_matrix(St, int(Dm.K), c)
    src, dst = [], []
    if int(Dm.NO):
        g, y, st, offered = _option_table(Op, St, z, D, 0, int(Dm.NO))
        s, o = np.nonzero(offered)
        owner, k2, _w = _eager_ends(Op, g[s, o], y[s, o], st[o], c[s], nZ)
        src.append(s[owner])
        dst.append(k2)
    p = np.flatnonzero(St.prim[z])
    if p.size:
        ok, _r, ps, z2s, cs = _prim_table(Dm, St, z[p], c[p], D[p])
        for pr, z2, c2 in zip(ps, z2s, cs, strict=True):
            r, a = np.nonzero(ok & (pr > 0.0) & ~St.term_z[z2])
            src.append(p[r])
            dst.append(c2[r, a] * nZ + z2[r, a])
    if not src:
        return np.zeros(0, dtype=_I64), np.zeros(0, dtype=_I64)
    return np.concatenate(src).astype(_I64), np.concatenate(dst)


def hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, queries):
    """Discover and solve every state reachable from ``queries`` that the table does not hold (dense only).

    Returns the table ``(tkeys, tslot, skey, V, best, n)`` and the number of new states.  Discovery is
    breadth-first (see the module's note on ``skey``'s order).  A state's value reads only its successors,
    so the new states are solved in rounds: each round every new state whose new successors are all solved
    (at most as many rounds as clock layers, often far fewer when most successors were known already).
    """
    nZ = int(Dm.nZ)
    n0 = n
    q = np.asarray(queries, dtype=_I64)
    q = q[~St.term_z[q % nZ]]
    frontier = unique_ints(q[np.isnan(V[q])])
    e_src, e_dst = [], []
    while frontier.size:
        V[frontier] = 0.0  # discovered; solved below before anything reads it
        skey = _append(skey, n, frontier)
        src, dst = _successors(Dm, Op, St, frontier)
        vd = V[dst]
        fresh = np.isnan(vd) | (vd == 0.0)  # may be this call's states (the others are sorted out below)
        e_src.append(frontier[src[fresh]])
        e_dst.append(dst[fresh])
        n += frontier.size
        succ = unique_ints(dst)
        frontier = succ[np.isnan(V[succ])]
    new = n - n0
    if new:
        _solve_new(Dm, Op, St, V, best, np.sort(skey[n0:n]), np.concatenate(e_src), np.concatenate(e_dst))
    return tkeys, tslot, skey, V, best, n, new


def _solve_new(Dm, Op, St, V, best, keys, e_src, e_dst):
    """Solve the new states ``keys`` (sorted) given the pairs (state, successor) that may be new."""
    N = keys.size
    pos = np.minimum(np.searchsorted(keys, e_dst), N - 1)
    inner = keys[pos] == e_dst
    dst = pos[inner]
    src = np.searchsorted(keys, e_src[inner])
    order = np.argsort(dst, kind="stable")
    src, dst = src[order], dst[order]
    waiting = np.bincount(src, minlength=N)
    done = np.zeros(N, dtype=bool)
    ready = np.flatnonzero(waiting == 0)
    while ready.size:
        layer = keys[ready]
        v, b, _q = _decide(Dm, Op, St, V, layer, int(Dm.NO), None)
        V[layer] = v
        best[layer] = b
        done[ready] = True
        lo, hi = np.searchsorted(dst, ready), np.searchsorted(dst, ready, side="right")
        owner, idx = _expand(lo, hi - lo)
        touched = src[idx]
        waiting -= np.bincount(touched, minlength=N)
        touched = unique_ints(touched)
        ready = touched[(waiting[touched] == 0) & ~done[touched]]
    if not done.all():  # a dependency cycle, which the clock rules out: solve what is left in clock order
        rest = keys[~done]
        clocks = (rest % int(Dm.nZ)) // int(Dm.zlayer)
        for ck in unique_ints(clocks)[::-1]:
            layer = rest[clocks == ck]
            v, b, _q = _decide(Dm, Op, St, V, layer, int(Dm.NO), None)
            V[layer] = v
            best[layer] = b


def hl_lookup(dense, tkeys, tslot, V, keys):
    """Indices of ``keys`` into ``V``/``best`` (-1 where unknown)."""
    keys = np.asarray(keys, dtype=_I64)
    return np.where(np.isnan(V[keys]), _I64(-1), keys)


def state_q(Dm, Op, St, dense, tkeys, tslot, V, best, key, Lz):
    """Q of every option (``0..NC-1``) and primitive action (``NC+a``) at a state the controller has
    prepared (:func:`ctrl_ensure`); NaN = not offered."""
    _v, _b, qa = _decide(Dm, Op, St, V, np.array([key], dtype=_I64), int(Dm.NC), Lz)
    return qa[0]


# ---------------------------------------------------------------- the controller on the flat model

def _steps(Dm, Op, St, keys, decs):
    """Flat steps of decisions ``decs`` at ``keys``: per step and outcome the successor (-1: the flat model
    ended), probability and whether the outcome occurs (probability > 0); per step the reward and flat action.

    The kernel's ``_step`` lists the occurring outcomes in order: the rows of ``ok`` in order.  All the steps
    at once (the options' and the primitive ones apart), each element by the kernel's integer and
    floating-point operations.
    """
    nZ, K, NC, n_out = int(Dm.nZ), int(Dm.K), int(Dm.NC), int(Dm.n_out)
    m = keys.size
    okey = np.full((m, n_out), -1, dtype=_I64)
    oprob = np.zeros((m, n_out))
    ok = np.zeros((m, n_out), dtype=bool)
    rew = np.zeros(m)
    act = np.zeros(m, dtype=_I64)
    z_all, c_all = keys % nZ, keys // nZ
    D = _digit_matrix(St, K, c_all)
    is_opt = decs < NC
    sel = np.flatnonzero(is_opt)
    if sel.size:
        _option_steps(Dm, Op, St, z_all[sel], c_all[sel], D[sel], decs[sel], sel, okey, oprob, ok, rew, act)
    sel = np.flatnonzero(~is_opt)
    if sel.size:
        _action_steps(Dm, St, z_all[sel], c_all[sel], D[sel], decs[sel] - NC, sel, okey, oprob, ok, rew, act)
    return okey, oprob, ok, rew, act


def _option_steps(Dm, Op, St, z, c, D, o, sel, okey, oprob, ok, rew, act) -> None:
    """:func:`_steps` of options ``o`` at ``(z, c)`` (digits ``D``) into rows ``sel``: an option's step is
    event-free, only its target's digit can change and only its target is paid."""
    nZ, K = int(Dm.nZ), int(Dm.K)
    t = Op.otarget[o]
    own = t >= 0 if K else np.zeros(o.size, dtype=bool)
    tt = np.maximum(t, 0) if K else np.zeros(o.size, dtype=_I64)
    rows = np.arange(o.size)
    y = np.where(own, D[rows, tt], 0)
    st = np.where(own, St.cstride[tt], 0) if K else np.zeros(o.size, dtype=_I64)
    g = Op.loff[o] + np.where(own, z * (St.ysize[tt] if K else 1) + y, z)
    a = Op.pol[g].astype(_I64)
    mine = own.any()
    for i in range(int(Dm.n_out)):
        p = St.pp[z, a, i, y]
        z2 = St.pz[z, a, i, y].astype(_I64)
        k2 = c * nZ + z2
        if mine:
            k2 = np.where(own, (c + (St.pg[z, a, i, tt, y].astype(_I64) - y) * st) * nZ + z2, k2)
        okey[sel, i] = np.where(St.term_z[z2], -1, k2)
        oprob[sel, i] = p
        ok[sel, i] = p > 0.0
    tr = np.zeros(o.size)
    if mine:
        r = St.rrow[z, a]
        tr = np.where(own & (r >= 0), St.rrv[np.maximum(r, 0), tt, y], 0.0)
    rew[sel] = St.r0[z, a] + tr
    act[sel] = a


def _action_steps(Dm, St, z, c, D, a, sel, okey, oprob, ok, rew, act) -> None:
    """:func:`_steps` of flat actions ``a`` at ``(z, c)`` (digits ``D``) into rows ``sel``."""
    nZ, K = int(Dm.nZ), int(Dm.K)
    rows = np.arange(a.size)
    j = St.owner[a]
    owned = j >= 0
    jj = np.maximum(j, 0)
    v = np.where(owned, D[rows, jj], 0)  # the owner's digit (the kernel's _action_v)
    touch = St.touch[z, a]
    shared = bool((touch & ~owned).any())
    for i in range(int(Dm.n_out)):
        p = St.pp[z, a, i, v]
        z2 = St.pz[z, a, i, v].astype(_I64)
        nxt = c
        if K:  # the kernel's _step_next: an owner's action changes only its digit, another any
            nxt = c + St.cstride[jj] * (St.pg[z, a, i, jj, v].astype(_I64) - v)
            if shared:
                other = np.zeros(a.size, dtype=_I64)
                for k in range(K):
                    other += St.cstride[k] * St.pg[z, a, i, k, D[:, k]].astype(_I64)
                nxt = np.where(owned, nxt, other)
            nxt = np.where(touch, nxt, c)
        okey[sel, i] = np.where(St.term_z[z2], -1, nxt * nZ + z2)
        oprob[sel, i] = p
        ok[sel, i] = p > 0.0
    rew[sel] = _step_reward(St, K, z, a, [D[:, k] for k in range(K)])
    act[sel] = a


def step(Dm, Op, St, key, b):
    """The flat step of decision ``b`` at ``key``: ``(keys, probabilities, reward, flat action)``."""
    okey, oprob, ok, rew, act = _steps(Dm, Op, St, np.array([key], dtype=_I64), np.array([b], dtype=_I64))
    return okey[0][ok[0]], oprob[0][ok[0]], float(rew[0]), int(act[0])


def ctrl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, keys, Lz):
    """Prepare the controller's decisions at ``keys``: solve the high level there, build the rows of the
    controller's own options (``NO..NC-1``) there, and solve the high level at their ends.

    The kernel solves at ``keys`` first, then at the ends it does not know yet; the rows do not depend on
    the values, so here one :func:`hl_ensure` takes both: the same closure, the same values.
    """
    keys = np.asarray(keys, dtype=_I64)
    NO, NC, nZ = int(Dm.NO), int(Dm.NC), int(Dm.nZ)
    if NC > NO:
        if Lz[0].size < int(Op.loff[-1]):
            Lz = (np.full(int(Op.loff[-1]), -1, dtype=np.int32),) + tuple(Lz[1:])
        live = keys[~St.term_z[keys % nZ]]
        z, c = live % nZ, live // nZ
        g, y, st, offered = _option_table(Op, St, z, _digit_matrix(St, int(Dm.K), c), NO, NC)
        s, o = np.nonzero(offered)
        g, y, st = g[s, o], y[s, o], st[o]
        missing = Lz[0][g] < 0
        if missing.any():
            Lz = _lz_build(Dm, Op, St, Lz, unique_ints(g[missing]))
        lrow, lptr = Lz[0], Lz[1]
        r = lrow[g]
        owner, idx = _expand(lptr[r], lptr[r + 1] - lptr[r])
        base = (c[s] - y * st)[owner]
        ends = (base + Lz[3][idx] * st[owner]) * nZ + Lz[2][idx]
        keys = np.concatenate([keys, ends])
    tkeys, tslot, skey, V, best, n, _new = hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, keys)
    return tkeys, tslot, skey, V, best, n, Lz


def all_steps(Dm, Op, St, keys):
    """Every flat action's step at the non-terminal ``keys``, as :func:`_steps` gives them, all actions at once
    (the same integer and floating-point operations element by element): ``avail`` (states, actions), the
    successors ``okey`` and probabilities ``oprob`` (states, actions, outcomes) and the rewards (states, actions)."""
    nZ = int(Dm.nZ)
    z, c = keys % nZ, keys // nZ
    avail, rew, ps, z2s, cs = _action_table(Dm, St, z, c, _digit_matrix(St, int(Dm.K), c))
    okey = np.stack([np.where(St.term_z[z2], -1, nxt * nZ + z2) for z2, nxt in zip(z2s, cs, strict=True)], axis=2)
    return avail, okey, np.stack(ps, axis=2), rew


def _step_successors(steps):
    """The successor keys (with repeats) of :func:`all_steps`'s steps that do not end the flat model, action by
    action (the states in order within each)."""
    if steps is None:
        return np.zeros(0, dtype=_I64)
    avail, okey, oprob, _rew = steps
    sel = avail.T
    k = okey.transpose(1, 0, 2)[sel]
    p = oprob.transpose(1, 0, 2)[sel]
    return k[(p > 0.0) & (k >= 0)]


def _greedy_values(Dm, V, steps):
    """``r + gamma * sum p V(s')`` of every flat action at each state by the high level's values
    (``(states, actions)``, -inf where not available), summed over the outcomes in order as the kernel's
    ``_greedy_q``."""
    avail, okey, oprob, rew = steps
    acc = np.zeros(avail.shape)
    for i in range(okey.shape[2]):
        use = avail & (oprob[:, :, i] > 0.0) & (okey[:, :, i] >= 0)
        acc = acc + np.where(use, oprob[:, :, i] * V[np.where(use, okey[:, :, i], 0)], 0.0)
    return np.where(avail, rew + Dm.gamma * acc, -np.inf)


def _ctrl_decide(Dm, Op, St, V, keys, z, D, Lz, steps):
    """:func:`_decide` over all options at the controller's non-terminal ``keys`` (telemetry ``z``, digits
    ``D``): ``(best, Q)``.  With the flat actions' steps ``steps`` at hand the primitive steps' Q come from them
    (:func:`_prims_q`'s operations on the same numbers) instead of another table of the flat step."""
    if steps is None:
        _v, b, qa = _decide(Dm, Op, St, V, keys, int(Dm.NC), Lz)
        return b, qa
    NC, nZ, m = int(Dm.NC), int(Dm.nZ), keys.size
    qa = np.full((m, NC + int(Dm.n_actions)), np.nan)
    _options_q(Dm, Op, St, V, z, keys // nZ, D, NC, qa, Lz)
    p = np.flatnonzero(St.prim[z])
    if p.size:
        avail, okey, oprob, rew = (x[p] for x in steps)
        ok = St.pact[z[p]] & avail
        acc = np.zeros(ok.shape)
        for i in range(okey.shape[2]):  # outcomes in order
            use = ok & (oprob[:, :, i] > 0.0) & (okey[:, :, i] >= 0)
            acc = np.where(use, acc + oprob[:, :, i] * V[np.where(use, okey[:, :, i], 0)], acc)
        qa[p, NC:] = np.where(ok, rew + Dm.gamma * acc, np.nan)
    # The kernel's scan (``q > best`` from -inf) keeps the first column that attains the maximum.
    q = np.where(np.isnan(qa), -np.inf, qa)
    top = q.max(axis=1, initial=-np.inf)
    bi = np.argmax(q == top[:, None], axis=1) if q.shape[1] else np.zeros(m, dtype=_I64)
    return np.where(top > -np.inf, bi, -1).astype(_I64), qa


def _ctrl_candidates(Dm, Op, St, V, keys, Lz, steps):
    """The controller's candidates at ``keys`` (prepared, with their flat actions' steps ``steps``): per
    candidate its state (index into ``keys``), rank among its state's candidates and decision, in the
    kernel's order — the best by the high level's values (all options); the next actions of the
    ``Dm.n_alt`` next best options by value whose next action is not a candidate yet; at an event state
    where the best is an option every available primitive step; then, with ``Dm.ties``, every other flat
    action whose one-step value by the high level's values is at least the best's action's (to ``TIE_TOLERANCE``);
    with ``Dm.lookahead`` the first flat action whose one-step value is strictly the largest, above the best's
    action's (to the same tolerance), unless already a candidate.

    (The kernel steps nothing where nothing at all is offered: no candidate, value 0.0 and decision -1.)
    """
    NC, nZ, A = int(Dm.NC), int(Dm.nZ), int(Dm.n_actions)
    m = keys.size
    z = keys % nZ
    D = _digit_matrix(St, int(Dm.K), keys // nZ)
    b, qa = _ctrl_decide(Dm, Op, St, V, keys, z, D, Lz, steps)
    has = b >= 0
    rows = np.arange(m)
    parts = []  # (states, decisions) in the order their candidates rank
    rank = np.zeros(m, dtype=_I64)

    def add(s, d):
        parts.append((s, rank[s].copy(), d))
        rank[s] += 1

    hs = np.flatnonzero(has)
    add(hs, b[hs])
    seen = np.zeros((m, A), dtype=bool)
    if NC:
        g, _y, _st, _off = _option_table(Op, St, z, D, 0, NC)
        opt_act = Op.pol[g].astype(_I64)
    else:
        opt_act = np.zeros((m, 0), dtype=_I64)
    is_opt = has & (b < NC)
    ab = np.where(is_opt, opt_act[rows, np.clip(b, 0, max(NC - 1, 0))] if NC else 0, b - NC)
    seen[hs, ab[hs]] = True
    Q = qa[:, :NC]
    used = np.zeros((m, NC), dtype=bool)
    used[rows[is_opt], b[is_opt]] = True
    extra = np.zeros(m, dtype=_I64)
    s = hs if NC and int(Dm.n_alt) > 0 else hs[:0]  # the states still looking for alternatives
    offered = ~np.isnan(Q)
    while s.size:  # one alternative per state and round, on the states still looking only
        el = ~used[s] & offered[s]
        more = el.any(axis=1)
        s, el = s[more], el[more]
        if not s.size:
            break
        qs = np.where(el, Q[s], -np.inf)
        bo = np.argmax(el & (qs == qs.max(axis=1)[:, None]), axis=1)  # the first best, as the kernel's scan
        used[s, bo] = True
        a_o = opt_act[s, bo]
        new = ~seen[s, a_o]
        s2, bo2 = s[new], bo[new]
        seen[s2, a_o[new]] = True
        add(s2, bo2.astype(_I64))
        extra[s2] += 1
        s = s[extra[s] < int(Dm.n_alt)]
    event = is_opt & St.prim[z]
    prim = event[:, None] & ~np.isnan(qa[:, NC:])
    _add_actions(prim, NC, parts, rank)  # every offered primitive step, in action order
    seen |= prim
    if Dm.ties or Dm.lookahead:
        _greedy_candidates(Dm, V, steps, has, ab, seen, add, parts, rank)
    state = np.concatenate([p[0] for p in parts])
    ranks = np.concatenate([p[1] for p in parts])
    decs = np.concatenate([p[2] for p in parts]).astype(_I64)
    srt = np.lexsort((ranks, state))
    return state[srt], ranks[srt], decs[srt]


def _add_actions(take, NC, parts, rank) -> None:
    """Add flat action ``a`` as a candidate at every state ``s`` where ``take[s, a]``, each state's actions in
    action order after its candidates so far (as one ``add`` per action in turn would rank them)."""
    s, a = np.nonzero(take)  # state-major, each state's actions in order
    if not s.size:
        return
    first = np.searchsorted(s, s)  # each state's first entry
    r = rank[s] + (np.arange(s.size) - first)
    parts.append((s, r, (NC + a).astype(_I64)))
    rank += np.bincount(s, minlength=rank.size)


def _greedy_candidates(Dm, V, steps, has, ab, seen, add, parts, rank) -> None:
    """The candidates :func:`_ctrl_candidates` adds by the one-step values on the high level's values (``ab``:
    the best's flat action, ``seen``: the flat actions already candidates): with ``Dm.ties`` every other action
    at least as good, then with ``Dm.lookahead`` the first strictly largest above it unless already one."""
    NC, A, m = int(Dm.NC), int(Dm.n_actions), has.size
    rows = np.arange(m)
    gv = _greedy_values(Dm, V, steps)
    gb = gv[rows, np.maximum(ab, 0)]
    tol = TIE_TOLERANCE * np.maximum(1.0, np.abs(gb))
    if Dm.ties:
        tied = has[:, None] & ~seen & (gv >= (gb - tol)[:, None])
        _add_actions(tied, NC, parts, rank)
        seen |= tied
    if Dm.lookahead and A:
        above = np.where(gv > (gb + tol)[:, None], gv, -np.inf)
        ga = np.argmax(above, axis=1)  # the first largest, as the kernel's scan
        s = np.flatnonzero(has & (above[rows, ga] > -np.inf) & ~seen[rows, ga])
        if s.size:
            add(s, NC + ga[s].astype(_I64))


def ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, starts):
    """Exact expected return and decision of the controller from each of ``starts`` (memoised in the memo).

    As the kernel: forward, one generation of newly visited states at a time (prepare them in the high
    level, decide, list the candidates and step them), then backward one clock layer at a time, the latest
    first: a state's value is its first candidate's ``r + gamma * sum p W(s')`` unless a later candidate's
    is strictly larger.
    """
    nZ, zlayer, gamma = int(Dm.nZ), int(Dm.zlayer), Dm.gamma
    starts = np.asarray(starts, dtype=_I64)
    live = ~St.term_z[starts % nZ]
    q = starts[live]
    frontier = unique_ints(q[np.isnan(mval[q])])
    gens = []
    while frontier.size:
        mval[frontier] = np.inf  # visited, not evaluated yet
        mn += frontier.size
        tkeys, tslot, skey, V, best, n, Lz = ctrl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n,
                                                         frontier, Lz)
        steps = all_steps(Dm, Op, St, frontier) if Dm.ties or Dm.lookahead else None
        succ = _step_successors(steps)
        if succ.size:  # the one-step values of every flat action read the high level there
            tkeys, tslot, skey, V, best, n, _new = hl_ensure(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, succ)
        cs, cr, cd = _ctrl_candidates(Dm, Op, St, V, frontier, Lz, steps)
        okey, oprob, ok, rew, _act = _steps(Dm, Op, St, frontier[cs], cd)
        gens.append((frontier, cs, cr, cd, okey, oprob, ok, rew))
        nxt = okey[ok & (okey >= 0)]
        nxt = unique_ints(nxt)
        frontier = nxt[np.isnan(mval[nxt])]
    if gens:
        _ctrl_backward(gamma, nZ, zlayer, mval, mdec, gens)
    out = np.zeros(starts.size)
    out[live] = mval[q]
    return tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, out


def _ctrl_backward(gamma, nZ, zlayer, mval, mdec, gens):
    """The controller's values and decisions of the visited states (``gens``, from :func:`ctrl_values`)."""
    offs = np.cumsum([0] + [g[0].size for g in gens])
    keys = np.concatenate([g[0] for g in gens])
    cs = np.concatenate([g[1] + off for g, off in zip(gens, offs[:-1], strict=True)])
    cr = np.concatenate([g[2] for g in gens])
    cd = np.concatenate([g[3] for g in gens])
    okey = np.concatenate([g[4] for g in gens])
    oprob = np.concatenate([g[5] for g in gens])
    use = np.concatenate([g[6] for g in gens]) & (okey >= 0)
    rew = np.concatenate([g[7] for g in gens])
    n_out = okey.shape[1]
    clock = (keys % nZ) // zlayer
    cclock = clock[cs]
    bv = np.zeros(keys.size)
    bd = np.full(keys.size, -1, dtype=_I64)
    for ck in unique_ints(clock)[::-1]:
        cand = np.flatnonzero(cclock == ck)
        u = use[cand]
        ent = np.flatnonzero(u.reshape(-1))  # candidate-major, outcomes in order
        owner = ent // n_out
        k2 = okey[cand].reshape(-1)[ent]
        acc = np.bincount(owner, weights=oprob[cand].reshape(-1)[ent] * mval[k2], minlength=cand.size)
        v = rew[cand] + gamma * acc
        s, r, d = cs[cand], cr[cand], cd[cand]
        for rank in range(int(r.max(initial=-1)) + 1):
            at = np.flatnonzero(r == rank)
            si, vi = s[at], v[at]
            if rank:
                better = vi > bv[si]
                si, vi, at = si[better], vi[better], at[better]
            bv[si] = vi
            bd[si] = d[at]
        layer = np.flatnonzero(clock == ck)
        mval[keys[layer]] = np.where(bd[layer] >= 0, bv[layer], 0.0)  # read by the earlier layers
        mdec[keys[layer]] = bd[layer]


def ctrl_steps(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, keys):
    """The controller's decision at each of ``keys`` (see :func:`ctrl_values`, which it runs first).

    Returns the table, the memo, ``decision`` (``0..NC-1`` an option, ``NC+a`` a primitive step, -1 at
    terminal states) and the flat action.
    """
    keys = np.asarray(keys, dtype=_I64)
    res = ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, keys)
    tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, _out = res
    dec = np.full(keys.size, -1, dtype=_I64)
    act = np.full(keys.size, -1, dtype=_I64)
    live = np.flatnonzero(~St.term_z[keys % int(Dm.nZ)])
    b = mdec[keys[live]].astype(_I64)
    live, b = live[b >= 0], b[b >= 0]
    dec[live] = b
    NC = int(Dm.NC)
    a = b - NC
    opt = np.flatnonzero(b < NC)
    if opt.size:
        k = keys[live[opt]]
        z, c = k % int(Dm.nZ), k // int(Dm.nZ)
        dig = _digits(St, int(Dm.K), c)
        for o in unique_ints(b[opt]):
            at = np.flatnonzero(b[opt] == o)
            g, _y, _st = _gid(Op, St, [d[at] for d in dig], int(o), z[at])
            a[opt[at]] = Op.pol[g]
    act[live] = a
    return tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, dec, act


def ctrl_path(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, start, threshold,
              max_steps):
    """The controller's most likely path from ``start`` and the other likely outcomes on the way.

    Returns the table, the memo, then per step: state key, decision, flat action, reward, probability of
    the most likely outcome; the key the path ends in (-1: the flat model ended); and the alternatives
    ``(step, key, probability)`` with probability at least ``threshold`` that do not end the flat model.
    One path: a loop over its steps.
    """
    res = ctrl_values(Dm, Op, St, dense, tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz,
                      np.array([start], dtype=_I64))
    tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, _out = res
    path = most_likely_path(lambda key: int(mdec[key]), lambda key, b: step(Dm, Op, St, key, b),
                            lambda key: bool(St.term_z[key % int(Dm.nZ)]), start, threshold, max_steps)
    return (tkeys, tslot, skey, V, best, n, mkeys, mslot, mval, mdec, mn, Lz, *path)


def most_likely_path(decision_of, step_of, terminal, start: int, threshold: float, max_steps: int) -> tuple:
    """A controller's most likely path from ``start`` (``decision_of(key)``: its decision there, every state on
    the way already decided, < 0 where nothing is offered; ``step_of(key, decision)``: successors, probabilities,
    reward and flat action; ``terminal(key)``), as :func:`ctrl_path` returns it after the memo.  A loop over the
    path's steps."""
    keys, dec, act, rew, prob = [], [], [], [], []
    alt_step, alt_key, alt_p = [], [], []
    cur = int(start)
    while len(keys) < max_steps and cur >= 0 and not terminal(cur):
        b = decision_of(cur)
        if b < 0:
            break
        ks, ps, r, a = step_of(cur, b)
        j = int(np.argmax(ps))  # the first most likely outcome
        m = len(keys)
        keys.append(cur)
        dec.append(b)
        act.append(a)
        rew.append(r)
        prob.append(ps[j])
        for i in range(ks.size):
            if i != j and ps[i] >= threshold and ks[i] >= 0:
                alt_step.append(m)
                alt_key.append(ks[i])
                alt_p.append(ps[i])
        cur = int(ks[j])
    ints = [np.array(x, dtype=_I64) for x in (keys, dec, act)]
    return (*ints, np.array(rew, dtype=np.float64), np.array(prob, dtype=np.float64), cur,
            np.array(alt_step, dtype=_I64), np.array(alt_key, dtype=_I64), np.array(alt_p, dtype=np.float64))

# ---------------------------------------------------------------- saved tables and the graph

def hl_restore(dense, tkeys, tslot, skey, V, best, n, keys, vals, bests):
    """Put saved states (keys with their values and decisions) into a table (the first of repeated keys)."""
    keys = np.asarray(keys, dtype=_I64)
    _u, first = np.unique(keys, return_index=True)
    first = np.sort(first)
    first = first[np.isnan(V[keys[first]])]
    k = keys[first]
    skey = _append(skey, n, k)
    V[k] = vals[first]
    best[k] = bests[first]
    return tkeys, tslot, skey, V, best, n + k.size


def memo_restore(dense, mkeys, mslot, mval, mdec, mn, keys, vals, decs):
    """Put saved controller values and decisions into a memo (the first of repeated keys)."""
    keys = np.asarray(keys, dtype=_I64)
    _u, first = np.unique(keys, return_index=True)
    first = np.sort(first)
    first = first[np.isnan(mval[keys[first]])]
    k = keys[first]
    mval[k] = vals[first]
    mdec[k] = decs[first]
    return mkeys, mslot, mval, mdec, mn + k.size


def memo_items(dense, mkeys, mslot, mval, mdec, mn, candidates):
    """The memoised ``(keys, values, decisions)`` among ``candidates`` (dense memos are indexed by key)."""
    candidates = np.asarray(candidates, dtype=_I64)
    k = candidates[np.isfinite(mval[candidates])]
    return k, mval[k].copy(), mdec[k].astype(np.int32)


def hl_edges(Dm, Op, St, dense, tkeys, tslot, V, best, keys):
    """Every offered action of every state in ``keys`` (all solved): rows ``(state, action)`` with their reward,
    and the successors ``(row, next key, weight)`` (weights ``P * gamma^tau``; ends of the flat model left out).

    Actions are the high level's options ``0..NO-1`` and primitive steps ``NC + a``; rows state by state,
    options first.
    """
    nZ, K, NO, NC, nA = int(Dm.nZ), int(Dm.K), int(Dm.NO), int(Dm.NC), int(Dm.n_actions)
    keys = np.asarray(keys, dtype=_I64)
    si = np.flatnonzero(~St.term_z[keys % nZ])
    k = keys[si]
    z, c = k % nZ, k // nZ
    dig = _digits(St, K, c)
    m = k.size
    offered = np.zeros((m, NO + nA), dtype=bool)
    reward = np.zeros((m, NO + nA))
    gids = []
    for o in range(NO):
        g, y, st = _gid(Op, St, dig, o, z)
        offered[:, o] = _offered(Op, dig, o, g)
        sel = np.flatnonzero(offered[:, o])
        reward[sel, o] = Op.Ropt[_rows(Op, g[sel])]
        gids.append((g, y, st))
    prim = St.prim[z]
    for a in range(nA):
        v = _action_v(St, dig, a, m)
        offered[:, NO + a] = prim & St.pact[z, a] & St.avail[z, a, v]
    rs_loc, col = np.nonzero(offered)  # state by state, options then primitive steps
    nr = rs_loc.size
    row_id = np.full((m, NO + nA), -1, dtype=_I64)
    row_id[rs_loc, col] = np.arange(nr, dtype=_I64)
    e_row, e_key, e_w = [], [], []
    for o in range(NO):
        g, y, st = gids[o]
        sel = np.flatnonzero(offered[:, o])
        gs = _rows(Op, g[sel])
        owner, idx = _expand(Op.Eptr[gs], Op.Eptr[gs + 1] - Op.Eptr[gs])
        base = (c[sel] - y[sel] * st)[owner]
        e_row.append(row_id[sel, o][owner])
        e_key.append((base + Op.Ey[idx].astype(_I64) * st) * nZ + Op.Ez[idx])
        e_w.append(Op.Ew[idx])
    ps, pa = np.nonzero(offered[:, NO:])
    if ps.size:
        okey, oprob, ok, rew, _act = _steps(Dm, Op, St, k[ps], NC + pa)
        reward[ps, NO + pa] = rew
        use = ok & (okey >= 0)
        cand, out = np.nonzero(use)
        e_row.append(row_id[ps, NO + pa][cand])
        e_key.append(okey[cand, out])
        e_w.append(Dm.gamma * oprob[cand, out])
    es = np.concatenate(e_row) if e_row else np.zeros(0, dtype=_I64)
    srt = np.argsort(es, kind="stable")
    ek = np.concatenate(e_key)[srt] if e_key else np.zeros(0, dtype=_I64)
    ew = np.concatenate(e_w)[srt] if e_w else np.zeros(0)
    ra = np.where(col < NO, col, NC + col - NO).astype(_I64)
    return (si[rs_loc].astype(_I64), ra, reward[rs_loc, col].copy(), es[srt].astype(_I64), ek.astype(_I64),
            ew.astype(np.float64))
