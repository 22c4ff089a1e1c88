"""Layer backups in plain numpy, for models too small to repay numba's start-up.

Importing numba and loading the cached kernels costs about 0.6 s per
process; a model with fewer than :data:`NUMPY_MAX_ENTRIES` (state, action,
outcome) entries is backed up faster with numpy.  The arithmetic is the
kernels' exactly — ``acc`` summed over outcomes in order from 0.0, then
``R + gamma * acc``, first maximum — so both paths give identical values and
actions.
"""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["NUMPY_MAX_ENTRIES", "use_numpy", "backup_csr", "backup_dense"]

#: Below this many (state, action, outcome) entries in a whole solve, use numpy.
NUMPY_MAX_ENTRIES = 1 << 25

#: ... unless numba is loaded already (e.g. the model was built by its kernels) and there are at least this many.
NUMBA_LOADED_MIN_ENTRIES = 1 << 16


def use_numpy(total_entries: int) -> bool:
    """Whether a solve of ``total_entries`` (state, action, outcome) entries should back up with numpy."""
    if "numba" in sys.modules and total_entries >= NUMBA_LOADED_MIN_ENTRIES:
        return False  # the start-up cost is paid already
    return total_entries < NUMPY_MAX_ENTRIES


def _greedy(Q: np.ndarray, mask: np.ndarray):
    Q = np.where(mask, Q, -np.inf)
    arg = np.argmax(Q, axis=1)
    v = Q[np.arange(Q.shape[0]), arg]
    none = ~mask.any(axis=1)
    return np.where(none, 0.0, v), np.where(none, -1, arg)


def backup_csr(P_rows, R, mask, gamma, V):
    """Values and actions of a block of states from its CSR rows (``n*A`` rows, global columns)."""
    n, A = R.shape
    acc = (P_rows @ V).reshape(n, A)
    return _greedy(R + gamma * acc, mask)


def backup_dense(cols, probs, entries, R, mask, gamma, read):
    """Values and actions from fixed-width rows; ``read(codes, valid) -> values`` of the successors."""
    n, A, O = cols.shape
    acc = np.zeros((n, A))
    for o in range(O):
        e = entries[:, :, o]
        v = np.where(e, read(cols[:, :, o], e), 0.0)
        acc = acc + (v if probs is None else np.where(e, probs[:, :, o] * v, 0.0))
    return _greedy(R + gamma * acc, mask)
