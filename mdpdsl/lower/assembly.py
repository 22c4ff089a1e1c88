"""Assembling evaluated blocks into transition rows.

Rows are state-major (row ``s*A + a``) and built directly in CSR order: a
block's ``(n, A, O)`` outcome arrays become its rows with successors sorted
and duplicates merged (:func:`canonical_outcomes`), and blocks of
consecutive states are joined by concatenation, so no COO sort is needed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Optional, Sequence

import numpy as np

from ..model import CompiledModel

if TYPE_CHECKING:  # scipy is imported where matrices are built (importing it costs ~0.25 s of start-up)
    import scipy.sparse as sp

    from .evaluation import BlockResult

__all__ = ["Layer", "DenseLayer", "canonical_outcomes", "csr_rows", "join_layers", "concat_compact", "assemble_model",
           "full_layer_bounds"]


@dataclass
class Layer:
    """The rows of one block of states (one or more consecutive clock layers).

    ``P`` has ``(stop-start)*A`` rows and global column indices.
    """

    start: int
    stop: int
    P: sp.csr_array
    R: np.ndarray
    mask: np.ndarray
    terminal: np.ndarray
    parts: dict  # term name -> list over actions of compact arrays (or None)
    labels: dict = field(default_factory=dict)  # label name -> (stop-start,) bool


@dataclass
class DenseLayer:
    """Fixed-width rows of a block of states: successor codes ``cols (n, A, O)``,
    ``probs`` (``None`` when every outcome has probability 1), valid ``entries``."""

    start: int
    stop: int
    cols: np.ndarray
    probs: Optional[np.ndarray]
    entries: np.ndarray
    R: np.ndarray
    mask: np.ndarray
    terminal: np.ndarray


def canonical_outcomes(cols: np.ndarray, probs: np.ndarray, entries: np.ndarray):
    """Sort each row's outcomes by successor and merge equal successors, as CSR rows store them.

    Parameters
    ----------
    cols, probs, entries:
        ``(..., O)`` successor codes, probabilities and valid entries.

    Returns
    -------
    cols, probs, entries
        The same rows: valid entries first in increasing successor order, a
        successor reached by several outcomes kept once with their summed
        probability (``cols`` as ``int64``; invalid entries sort last).
    """
    if cols.shape[-1] > _MERGE_BY_COLUMN:
        return _canonical_wide(cols, probs, entries)
    key = np.where(entries, cols.astype(np.int64), np.iinfo(np.int64).max)
    order = np.argsort(key, axis=-1, kind="stable")
    cols = np.take_along_axis(key, order, axis=-1)
    probs = np.take_along_axis(np.where(entries, probs, 0.0), order, axis=-1)
    entries = np.take_along_axis(entries, order, axis=-1)
    for j in range(cols.shape[-1] - 1, 0, -1):
        dup = entries[..., j] & entries[..., j - 1] & (cols[..., j] == cols[..., j - 1])
        if dup.any():
            probs[..., j - 1] += np.where(dup, probs[..., j], 0.0)
            entries[..., j] &= ~dup
    return cols, probs, entries


#: Rows of at most this many outcome slots are merged column by column; wider ones (outcome families) in one pass.
_MERGE_BY_COLUMN = 16


def _canonical_wide(cols: np.ndarray, probs: np.ndarray, entries: np.ndarray):
    """:func:`canonical_outcomes` for wide rows (outcome families): one sort of narrow keys, runs merged in one pass."""
    O = cols.shape[-1]
    small = cols.dtype.itemsize <= 4 or (cols.size and int(cols.max()) < np.iinfo(np.int32).max)
    kdt = np.int32 if small else np.int64
    key = np.where(entries, cols.astype(kdt, copy=False), np.iinfo(kdt).max)
    order = np.argsort(key, axis=-1)  # equal successors are merged, so their order does not matter
    flat = (order.reshape(-1, O) + (np.arange(order.size // O, dtype=np.int64) * O)[:, None]).reshape(-1)
    cols = key.reshape(-1)[flat].reshape(key.shape).astype(np.int64)
    entries = entries.reshape(-1)[flat].reshape(key.shape)
    probs = np.where(entries, probs.reshape(-1)[flat].reshape(key.shape), 0.0)
    cols[~entries] = np.iinfo(np.int64).max
    return cols, *_merge_runs(cols, probs, entries)


def _merge_runs(cols: np.ndarray, probs: np.ndarray, entries: np.ndarray):
    """``probs, entries`` of sorted rows with each run of equal valid successors summed into its first entry."""
    same = np.zeros(cols.shape, dtype=np.bool_)
    same[..., 1:] = entries[..., 1:] & entries[..., :-1] & (cols[..., 1:] == cols[..., :-1])
    if not same.any():
        return probs, entries
    flat_same = same.reshape(-1)
    run = np.cumsum(~flat_same) - 1  # every entry's run; a run starts where an entry differs from the one before
    sums = np.bincount(run, weights=probs.reshape(-1), minlength=int(run[-1]) + 1)
    firsts = ~flat_same
    merged = np.zeros(probs.size)
    merged[firsts] = sums
    return merged.reshape(probs.shape), entries & ~same


def csr_rows(result: BlockResult, n_cols: int, index_dtype, remap: Optional[Callable] = None) -> sp.csr_array:
    """The CSR rows (state-major, ``n*A`` of them) of an evaluated block.

    Parameters
    ----------
    result:
        The block, evaluated with columns.
    n_cols:
        Number of columns (states of the model).
    index_dtype:
        Index type (widened to ``int64`` when the block or ``n_cols`` needs it).
    remap:
        Maps successor codes to column indices (reachable-only builds).
    """
    import scipy.sparse as sp

    cols, probs, entries = result.cols, result.probs, result.entries
    n, A, O = cols.shape
    if O > 1:
        cols, probs, entries = canonical_outcomes(cols, probs, entries)
    flat_entries = entries.reshape(-1)
    nnz = int(np.count_nonzero(flat_entries))
    idx_dtype = index_dtype if max(nnz, n_cols) < 2**31 - 1 else np.int64
    indptr = np.zeros(n * A + 1, dtype=idx_dtype)
    if O == 1:
        np.cumsum(flat_entries, dtype=idx_dtype, out=indptr[1:])
    else:
        np.cumsum(entries.sum(axis=-1, dtype=idx_dtype).reshape(-1), dtype=idx_dtype, out=indptr[1:])
    if nnz == n * A * O:
        indices = cols.reshape(-1)
        data = np.ones(nnz) if probs is None else probs.reshape(-1)
    else:
        indices = cols.reshape(-1)[flat_entries]
        data = np.ones(nnz) if probs is None else probs.reshape(-1)[flat_entries]
    if remap is not None:
        indices = remap(indices)
    indices = indices.astype(idx_dtype, copy=False)
    data = np.ascontiguousarray(data, dtype=np.float64)
    return sp.csr_array((data, indices, indptr), shape=(n * A, n_cols))


def join_layers(layers: list[Layer], n_states: int, n_actions: int, index_dtype):
    """``(P, R, mask, terminal)`` of the whole model from its blocks' layers, in state order.

    Empties ``layers`` while it goes (each block's rows are freed once copied);
    a single layer is returned as it is (no copies).
    """
    import scipy.sparse as sp

    if len(layers) == 1:
        one = layers.pop()
        return one.P, one.R, one.mask, one.terminal
    S, A = n_states, n_actions
    nnz = sum(lay.P.nnz for lay in layers)
    idx_dtype = index_dtype if nnz < 2**31 - 1 else np.int64
    indptr = np.empty(S * A + 1, dtype=idx_dtype)
    indptr[0] = 0
    indices = np.empty(nnz, dtype=idx_dtype)
    data = np.empty(nnz)
    R = np.empty((S, A))
    mask = np.empty((S, A), dtype=np.bool_)
    terminal = np.empty(S, dtype=np.bool_)
    row = e = s0 = 0
    while layers:
        lay = layers.pop(0)
        rows = lay.P
        n = lay.R.shape[0]
        indptr[row + 1: row + n * A + 1] = rows.indptr[1:] + e
        indices[e:e + rows.nnz] = rows.indices
        data[e:e + rows.nnz] = rows.data
        R[s0:s0 + n], mask[s0:s0 + n], terminal[s0:s0 + n] = lay.R, lay.mask, lay.terminal
        row, e, s0 = row + n * A, e + rows.nnz, s0 + n
    return sp.csr_array((data, indices, indptr), shape=(S * A, S)), R, mask, terminal


def concat_compact(arrs: Sequence, sizes: Sequence[int], full_shape: tuple) -> np.ndarray:
    """Join per-block compact arrays (``None``: zero) back into one compact array over the full grid."""
    ndim = len(full_shape)
    fixed = []
    for arr in arrs:
        if arr is None:
            arr = np.zeros((1,) * ndim)
        arr = np.asarray(arr, dtype=np.float64)
        if arr.ndim < ndim:
            arr = arr.reshape((1,) * (ndim - arr.ndim) + arr.shape)
        fixed.append(arr)
    if all(a.shape[0] == 1 for a in fixed) and all(np.array_equal(a, fixed[0]) for a in fixed[1:]):
        return fixed[0]
    if len(fixed) == 1:
        return fixed[0]
    widened = []
    for a, n in zip(fixed, sizes, strict=True):
        target = (n,) + tuple(max(x.shape[k] for x in fixed) for k in range(1, ndim))
        widened.append(np.broadcast_to(a, target))
    return np.concatenate(widened, axis=0)


def full_layer_bounds(low) -> Optional[np.ndarray]:
    """Where each clock layer starts in a full-product model (state index = code), and its end; ``None`` without a clock."""
    if low.ir.clock is None:
        return None
    return np.arange(0, low.n_codes + 1, low.layer_size, dtype=np.int64)


def assemble_model(low, *, P, R, mask, terminal, init_index: np.ndarray, parts, layers: Optional[np.ndarray],
                   labels: Optional[dict] = None, codec=None, reachable_only: bool = False) -> CompiledModel:
    """The :class:`~mdpdsl.model.CompiledModel` of ``low``'s IR from its built arrays (uniform over ``init_index``).

    ``codec`` defaults to ``low.codec`` (a reachable-only build has its own).
    """
    mir = low.ir
    clock = mir.clock
    return CompiledModel(
        name=mir.name, discount=mir.discount, action_names=[a.name for a in mir.actions], P=P, R=R, mask=mask,
        terminal=terminal, init_index=init_index, init_prob=np.full(init_index.size, 1.0 / init_index.size),
        codec=low.codec if codec is None else codec, reward_parts=parts, layers=layers,
        clock=clock.name if clock is not None else None, params=dict(mir.params), source_path=mir.path,
        reachable_only=reachable_only, ir=mir, labels={} if labels is None else labels,
    )
