"""The data layout shared by the exact bi-level engines (:mod:`.kernels` in numba, :mod:`.npkernels` in numpy).

Plain numpy: importing it costs no numba.  The meaning of every field is documented in :mod:`.kernels`.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

__all__ = ["FlatStep", "Dims", "Opts", "Steps", "UNKNOWN", "HASH_MULTIPLIER", "TIE_TOLERANCE", "ROW_SHIFT", "unique_ints",
           "grow", "option_row", "row_ranks", "row_pointers", "new_table", "new_memo", "new_lazy"]

#: The flat model's step, evaluated per telemetry state ``z`` and *representative digit* ``v`` (every
#: target's own tracking set to its combination number ``v``; a target's updates and rewards read only its
#: own tracking, so one evaluation gives every target's): availability ``avail[z, a, v]``, outcome
#: probabilities ``pp[z, a, i, v]``, next telemetry ``pz[z, a, i, v]``, each target's next digit
#: ``pg[z, a, i, j, v]``, obstacle rewards ``r0[z, a]``, target rewards ``rrv[rrow[z, a], j, v]`` (rows only
#: where some target is paid), ``owner[a]`` (the target an action belongs to, or -1), ``touch[z, a]`` (the
#: step may change a digit or pay a target), ``ev[j, z, a]`` (shared action ``a`` at ``z`` is an event of
#: target ``j`` for some digit), ``term_z[z]`` (the flat model is over).
FlatStep = namedtuple("FlatStep", [
    "nZ", "zlayer", "K", "n_actions", "n_out", "ysize", "term_z", "avail", "pp", "pz", "pg", "r0", "rrow", "rrv",
    "owner", "touch", "ev",
])

# The high level's data comes in three parts: numba passes one large tuple to a helper function very
# slowly (it copies it), small ones fast.
#: Sizes: telemetry states, states per clock layer, targets, options of the high level (the first ``NO``),
#: options of the controller (all ``NC``), discount, flat actions, outcomes per action, most successors of one
#: high-level state, how many other options the controller compares with its best one (``n_alt``) and whether
#: it also weighs the flat actions tied with the best one's by one step (``ties``) and the flat action strictly
#: best by one step on the high level's values (``lookahead``).
Dims = namedtuple("Dims", ["nZ", "zlayer", "K", "NO", "NC", "gamma", "n_actions", "n_out", "max_succ", "n_alt",
                           "ties", "lookahead"])
#: The options: target (or -1), required other target and digit, offsets of their low-level states, policy
#: (flat action) and stop per low-level state; the high level's own options' models, one *row* per state that
#: does not stop (rows in state order, see :func:`option_row`): the row's first one in each block of
#: ``2**rshift`` states (``Orank``, :func:`row_ranks`), option reward ``Ropt`` and end distribution (CSR
#: ``Eptr``: each end's telemetry ``Ez``, own digit ``Ey`` and weight ``Ew``).  The states that stop (a target's
#: collected digits, where the flat model ends: most of them) hold no reward and no row pointer.
Opts = namedtuple("Opts", ["otarget", "oreq_t", "oreq_y", "loff", "pol", "stop", "rshift", "Orank", "Ropt", "Eptr",
                           "Ez", "Ey", "Ew"])
#: ``Opts.rshift``: a block of ``2**ROW_SHIFT`` states shares one ``Orank`` entry (8 bytes per 16 states), and
#: a state's row counts the running states before it in its block (one cache line of ``stop``).
ROW_SHIFT = 4
#: The flat step (see :data:`FlatStep`) with the context numbering, where primitive steps are offered
#: (``prim[z]``) and which (``pact[z, a]``: the events — a target's own action, or a step that may change a
#: target's tracking or pay it).
Steps = namedtuple("Steps", ["term_z", "prim", "pact", "owner", "avail", "pp", "pz", "pg", "r0", "rrow", "rrv",
                             "touch", "cstride", "ysize"])

#: Relative tolerance of a tie between the controller's one-step values (see :func:`.kernels.ctrl_values`).
TIE_TOLERANCE = 1e-12
#: ``best`` where no decision has been taken (a state not solved yet).
UNKNOWN = -2
HASH_MULTIPLIER = np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15, Fibonacci hashing


def unique_ints(x, return_index: bool = False, return_inverse: bool = False):
    """The sorted distinct values of an integer array (what ``np.unique`` gives), by a sort: numpy 2's
    ``np.unique`` imports ``numpy.ma`` on its first plain call, a cost of tens of milliseconds in a fresh
    process that a small split's whole solve is of the order of.

    With ``return_index`` / ``return_inverse``, also (in that order, as ``np.unique`` of a 1-d array gives
    them) the index of each value's first occurrence and each element's value's index in the result."""
    x = np.asarray(x).reshape(-1)
    if not (return_index or return_inverse):
        x = np.sort(x)
        if x.size > 1:
            keep = np.empty(x.size, dtype=bool)
            keep[0] = True
            np.not_equal(x[1:], x[:-1], out=keep[1:])
            x = x[keep]
        return x
    perm = np.argsort(x, kind="stable")  # a stable sort: each run of equal values starts at its first occurrence
    srt = x[perm]
    keep = np.empty(x.size, dtype=bool)
    keep[:1] = True
    np.not_equal(srt[1:], srt[:-1], out=keep[1:])
    out = [srt[keep]]
    if return_index:
        out.append(perm[keep])
    if return_inverse:
        inv = np.empty(x.size, dtype=np.intp)
        inv[perm] = np.cumsum(keep) - 1
        out.append(inv)
    return tuple(out)


def grow(a, n, need):
    """``a`` with room for ``need`` entries (its first ``n`` kept): doubled as often as needed, same dtype.

    Plain Python on numpy arrays, so both engines share it (:mod:`.kernels` compiles it with numba)."""
    if need <= a.size:
        return a
    cap = max(a.size, 16)
    while cap < need:
        cap *= 2
    b = np.empty(cap, dtype=a.dtype)
    b[:n] = a[:n]
    return b


def option_row(Orank, stop, rshift, g):
    """The row of the high level's option state ``g`` (one that does not stop) in :data:`Opts`' row arrays:
    its block's first row plus the running states before it in the block.

    Plain Python on scalars, so both engines share it (:mod:`.kernels` compiles it with numba)."""
    b = g >> rshift
    r = Orank[b]
    for h in range(b << rshift, g):
        if not stop[h]:
            r += 1
    return r


def row_ranks(stop, rshift: int) -> np.ndarray:
    """``Orank`` of :data:`Opts` over ``stop`` (the high level's options' states): the number of states that do
    not stop before each block of ``2**rshift`` states."""
    n = stop.size
    nb = (n + (1 << rshift) - 1) >> rshift
    run = np.zeros(nb << rshift, dtype=np.int8)
    run[:n] = ~stop
    out = np.zeros(nb, dtype=np.int64)
    if nb > 1:
        np.cumsum(run.reshape(nb, 1 << rshift).sum(axis=1, dtype=np.int64)[:-1], out=out[1:])
    return out


def _index(capacity: int) -> np.ndarray:
    """An empty open-addressing index (see :mod:`.kernels`) for ``capacity`` keys, at most half full."""
    cap = 1
    while cap < 2 * capacity:
        cap *= 2
    return np.zeros(cap, dtype=np.int32)


def row_pointers(eptr: np.ndarray) -> np.ndarray:
    """``Opts.Eptr`` from the options' row ends (int64): int32 while the ends fit (half the bytes), else int64."""
    return eptr.astype(np.int32) if int(eptr[-1]) < 2 ** 31 else eptr


def new_table(dense: bool, n_keys: int, capacity: int = 4096):
    """An empty high-level table ``(tkeys, tslot, skey, V, best, n)`` (hashed: ``tkeys`` is ``skey``)."""
    if dense:
        return (np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int32), np.zeros(capacity, dtype=np.int64),
                np.full(n_keys, np.nan), np.full(n_keys, UNKNOWN, dtype=np.int32), 0)
    skey = np.zeros(capacity, dtype=np.int64)
    return (skey, _index(capacity), skey, np.zeros(capacity), np.zeros(capacity, dtype=np.int32), 0)


def new_memo(dense: bool, n_keys: int, capacity: int = 4096):
    """An empty memo of the controller's values and decisions ``(mkeys, mslot, mval, mdec, mn)``."""
    if dense:
        return (np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int32), np.full(n_keys, np.nan),
                np.full(n_keys, -1, dtype=np.int32), 0)
    return (np.zeros(capacity, dtype=np.int64), _index(capacity), np.zeros(capacity),
            np.full(capacity, -1, dtype=np.int32), 0)


def new_lazy(capacity: int = 1024):
    return (np.zeros(capacity, dtype=np.int64), _index(capacity), np.zeros(capacity + 1, dtype=np.int64),
            np.zeros(capacity, dtype=np.int64), np.zeros(capacity, dtype=np.int64), np.zeros(capacity),
            np.zeros(capacity), 0)
