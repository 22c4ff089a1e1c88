"""numpy engine, low-level side: the flat step, the low levels' solves and the option models
(the functions of the same names in :mod:`.kernels`; see :mod:`.engines`).

Same arguments, same in-place writes and the same floating-point operations in the same order as the
numba kernels, so the results agree to the last bit: a sum over outcomes is accumulated one outcome at a
time from 0.0 (never ``np.sum``, which sums pairwise), skipped terms are left out rather than added as
0.0, ties go to the first action (strict ``>`` from ``-inf``).  The kernels' loops over states become one
vectorised step per clock layer: the clock increases on every non-terminal transition, so a layer's
states read only later layers.
"""

from __future__ import annotations

import numpy as np

from .layout import unique_ints

__all__ = ["fill_step", "add_term", "step_events", "low_solve", "low_solve_exits", "low_reach", "low_levels",
           "low_levels_exits", "levels_at_once", "option_stops", "option_stops_of", "option_model", "option_models"]

#: Elements of the largest temporary of a chunked elementwise pass (bounds the working memory).
_CHUNK_ELEMS = 1 << 22
#: (state, action, outcome) elements of a block of clock layers in the low levels' solves (~40 bytes each
#: while the block is set up: several low levels are solved at once on the thread pool).
_BLOCK_ELEMS = 1 << 20
#: Live slots decoded at a time by :func:`fill_step` (its int64 temporaries then stay below glibc's first
#: mmap threshold, 128 KB: a larger block is mapped, and faults in, anew each time).
_FILL_PIECE = 1 << 13
#: Low-level states of a chunk of :func:`option_stops`.
_STATES_CHUNK = 1 << 18
#: States of a chunk of :func:`option_stops_of` (several options): its dozen temporaries then stay in the
#: caches and below glibc's first mmap threshold (128 KB: larger blocks are mapped, and fault in, anew every time).
_STOPS_CHUNK = 1 << 13


def _layers(F):
    """``(lo, hi)`` telemetry ranges of the clock layers, last layer first (the order successors need)."""
    nZ, zl = int(F.nZ), int(F.zlayer)
    return [(lo, min(lo + zl, nZ)) for lo in range(((nZ - 1) // zl) * zl, -1, -zl)] if nZ else []


# ---------------------------------------------------------------- building the flat step

def _digits(cols, specs):
    """``{(stride, size): (cols // stride) % size}`` for each digit spec: strides ascending, each quotient read
    off the last one's where the radices chain (``stride == last stride * last size``, and
    ``(c // f) // s == c // (f * s)`` exactly); ``q % s`` as ``q - (q // s) * s`` (also exact): numpy divides
    by a scalar fast, its ``%`` and ``divmod`` are several times slower."""
    out, quot, at = {}, None, None
    for fs, sz in sorted(set(specs)):
        q = quot if at == fs else cols // fs
        quot = q // sz
        out[fs, sz] = q - quot * sz
        at = fs * sz
    return out


def fill_step(cols, prob, V, z0, tel_fs, tel_sz, tel_zs, trk_ptr, trk_fs, trk_sz, trk_mul, owner, ysize, pz, pg, pp,
              cleared=False):
    """Decode one chunk of flat successor codes into ``pz``/``pg``/``pp`` (see :func:`.kernels.fill_step`).

    Returns the first ``(row, action, outcome, target)`` in the kernel's loop order where a target's own
    action changes another target's tracking, or ``(-1, -1, -1, -1)``.

    Only the live slots (``prob > 0``, or NaN) are decoded: on a sparse model most are not, and they get
    the kernel's constants (``0``, ``0``, the digit ``v``) by whole-slice writes (``cleared``: ``pp`` and
    ``pz`` hold zeros there already).
    """
    R, A, O = cols.shape
    K = trk_ptr.size - 1
    V = int(V)
    n = R // V
    sl = slice(z0, z0 + n)
    if not cleared:
        pp[sl] = 0.0
        pz[sl] = 0
    # every digit v (a row of a z's digits broadcast: numpy's broadcast over a short last axis is slow)
    pg[sl].reshape(n, -1)[:] = np.tile(np.arange(V, dtype=pg.dtype), A * O * K)
    # the live slots in the kernel's loop order (row zi * V + v, action, outcome)
    live = np.flatnonzero(~(prob <= 0.0))  # flat index into (R, A, O); NaN counts as live, as in the kernel
    specs = sorted(set([(int(f), int(z)) for f, z in zip(tel_fs, tel_sz, strict=True)]
                       + [(int(f), int(z)) for f, z in zip(trk_fs, trk_sz, strict=True)]))
    bad = None
    for p0 in range(0, live.size, _FILL_PIECE):  # pieces: their dozens of temporaries stay small
        src = live[p0:p0 + _FILL_PIECE]
        r = src // (A * O)
        ai = src - r * (A * O)  # a * O + i
        zi = r // V
        v = r - zi * V
        at = (zi * (A * O) + ai) * V + v  # flat index into the step's (n, A, O, V)
        c = cols.reshape(-1)[src].astype(np.int64)  # any integer dtype
        _flat(pp[sl])[at] = prob.reshape(-1)[src]
        digit = _digits(c, specs)
        _flat(pz[sl])[at] = _number(digit, tel_fs, tel_sz, tel_zs, 0, tel_fs.size, c.shape)
        a = ai // O
        own_a = owner[a]
        owned = own_a >= 0
        pgv = _flat(pg[sl])
        at_k = (at - v) * K + v  # flat index of target 0's digit in the step's (n, A, O, K, V)
        for j in range(K):
            yj = _number(digit, trk_fs, trk_sz, trk_mul, int(trk_ptr[j]), int(trk_ptr[j + 1]), c.shape)
            other = owned & (own_a != j)  # an own action of another target: leaves j's digit alone
            wrong = other & (v < ysize[j]) & (yj != v)
            hit = np.flatnonzero(wrong)
            if hit.size:
                h = int(hit[0])
                cand = (int(r[h]), int(a[h]), int(ai[h] % O), j)
                if bad is None or cand[:3] < bad[:3]:  # loop order (row, action, outcome, target)
                    bad = cand
            pgv[at_k + j * V] = np.where(other, v, yj)  # where left alone: the digit v, as every slot holds already
    return bad if bad is not None else (-1, -1, -1, -1)


def _number(digit, fs, sz, mul, q0, q1, shape):
    """``sum(digit[fs[q], sz[q]] * mul[q] for q in q0..q1-1)`` (int64; zeros where there is none)."""
    if q1 <= q0:
        return np.zeros(shape, dtype=np.int64)
    out = digit[int(fs[q0]), int(sz[q0])] * mul[q0]
    for q in range(q0 + 1, q1):
        out += digit[int(fs[q]), int(sz[q])] * mul[q]
    return out


def add_term(val, avail, V, a, j, is_obst, owner, ysize, r0, z0, rr):
    """Add one reward term's values for flat action ``a`` to ``r0`` or target ``j``'s ``rr`` (see
    :func:`.kernels.add_term`); returns the first row where a target's own action pays another target, or -1."""
    V = int(V)
    n = val.size // V
    av = avail[:n * V, a].reshape(n, V)
    if is_obst:
        has = av.any(axis=1)
        zi = np.flatnonzero(has)
        first = np.argmax(av, axis=1)[zi]  # the first digit where the action is available
        r0[z0 + zi, a] += val[zi * V + first]
        return -1
    x = val[:n * V].reshape(n, V)
    paid = av & (x != 0.0)
    if owner[a] >= 0 and owner[a] != j:
        wrong = paid & (np.arange(V) < ysize[j])[None, :]
        hit = np.flatnonzero(wrong.reshape(-1))
        return int(hit[0]) if hit.size else -1
    zi, vi = np.nonzero(paid)
    rr[zi, a, j, vi] += x[zi, vi]
    return -1


def _any_last(x):
    """``x.any(axis=-1)`` of a C-contiguous bool array; a short last axis is read as one integer of its bytes
    (numpy's reductions over a short last axis are slow)."""
    width = x.shape[-1]
    if width in (1, 2, 4, 8) and x.flags.c_contiguous:
        return x.view(np.dtype(f"u{width}"))[..., 0] != 0
    return x.any(axis=-1)


def step_events(pp, avail, pg, ysize, owner, rrow, rrv, ev, touch):
    """``ev[j, z, a]`` and ``touch[z, a]`` (see :func:`.kernels.step_events`), read off the live slots
    (``pp > 0``) only: on a sparse model most are not."""
    nZ, A, O, V = pp.shape
    K = ysize.size
    if K == 0:
        touch[:] = False
        return
    counted = np.arange(V)[None, :] < ysize[:, None]  # (K, V): the kernel reads target j's digits below ysize[j]
    e = np.zeros((nZ * A, K), dtype=bool)  # (z * A + a, j)
    live = np.flatnonzero(_flat(pp) > 0.0)  # ((z * A + a) * O + i) * V + v
    zao = live // V
    v = live - zao * V
    za = zao // O
    on = _flat(avail)[za * V + v]
    zao, v, za = zao[on], v[on], za[on]
    at = zao * (K * V) + v  # target 0's digit in pg
    pgf = _flat(pg)
    for j in range(K):
        moved = pgf[at + j * V] != v
        moved &= v < ysize[j]
        e[za[moved], j] = True
    rows = _flat(rrow)
    hit = np.flatnonzero(rows >= 0)  # few (z, a) pay a target: read only those
    if hit.size:
        paid = (rrv[rows[hit]] != 0.0) & avail.reshape(nZ * A, V)[hit][:, None, :] & counted
        e[hit] |= _any_last(np.ascontiguousarray(paid))
    touch[...] = _any_last(e).reshape(nZ, A)
    e &= np.tile(owner < 0, nZ)[:, None]  # only shared actions are events of a target
    ev |= e.T.reshape(K, nZ, A)


# ---------------------------------------------------------------- low levels on the flat step

def _blocks(F, per_z):
    """Runs of whole clock layers, last first, of at most ~:data:`_BLOCK_ELEMS` elements (``per_z`` per
    telemetry state): ``(lo, hi, layers)``, the layers (each ``(lo, hi)``) last first."""
    out, cur = [], []
    limit = max(1, _BLOCK_ELEMS // max(1, per_z))
    for lo, hi in _layers(F):
        if cur and cur[0][1] - lo > limit:
            out.append((cur[-1][0], cur[0][1], cur))
            cur = []
        cur.append((lo, hi))
    if cur:
        out.append((cur[-1][0], cur[0][1], cur))
    return out


def _flat(x):
    return x.reshape(-1)  # a view: the flat step's arrays are C-contiguous


#: Share of a block's (state, action) pairs that must be available for :class:`_Dense` (every pair, laid out
#: action-major); below it :class:`_Sparse` (the available pairs only) is faster.
_DENSE_SHARE = 0.5


def _pairs(F, blo, bhi, Y, allowed, skip=None):
    """``(nz, Y, A)``: the (state, action) pairs of telemetry ``blo..bhi-1`` the kernels look at (the action
    belongs to the low level and is available, the flat model goes on, the state is not ``skip``)."""
    ok = F.avail[blo:bhi, :, :Y] & allowed[None, :, None] & ~F.term_z[blo:bhi, None, None]
    ok = ok.transpose(0, 2, 1)
    if skip is not None:
        ok = ok & ~skip.reshape(bhi - blo, Y, 1)
    return ok


class _Sparse:
    """The pairs of a block as a list in the kernels' order (states ascending, then actions), each outcome ``i``
    in ``(O, n)`` arrays: ``p0`` the probability where the kernel counts the outcome (``p > 0`` and the flat
    model goes on) else 0.0, ``l2`` the next local state there else ``S`` (a slot holding 0); ``r`` the
    reward ``r0 + treward`` as the kernels add them, ``ev`` each state's own events (``events=True``)."""

    def __init__(self, F, blo, bhi, t, Y, ok, events=False):
        A, O, V, K = int(F.n_actions), int(F.n_out), F.pp.shape[3], F.pg.shape[3]
        S = int(F.nZ) * Y
        self._blo, self._Y = blo, Y
        zi, y, self.a = np.nonzero(ok)  # no divisions: numpy's integer // and % are slow
        self.st = zi * Y + y
        za = (blo + zi) * A + self.a
        n = y.size
        self.p0, self.l2 = np.empty((O, n)), np.empty((O, n), dtype=np.int64)
        moved = np.zeros(n, dtype=bool)
        for i in range(O):
            zai = (za * O + i) * V + y
            p = _flat(F.pp)[zai]
            z2 = _flat(F.pz)[zai].astype(np.int64)
            on = (p > 0.0) & ~F.term_z[z2]
            if t >= 0:
                y2 = _flat(F.pg)[((za * O + i) * K + t) * V + y]
                if events:
                    moved |= (p > 0.0) & (y2 != y)
                z2 = z2 * Y + y2
            self.p0[i] = np.where(on, p, 0.0)
            self.l2[i] = np.where(on, z2, S)
        rows = _flat(F.rrow)[za] if t >= 0 else None
        hit = np.flatnonzero(rows >= 0) if t >= 0 else None  # few (z, a) pay a target: read only those
        if events:
            e = (F.owner[self.a] == t) | moved
            if t >= 0:
                e[hit] |= F.rrv[rows[hit], t, y[hit]] != 0.0
            self.ev = np.zeros((bhi - blo) * Y, dtype=bool)
            self.ev[self.st[e]] = True
            return
        tr = np.zeros(n)
        if t >= 0:
            tr[hit] = F.rrv[rows[hit], t, y[hit]]
        with np.errstate(all="ignore"):
            self.r = _flat(F.r0)[za] + tr

    def _bounds(self, lo, hi):
        e0, e1 = np.searchsorted(self.st, [(lo - self._blo) * self._Y, (hi - self._blo) * self._Y])
        return int(e0), int(e1)

    def best(self, Vx, lo, hi, gamma):
        """The kernels' decision ``(action, value)`` ``(nl, M)`` of each state of telemetry ``lo..hi-1``."""
        e0, e1 = self._bounds(lo, hi)
        acc = np.zeros((e1 - e0, Vx.shape[1]))
        with np.errstate(all="ignore"):
            for i in range(self.p0.shape[0]):
                acc += self.p0[i, e0:e1, None] * Vx[self.l2[i, e0:e1]]
            q = self.r[e0:e1, None] + gamma * acc
        base = (lo - self._blo) * self._Y
        return _first_best(q, self.a[e0:e1], self.st[e0:e1] - base, (hi - lo) * self._Y)

    def reach(self, rx, lo, hi):
        """Whether some pair of each state of telemetry ``lo..hi-1`` leads to a state in ``rx``."""
        e0, e1 = self._bounds(lo, hi)
        base = (lo - self._blo) * self._Y
        out = np.zeros((hi - lo) * self._Y, dtype=bool)
        out[self.st[e0:e1][rx[self.l2[:, e0:e1]].any(axis=0)] - base] = True
        return out


def _first_best(q, a, seg, nseg):
    """The kernels' choice per state among its pairs (``q`` ``(n, M)``, action ``a``, state ``seg`` ascending
    in ``0..nseg-1``): the first action with the largest ``q`` (strict ``>`` from ``-inf``: NaN never
    chosen), and its value; ``(-1, 0.0)`` where there is none."""
    n = q.shape[0]
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]]) if n else np.zeros(0, dtype=np.int64)
    return _first_best_of(q, a, starts, np.diff(np.r_[starts, n]), seg[starts], nseg)


def _action_major(x):
    """``(nz, A, O, Y)`` -> ``(A, O, nz * Y)``: the per-layer steps then work on contiguous runs of states."""
    nz, A, O, Y = x.shape
    return np.ascontiguousarray(x.transpose(1, 2, 0, 3)).reshape(A, O, nz * Y)


class _Dense:
    """Every pair of a block, action-major (``(A, O, nz * Y)``): :class:`_Sparse`'s arrays where most pairs
    are available (no gathers to build them), ``ok`` marking the pairs the kernels look at."""

    def __init__(self, F, blo, bhi, t, Y, ok, events=False):
        S = int(F.nZ) * Y
        zs = slice(blo, bhi)
        A = int(F.n_actions)
        self.ok = np.ascontiguousarray(ok.transpose(2, 0, 1)).reshape(A, -1)
        p = _action_major(F.pp[zs, :, :, :Y])
        z2 = _action_major(F.pz[zs, :, :, :Y]).astype(np.int64)
        on = (p > 0.0) & ~F.term_z[z2]
        if t >= 0:
            y2 = _action_major(F.pg[zs, :, :, t, :Y])
            z2 *= Y
            z2 += y2
        self.l2 = np.where(on & self.ok[:, None, :], z2, S)
        rows = F.rrow[zs].T  # (A, nz)
        tr = np.zeros(rows.shape + (Y,))
        if t >= 0:
            hit = rows >= 0
            tr[hit] = F.rrv[rows[hit], t, :Y]
        tr = tr.reshape(A, -1)
        self._blo, self._Y = blo, Y
        if events:
            digit = np.tile(np.arange(Y), bhi - blo)
            moved = ((p > 0.0) & (y2 != digit)).any(axis=1) if t >= 0 else False
            self.ev = (self.ok & ((F.owner == t)[:, None] | (tr != 0.0) | moved)).any(axis=0)
            return
        self.p0 = np.where(on, p, 0.0)
        with np.errstate(all="ignore"):
            self.r = np.repeat(F.r0[zs].T, Y, axis=1) + tr

    def best(self, Vx, lo, hi, gamma):
        ls = slice((lo - self._blo) * self._Y, (hi - self._blo) * self._Y)
        A, O = self.p0.shape[:2]
        acc = np.zeros((A, ls.stop - ls.start, Vx.shape[1]))
        with np.errstate(all="ignore"):
            for i in range(O):
                acc += self.p0[:, i, ls, None] * Vx[self.l2[:, i, ls]]
            q = self.r[:, ls, None] + gamma * acc
        bv = np.full(q.shape[1:], -np.inf)
        bi = np.full(q.shape[1:], -1, dtype=np.int64)
        for a in range(A):  # first maximum, strict >: the kernels' loop
            better = q[a] > bv
            better &= self.ok[a, ls, None]
            np.copyto(bv, q[a], where=better)
            np.copyto(bi, a, where=better)
        return bi, np.where(bi >= 0, bv, 0.0)

    def reach(self, rx, lo, hi):
        ls = slice((lo - self._blo) * self._Y, (hi - self._blo) * self._Y)
        A, O = self.l2.shape[:2]
        return rx[self.l2[:, :, ls]].reshape(A * O, -1).any(axis=0)


def _block_pairs(F, blo, bhi, t, Y, allowed, skip=None, events=False):
    ok = _pairs(F, blo, bhi, Y, allowed, skip)
    kind = _Dense if np.count_nonzero(ok) >= _DENSE_SHARE * ok.size else _Sparse
    return kind(F, blo, bhi, t, Y, ok, events)


def _backward(F, t, Y, allowed, H, reach, gamma, V, pol):
    """Backward induction for the exit values ``H`` (``(nZ, M)``; None: no exit) — the core of
    :func:`low_solve` and :func:`low_solve_exits`."""
    Y = int(Y)
    S = int(F.nZ) * Y
    A, O = int(F.n_actions), int(F.n_out)
    M = 1 if H is None else H.shape[1]
    Vx = np.zeros((S + 1, M))  # Vx[S] = 0.0: the skipped outcomes' slot
    for blo, bhi, layers in _blocks(F, A * O * Y * M):
        skip = None if H is None else ~reach[blo * Y:bhi * Y]
        pairs = _block_pairs(F, blo, bhi, t, Y, allowed, skip)
        for lo, hi in layers:
            bi, val = pairs.best(Vx, lo, hi, gamma)
            if H is not None:  # where nothing of the target is left the leg ends, worth the exit value
                out = skip[(lo - blo) * Y:(hi - blo) * Y] & ~np.repeat(F.term_z[lo:hi], Y)
                val[out] = np.repeat(H[lo:hi], Y, axis=0)[out]
                bi[out] = -1
            Vx[lo * Y:hi * Y] = val
            pol[lo * Y:hi * Y] = bi if pol.ndim == 2 else bi[:, 0]
    V[:] = Vx[:S] if V.ndim == 2 else Vx[:S, 0]


def low_solve(F, t, Y, allowed, exit_h, use_exit, reach, gamma, V, pol):
    """Backward induction of target ``t``'s low level (``t < 0``: finish) on the flat step ``F`` (see
    :func:`.kernels.low_solve`), one clock layer at a time."""
    _backward(F, t, Y, allowed, exit_h[:, None] if use_exit else None, reach, gamma, V, pol)


def low_solve_exits(F, t, Y, allowed, H, reach, gamma, V, pol):
    """:func:`low_solve` for several exit values at once (``H[z, m]``; ``V``/``pol`` are ``(nZ * Y, M)``, see
    :func:`.kernels.low_solve_exits`)."""
    _backward(F, t, Y, allowed, H, reach, gamma, V, pol)


def low_reach(F, t, Y, allowed, own_event, reach):
    """``own_event[l]`` and ``reach[l]`` of target ``t``'s low level (see :func:`.kernels.low_reach`)."""
    Y = int(Y)
    S = int(F.nZ) * Y
    A, O = int(F.n_actions), int(F.n_out)
    rx = np.zeros(S + 1, dtype=bool)  # rx[S] = False: the skipped outcomes' slot
    for blo, bhi, layers in _blocks(F, A * O * Y):
        pairs = _block_pairs(F, blo, bhi, t, Y, allowed, events=True)
        own_event[blo * Y:bhi * Y] = pairs.ev
        for lo, hi in layers:
            base = (lo - blo) * Y
            rx[lo * Y:hi * Y] = pairs.ev[base:base + (hi - lo) * Y] | pairs.reach(rx, lo, hi)
    reach[:] = rx[:S]


# ---------------------------------------------------------------- options

def option_stops(F, t, Y, pol, reach, ev_count, stop):
    """Where an option following ``pol`` hands back control (see :func:`.kernels.option_stops`)."""
    option_stops_of(F, [int(t)], [int(Y)], np.array([0, int(F.nZ) * int(Y)], dtype=np.int64), pol, reach, ev_count,
                    stop, _STATES_CHUNK)


def option_stops_of(F, ts, Ys, loff, pol, reach, ev_count, stop, chunk=None):
    """:func:`option_stops` of several options at once (a small split's options cost mostly numpy's fixed cost per
    call, paid once for all): option ``o`` follows target ``ts[o]``'s low level (``Ys[o]`` digits, ``-1``: finish)
    on states ``loff[o]..loff[o + 1] - 1`` of ``pol``, ``reach`` (or ``reach[o]``, a list of each option's) and
    ``stop``, ``chunk`` states at a time (default :data:`_STOPS_CHUNK`)."""
    chunk = _STOPS_CHUNK if chunk is None else max(1, int(chunk))
    nZ, A = int(F.nZ), int(F.n_actions)
    O, V, K = int(F.n_out), F.pp.shape[3], F.pg.shape[3]
    loff = np.asarray(loff, dtype=np.int64)
    G = int(loff[-1])
    ts, Ys = np.asarray(ts, dtype=np.int64), np.asarray(Ys, dtype=np.int64)
    # each state's telemetry, digit and target, per option (no divisions: numpy's integer // and % are slow)
    zy = {int(Y): (np.repeat(np.arange(nZ), Y), np.tile(np.arange(Y), nZ)) for Y in unique_ints(Ys)}
    for lo in range(0, G, chunk):
        hi = min(G, lo + chunk)
        o0, o1 = np.searchsorted(loff, [lo, hi], side="right") - 1
        o1 = min(int(o1), ts.size - 1)
        parts = [(int(max(lo, loff[o])), int(min(hi, loff[o + 1])), o) for o in range(int(o0), o1 + 1)]
        parts = [(a, b, o) for a, b, o in parts if b > a]
        z = np.concatenate([zy[int(Ys[o])][0][a - loff[o]:b - loff[o]] for a, b, o in parts])
        y = np.concatenate([zy[int(Ys[o])][1][a - loff[o]:b - loff[o]] for a, b, o in parts])
        t = np.repeat(ts[[o for _a, _b, o in parts]], [b - a for a, b, _o in parts])
        rc = reach[lo:hi] if isinstance(reach, np.ndarray) else \
            np.concatenate([reach[o][a - loff[o]:b - loff[o]] for a, b, o in parts])
        a0 = pol[lo:hi].astype(np.int64)
        a = np.maximum(a0, 0)
        za = z * A + a
        out = F.term_z[z] | (a0 < 0)
        others = _flat(ev_count)[za].astype(np.int64)
        if (ts >= 0).any():
            tgt = t >= 0
            tk = np.maximum(t, 0)
            own = F.owner[a]
            mine = ~rc | (own == t)
            for i in range(O):
                zai = za * O + i
                moved = _flat(F.pp)[zai * V + y] > 0.0
                moved &= _flat(F.pg)[(zai * K + tk) * V + y] != y
                mine |= moved
            out |= mine & tgt
            others -= (own < 0) & _flat(F.ev)[tk * nZ * A + za] & tgt
        stop[lo:hi] = out | (others > 0)


def _layer_rows(F, t, Y, base, za, y, stop, reward, row_start, row_len, buf_i, buf_w):
    """One layer of :func:`option_models`: ``r_next`` of running states (policy actions at ``za = z * A + a``,
    digits ``y``, of options of targets ``t`` with ``Y`` digits whose states start at ``base``: per state)
    and their successors' contributions ``(state position, end, weight)`` in generation order (per state:
    outcomes in order, a running successor's row entries in order), and whether some state has more than
    one contributing outcome (else no end repeats within a state).  Ends are local states."""
    n = za.size
    O, Vp, K = int(F.n_out), F.pp.shape[3], F.pg.shape[3]
    r_next = np.zeros(n)
    who, end, wt = [], [], []
    fed = np.zeros(n, dtype=bool)  # some earlier outcome contributed
    repeats = False
    own = t >= 0
    tk = np.maximum(t, 0)
    for i in range(O):
        zai = za * O + i
        p = _flat(F.pp)[zai * Vp + y]
        z2 = _flat(F.pz)[zai * Vp + y].astype(np.int64)
        y2 = np.where(own, _flat(F.pg)[(zai * K + tk) * Vp + y], 0) if K else 0
        s2 = z2 * Y + y2  # local
        g2 = base + s2
        live = p > 0.0
        halt = stop[g2]
        into = np.flatnonzero(live & halt & ~F.term_z[z2])
        run = np.flatnonzero(live & ~halt)
        r_next[run] += p[run] * reward[g2[run]]
        # a stop successor gives one entry (itself, weight p), a running one its row (weights p * w)
        lens = np.zeros(n, dtype=np.int64)
        lens[into] = 1
        lens[run] = row_len[g2[run]]
        tot = int(lens.sum())
        if tot == 0:
            continue
        gives = lens > 0
        repeats = repeats or bool((fed & gives).any())
        fed |= gives
        rows = np.repeat(np.arange(n), lens)
        k = np.arange(tot) - (np.cumsum(lens) - lens)[rows]  # position within the successor's row
        is_run = ~halt[rows]
        f = np.where(is_run, row_start[g2[rows]] + k, 0)
        end.append(np.where(is_run, buf_i[f], s2[rows]).astype(np.int64))
        wt.append(np.where(is_run, p[rows] * buf_w[f], p[rows]))
        who.append(rows)
    if not who:
        return r_next, None
    return r_next, (np.concatenate(who), np.concatenate(end), np.concatenate(wt), repeats)


def _merge(who, end, wt, repeats, S):
    """Rows of unique ends, ascending per state: ``(state position, end, summed weight)``, the duplicates of a
    (state, end) summed in their generation order from 0.0 (the kernel's ``scratch``; ends below ``S``)."""
    if not repeats:  # one source per state (its successor's row: ascending, no repeats) or one stop successor
        order = np.argsort(who, kind="stable")
        return who[order], end[order], 0.0 + wt[order]
    key = who * (S + 1) + end
    order = np.argsort(key, kind="stable")  # stable: duplicates keep their generation order
    key, who, end, wt = key[order], who[order], end[order], wt[order]
    new = np.ones(key.size, dtype=bool)
    new[1:] = key[1:] != key[:-1]
    acc = np.zeros(int(np.count_nonzero(new)))
    np.add.at(acc, np.cumsum(new) - 1, wt)  # unbuffered: one element at a time, in order
    return who[new], end[new], acc


def option_model(F, t, Y, pol, stop, gamma, reward, row_end):
    """End distributions (CSR over local states, weights ``P * gamma^tau``) and rewards of following ``pol``
    (see :func:`.kernels.option_model`): writes ``reward`` and ``row_end`` (one entry per state that does not
    stop) in place, returns ``(ends, weights)``.  :func:`option_models` of one option."""
    loff = np.array([0, stop.size], dtype=np.int64)
    return option_models(F, [int(t)], [int(Y)], loff, pol, stop, gamma, reward, row_end)[0]


def option_models(F, ts, Ys, loff, pol, stop, gamma, reward, row_end):
    """:func:`option_model` of several options in one sweep over the clock layers (a small split's layers cost
    mostly numpy's fixed cost per call, paid once for all options): option ``o`` follows target ``ts[o]``'s
    low level (``Ys[o]`` digits) on states ``loff[o]..loff[o + 1] - 1`` of ``pol`` and ``stop``; ``reward``
    and ``row_end`` hold every option's rows in turn (``row_end`` counted from 0 over all of them).  Returns
    each option's ``(ends, weights)``, the same to the last bit as :func:`option_model` option by option.

    One clock layer at a time: every contribution of a state's successors (a stop successor's ``p``, a
    running successor's row entries times ``p``) is keyed by (state, end) in the kernel's order — outcomes
    in order, a successor row's entries in order — then summed per key in that order from 0.0.
    """
    loff = np.asarray(loff, dtype=np.int64)
    n_opt = loff.size - 1
    G = int(loff[-1])
    ts, Ys = np.asarray(ts, dtype=np.int64), np.asarray(Ys, dtype=np.int64)
    A, zl = int(F.n_actions), int(F.zlayer)
    stop = stop[:G]
    # the running states of every option, by clock layer (last first), each layer's in (option, state) order
    g = np.flatnonzero(~stop)
    o = np.searchsorted(loff, g, side="right") - 1
    s = g - loff[o]
    Yg = Ys[o]
    z = s // Yg
    y = s - z * Yg
    layer = z // zl
    order = np.argsort(-layer, kind="stable")
    bounds = np.flatnonzero(np.diff(layer[order])) + 1
    reward_of = np.zeros(G)  # per state while the layers read their successors' (a small split's scratch)
    row_start = np.zeros(G, dtype=np.int64)
    row_len = np.zeros(G, dtype=np.int64)
    buf_i, buf_w = np.empty(max(16, G), dtype=np.int32), np.empty(max(16, G))
    used = 0
    r0 = _flat(F.r0)
    for sel in np.split(order, bounds) if g.size else []:
        gs, ts_, ys = g[sel], ts[o[sel]], y[sel]
        za = z[sel] * A + pol[gs].astype(np.int64)
        r_next, got = _layer_rows(F, ts_, Yg[sel], loff[o[sel]], za, ys, stop, reward_of, row_start, row_len,
                                  buf_i, buf_w)
        row = _flat(F.rrow)[za]
        tr = np.where((row >= 0) & (ts_ >= 0), F.rrv[np.maximum(row, 0), np.maximum(ts_, 0), ys], 0.0)
        reward_of[gs] = r0[za] + tr + gamma * r_next
        if got is None:
            continue
        rows_of, ends, acc = _merge(*got, G)
        m = acc.size
        if used + m > buf_i.size:
            cap = buf_i.size
            while used + m > cap:
                cap *= 2
            buf_i = np.concatenate([buf_i[:used], np.empty(cap - used, dtype=np.int32)])
            buf_w = np.concatenate([buf_w[:used], np.empty(cap - used)])
        buf_i[used:used + m] = ends
        buf_w[used:used + m] = gamma * acc
        cnt = np.bincount(rows_of, minlength=gs.size)
        row_len[gs] = cnt
        row_start[gs] = used + np.cumsum(cnt) - cnt
        used += m
    reward[:] = reward_of[g]
    lens = row_len[g]
    np.cumsum(lens, out=row_end)
    # every option's rows in state order, read off the buffer
    n_e = int(row_end[-1]) if g.size else 0
    at = np.repeat(row_start[g] - (row_end - lens), lens) + np.arange(n_e)
    eidx, ew = buf_i[at], buf_w[at]
    cum = np.zeros(g.size + 1, dtype=np.int64)
    cum[1:] = row_end
    eb = cum[np.searchsorted(g, loff)]  # each option's first entry
    return [(eidx[eb[q]:eb[q + 1]], ew[eb[q]:eb[q + 1]]) for q in range(n_opt)]


# ---------------------------------------------------------------- several low levels in one sweep

def _decided(mask, g, skip) -> np.ndarray:
    """The pairs (rows of ``mask``, at states ``g``) some level takes at a state ``skip`` does not mark."""
    return np.flatnonzero((mask & ~skip[g]).any(axis=1))


class _Levels:
    """The (state, action) pairs of several low levels over one block of clock layers, as columns of one table.

    Every low level reads the flat step at the same pairs (telemetry ``z``, representative digit ``v``,
    action ``a``): what differs between them is which actions they may take, their digits' moves and their
    rewards.  So the pairs are listed once, for every level at once — the ``(z, v, a)`` with ``v`` below the
    largest level's digits ``W`` where some level may take ``a``, in the kernels' order (states ascending,
    then actions) — and each level is a column: ``mask`` (the level takes this pair), ``r`` (its reward)
    and per outcome ``i`` ``l2`` (its successor ``z2 * W + y2``, ``S`` where the outcome does not count; held
    as ``l2f``, flat indices ``l2 * levels + level`` into a ``(S + 1, levels)`` array),
    with the shared ``p0``; its states are numbered ``z * W + y``.  One vectorised step per clock layer then
    serves every level: on a small split each step costs mostly its fixed cost per numpy call.  With
    ``events``, ``ev`` holds each state's own events per level (finish has none: its reach is not asked for).
    """

    def __init__(self, F, blo, bhi, levels, events=False, skip=None):
        A, O, Vp, K = int(F.n_actions), int(F.n_out), F.pp.shape[3], F.pg.shape[3]
        zl = int(F.zlayer)
        Ys = np.array([int(Y) for _t, Y, _al in levels], dtype=np.int64)
        ts = np.array([int(t) for t, _Y, _al in levels], dtype=np.int64)
        allowed = np.stack([np.asarray(al, dtype=bool) for _t, _Y, al in levels], axis=1)  # (A, levels)
        W = int(Ys.max())
        self.W, self.zl, self.S = W, zl, int(F.nZ) * W
        ok = F.avail[blo:bhi, :, :W] & allowed.any(axis=1)[None, :, None] & ~F.term_z[blo:bhi, None, None]
        zi, v, a = np.nonzero(ok.transpose(0, 2, 1))  # (z, v, a) ascending: the kernels' order
        self.g = zi * W + v  # the pair's state, within the block
        self.mask = allowed[a] & (v[:, None] < Ys[None, :])
        if skip is not None:  # only the pairs of states some level decides at (see :meth:`without`)
            keep = _decided(self.mask, self.g, skip)
            zi, v, a, self.g, self.mask = zi[keep], v[keep], a[keep], self.g[keep], self.mask[keep]
        n = a.size
        self.a = a
        own = ts >= 0
        tt = np.where(own, ts, 0)
        za = (blo + zi) * A + a
        self.p0 = np.empty((O, n))
        L = len(levels)
        self.l2f = np.empty((O, n, L), dtype=np.int64)
        moved = np.zeros((n, len(levels)), dtype=bool)
        pg, at_t = _flat(F.pg), (tt * Vp)[None, :]  # a level's target's digit in the flat step
        for i in range(O):
            zai = za * O + i
            at = zai * Vp + v
            p = _flat(F.pp)[at]
            z2 = _flat(F.pz)[at]
            live = p > 0.0
            on = live & ~F.term_z[z2]
            l2 = self.l2f[i]
            np.multiply(z2[:, None], W, out=l2)
            if own.any():
                y2 = pg[(zai * (K * Vp) + v)[:, None] + at_t]
                y2[:, ~own] = 0  # finish has no digit
                l2 += y2
            else:
                y2 = np.zeros((n, len(levels)), dtype=np.int8)
            if events:
                moved |= live[:, None] & (y2 != v[:, None])
            l2[~on] = self.S
            l2 *= L  # as flat indices, in place
            l2 += np.arange(L)
            self.p0[i] = np.where(on, p, 0.0)
        rows = _flat(F.rrow)[za]
        hit = np.flatnonzero(rows >= 0)  # few (z, a) pay a target: read only those
        tr = np.zeros((n, len(levels)))
        if own.any() and hit.size:
            tr[hit] = np.where(own[None, :], F.rrv[rows[hit][:, None], tt[None, :], v[hit][:, None]], 0.0)
        with np.errstate(all="ignore"):
            self.r = _flat(F.r0)[za][:, None] + tr
        self.ev = None
        self._idx = None
        firsts = self._index(bhi - blo)
        if events:
            e = own[None, :] & self.mask & ((F.owner[a][:, None] == ts[None, :]) | moved | (tr != 0.0))
            self.ev = np.zeros(((bhi - blo) * W, len(levels)), dtype=bool)
            if n:
                self.ev[self.g[firsts]] = np.logical_or.reduceat(e, firsts, axis=0)

    def _index(self, nz):
        """The segments of :func:`_first_best_of` over ``nz`` telemetry states: each state's run of pairs
        (``firsts`` within its layer's pairs, ``lens``, ``rows`` within its layer's states), each layer's run of
        pairs (``pstart``) and of states with pairs (``sstart``).  Returns each state's first pair (in the block)."""
        n = self.g.size
        new = np.ones(n, dtype=bool)
        new[1:] = self.g[1:] != self.g[:-1]
        firsts = np.flatnonzero(new)
        self.lens = np.diff(np.append(firsts, n))
        width = self.zl * self.W  # states per layer
        self.pstart = np.searchsorted(self.g, np.arange(0, nz * self.W + 1, width))
        self.sstart = np.searchsorted(firsts, self.pstart)
        layer_of = self.g[firsts] // width
        self.firsts = firsts - self.pstart[layer_of]  # within its layer's pairs
        self.rows = self.g[firsts] - layer_of * width  # within its layer's states
        return firsts

    def without(self, skip, nz):
        """These pairs (over ``nz`` telemetry states) less those no level decides at: ``skip`` ``(nz * W,
        levels)`` marks the states where a level's decision is not wanted (a leg's end, overwritten by its exit
        value).  The same arithmetic at every pair kept, so the same decisions, bit for bit, where wanted."""
        keep = _decided(self.mask, self.g, skip)
        out = object.__new__(_Levels)
        out.W, out.zl, out.S = self.W, self.zl, self.S
        out.g, out.a, out.mask, out.r = self.g[keep], self.a[keep], self.mask[keep], self.r[keep]
        out.p0, out.l2f = self.p0[:, keep], self.l2f[:, keep]
        out.ev = out._idx = None
        out._index(nz)
        return out

    def _segments(self, j):
        s0, s1 = self.sstart[j], self.sstart[j + 1]
        return self.firsts[s0:s1], self.lens[s0:s1], self.rows[s0:s1]

    def best(self, Vx, j, gamma, cols=None, out=None):
        """The kernels' decision ``(action, value)`` ``(zl * W, C)`` of each state of the block's layer ``j``, for
        each column of ``Vx`` (``(S + 1, C)``): column ``c`` is level ``cols[c]``'s (default: level ``c``'s).
        ``out``: the two arrays to write them to (else new ones)."""
        e0, e1 = self.pstart[j], self.pstart[j + 1]
        C = Vx.shape[1]
        # (the columns' indices are made layer by layer: made once for a sweep, their megabytes cost more in
        # page faults than the calls they save)
        r, ok = (self.r[e0:e1], self.mask[e0:e1]) if cols is None else (self.r[e0:e1, cols], self.mask[e0:e1, cols])
        vx = Vx.reshape(-1)  # read as Vx[l2, c] (a flat gather: take_along_axis costs more)
        acc = np.zeros((e1 - e0, C))
        with np.errstate(all="ignore"):
            for i in range(self.p0.shape[0]):
                if cols is None:
                    at = self.l2f[i, e0:e1]
                else:
                    at = self.l2f[i, e0:e1][:, cols] // self.l2f.shape[2]  # l2 (level < levels)
                    at *= C
                    at += np.arange(C)
                acc += self.p0[i, e0:e1, None] * vx[at]
            np.multiply(acc, gamma, out=acc)
            q = np.add(r, acc, out=acc)  # r + gamma * acc, in the kernels' order
        if self._idx is None or self._idx.size < q.shape[0]:
            self._idx = np.arange(int(np.diff(self.pstart).max(initial=0)))[:, None]
        # not the level's pair: never chosen
        return _first_best_of(q, self.a[e0:e1], *self._segments(j), self.zl * self.W, ok=ok, out=out,
                              index=self._idx[:q.shape[0]])

    def reach(self, rx, j):
        """Whether some pair of each level's state of the block's layer ``j`` leads to a state in ``rx``
        (``(S + 1, levels)``)."""
        e0, e1 = self.pstart[j], self.pstart[j + 1]
        out = np.zeros((self.zl * self.W, rx.shape[1]), dtype=bool)
        if e1 > e0:
            hit = np.zeros((e1 - e0, rx.shape[1]), dtype=bool)
            flat = rx.reshape(-1)
            for i in range(self.l2f.shape[0]):
                hit |= flat[self.l2f[i, e0:e1]]
            hit &= self.mask[e0:e1]
            firsts, _lens, rows = self._segments(j)
            out[rows] = np.logical_or.reduceat(hit, firsts, axis=0)
        return out


def _first_best_of(q, a, starts, lens, rows, nseg, ok=None, out=None, index=None):
    """:func:`_first_best` with the segments given: ``starts`` (first pair of each state with pairs, each
    segment non-empty), ``lens`` (its number of pairs) and ``rows`` (the state); ``ok``: the pairs that
    count (default: all); ``out``: the two arrays ``(nseg, M)`` to write to (else new ones); ``index``:
    ``np.arange(n)[:, None]`` (made if not given)."""
    n, M = q.shape
    if out is None:
        out = (np.empty((nseg, M), dtype=np.int64), np.empty((nseg, M)))
    bi, val = out
    bi[...] = -1
    val[...] = 0.0
    if n == 0:
        return bi, val
    # NaN stays NaN (never equal to the top, which fmax takes over the other pairs); -inf is never > -inf
    qm = q if ok is None else np.where(ok, q, -np.inf)
    top = np.fmax.reduceat(qm, starts, axis=0)  # max is exact: only ties need care
    has = top > -np.inf  # some pair counts (then the pairs equal to top count)
    best = qm == np.repeat(top, lens, axis=0)
    if index is None:
        index = np.arange(n)[:, None]
    first = np.minimum.reduceat(np.where(best, index, n - 1), starts, axis=0)  # the first best pair
    bi[rows] = np.where(has, a[first], -1)
    at = first * M
    at += np.arange(M)
    val[rows] = np.where(has, q.reshape(-1)[at], 0.0)
    return bi, val


#: :func:`low_levels` pays while the levels' (state, action, outcome) elements together are at most this many
#: and sparse (below :data:`_DENSE_SHARE`): past that the elements' own cost outweighs the calls', and level
#: by level the dense layout and the thread pool do better.
_BATCH_ELEMS = 1 << 18


def levels_at_once(F, levels) -> bool:
    """Whether :func:`low_levels` / :func:`low_levels_exits` are the faster way to solve ``levels`` (``(t, Y,
    allowed)``) than one level at a time (see :data:`_BATCH_ELEMS`)."""
    live = np.count_nonzero(F.avail[~F.term_z], axis=0)  # (action, digit): telemetry states where available
    pairs = size = 0
    for _t, Y, allowed in levels:
        pairs += int(live[allowed, :int(Y)].sum())
        size += int(F.nZ) * int(np.count_nonzero(allowed)) * int(Y)
    return pairs * int(F.n_out) <= _BATCH_ELEMS and pairs < _DENSE_SHARE * size


def _level_blocks(F, levels, columns):
    """Runs of whole clock layers, last first, of at most ~:data:`_BLOCK_ELEMS` (pair, outcome, column)
    elements of :class:`_Levels` over ``levels`` (counted, not bounded by every action: few are available
    on a sparse split): ``(lo, hi, layers)`` as :func:`_blocks`."""
    allowed = np.stack([np.asarray(al, dtype=bool) for _t, _Y, al in levels], axis=1).any(axis=1)
    W = max(int(Y) for _t, Y, _al in levels)
    avail = F.avail[:, allowed, :W]
    layers = _layers(F)
    if layers and np.count_nonzero(avail) * (int(F.n_out) * columns) <= _BLOCK_ELEMS:  # (terminal states too)
        return [(layers[-1][0], layers[0][1], layers)]  # all in one: what the loop below gives then
    per_z = np.count_nonzero(avail.reshape(avail.shape[0], -1), axis=1) * ~F.term_z
    per_layer = per_z.reshape(-1, int(F.zlayer)).sum(axis=1) * (int(F.n_out) * columns)
    out, cur, size = [], [], 0
    for lo, hi in layers:
        n = int(per_layer[lo // int(F.zlayer)])
        if cur and size + n > _BLOCK_ELEMS:
            out.append((cur[-1][0], cur[0][1], cur))
            cur, size = [], 0
        cur.append((lo, hi))
        size += n
    if cur:
        out.append((cur[-1][0], cur[0][1], cur))
    return out


def _columns(x, W, Y, c):
    """Level states ``z * Y + y`` of column ``c`` of ``x`` (rows ``z * W + y``, ``W >= Y``)."""
    return x.reshape(-1, W, x.shape[1])[:, :Y, c].reshape(-1)


def low_levels(F, levels, gamma, V, pol, own_event, reach):
    """:func:`low_reach` and :func:`low_solve` (no exit value) of several low levels in one sweep over the
    clock layers (see :class:`_Levels`): ``levels`` lists ``(t, Y, allowed)``; ``V[k]``, ``pol[k]`` (and,
    where not None, ``own_event[k]``, ``reach[k]``) are level ``k``'s arrays, written in place.  The same
    values, bit for bit, as the functions level by level.

    Returns the pairs (for :func:`low_levels_exits`) where they were set up in one block, else None.
    """
    L = len(levels)
    W = max(int(Y) for _t, Y, _al in levels)
    S = int(F.nZ) * W
    Vx = np.zeros((S + 1, L))  # Vx[S] = 0.0: the skipped outcomes' slot
    rx = np.zeros((S + 1, L), dtype=bool)  # rx[S] = False
    polx = np.full((S, L), -1, dtype=np.int64)
    evx = np.zeros((S, L), dtype=bool)
    want_reach = any(r is not None for r in reach)
    blocks = _level_blocks(F, levels, L)
    for blo, bhi, layers in blocks:
        pairs = _Levels(F, blo, bhi, levels, events=want_reach)
        if want_reach:
            evx[blo * W:bhi * W] = pairs.ev
        for lo, hi in layers:
            j = (lo - blo) // int(F.zlayer)
            sl = slice(lo * W, hi * W)
            pairs.best(Vx, j, gamma, out=(polx[sl], Vx[sl]))
            if want_reach:
                rx[sl] = evx[sl] | pairs.reach(rx, j)
    for k, (_t, Y, _al) in enumerate(levels):
        V[k][:] = _columns(Vx[:S], W, int(Y), k)
        pol[k][:] = _columns(polx, W, int(Y), k)
        if reach[k] is not None:
            reach[k][:] = _columns(rx[:S], W, int(Y), k)
            own_event[k][:] = _columns(evx, W, int(Y), k)
    return pairs if len(blocks) == 1 else None


def low_levels_exits(F, levels, H, reach, gamma, pol, shared=None):
    """:func:`low_solve_exits` of several low levels in one sweep (``levels``: ``(t, Y, allowed)``; ``H[k]``
    level ``k``'s exit values ``(nZ, M_k)``, ``reach[k]`` and ``pol[k]`` ``(nZ * Y, M_k)`` its arrays; the
    values are not kept).  The same decisions, bit for bit, as :func:`low_solve_exits` level by level.

    Each exit value is a column (:meth:`_Levels.best`); where the leg ends the exit value is the value, so
    the pairs of states where every level's leg ends are left out (:meth:`_Levels.without`), and those of
    states where only some level's ends are weighed too and then overwritten.  ``shared``: ``(pairs,
    index)``, the pairs :func:`low_levels` returned for levels among which ``levels[k]`` is ``index[k]``
    (they are used instead of setting them up again)."""
    nZ = int(F.nZ)
    W = shared[0].W if shared is not None else max(int(Y) for _t, Y, _al in levels)
    S = nZ * W
    index = np.arange(len(levels)) if shared is None else np.asarray(shared[1], dtype=np.int64)
    cols = np.repeat(index, [h.shape[1] for h in H])
    C = cols.size
    # where the leg ends (nothing of the target left, the flat model goes on): the exit value
    done = np.zeros((S, C), dtype=bool)
    Hx = np.zeros((S, C))
    # per level of the pairs: the states where no decision of it is wanted (its leg ends; not one of levels)
    skip = np.ones((S, shared[0].mask.shape[1] if shared is not None else len(levels)), dtype=bool)
    c0 = 0
    for k, (_t, Y, _al) in enumerate(levels):
        Y, M = int(Y), H[k].shape[1]
        out = (~reach[k] & ~np.repeat(F.term_z, Y)).reshape(nZ, Y)
        d = done.reshape(nZ, W, C)[:, :Y, c0:c0 + M]
        d[:] = out[:, :, None]
        Hx.reshape(nZ, W, C)[:, :Y, c0:c0 + M] = np.where(d, H[k][:, None, :], 0.0)
        skip.reshape(nZ, W, -1)[:, :Y, index[k]] &= out
        c0 += M
    Vx = np.zeros((S + 1, C))
    polx = np.full((S, C), -1, dtype=np.int64)
    blocks = [(0, nZ, _layers(F))] if shared is not None else _level_blocks(F, levels, C)
    for blo, bhi, layers in blocks:
        if shared is not None:
            pairs = shared[0].without(skip, nZ)
        else:
            pairs = _Levels(F, blo, bhi, levels, skip=skip[blo * W:bhi * W])
        for lo, hi in layers:
            sl = slice(lo * W, hi * W)
            pairs.best(Vx, (lo - blo) // int(F.zlayer), gamma, cols, out=(polx[sl], Vx[sl]))
            np.copyto(Vx[sl], Hx[sl], where=done[sl])
            np.copyto(polx[sl], -1, where=done[sl])
    c0 = 0
    for k, (_t, Y, _al) in enumerate(levels):
        for m in range(H[k].shape[1]):
            pol[k][:, m] = _columns(polx, W, int(Y), c0 + m)
        c0 += H[k].shape[1]
