"""Building with generated kernels: the full product in two passes over the states, and checks only.

The first pass (``count``) writes each state's terminal flag, availability
and rewards and counts the transitions of each range of states; the second
(``fill``) writes the CSR rows straight into the model's arrays at the
offsets the counts give.  Ranges of states run on a pool of threads.  No
array but the model's own is allocated.

A state the kernels flag (a fault or a failed model check) hands the block
of the numpy build that holds it to the numpy evaluator
(:func:`numpy_verdict`), which raises the same diagnostic the numpy build
would have raised first: blocks before it are clean (a kernel never misses
what the numpy checks find), and the numpy build checks the same blocks in
the same order.  If the numpy evaluator finds nothing wrong there (a check
the kernel could only over-approximate), the caller builds with numpy.

Reward parts are not computed while building: the model gets a loader that
evaluates a term's compact arrays with numpy the first time it is asked for.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .. import ir
from ..model import CompiledModel, RewardParts
from . import checks, jit
from .assembly import assemble_model, full_layer_bounds
from .lowering import Lowering

__all__ = ["compile_full", "validate", "numpy_verdict", "chunks", "reward_loader", "initial_codes"]

Progress = Optional[Callable[[int, int], None]]


def chunks(low: Lowering, lo: int = 0, hi: Optional[int] = None) -> list[tuple[int, int]]:
    """Ranges of state codes for kernel calls: a few per thread (for balance), not too small."""
    hi = low.n_codes if hi is None else hi
    per_state = max(low.n_actions, 1) * max(low.max_outcomes, 1)
    pieces = max(1, min(4 * jit.threads(), (hi - lo) * per_state // (1 << 16)))
    return jit.split(lo, hi, pieces)


def numpy_verdict(low: Lowering, code: int, *, init_first: bool, reverse: bool = False) -> None:
    """Evaluate, with numpy, the block of the numpy build that holds state ``code``; raises its diagnostic.

    Parameters
    ----------
    init_first:
        Check the init condition of the blocks before it first (the full build
        checks each block's init condition right after the block).
    reverse:
        The blocks are visited last first (streamed solves): no init condition
        is checked.

    Returns
    -------
    None
        When the block is clean after all: the kernel's flag was over-cautious.
    """
    ranges = list(low.block_ranges())
    for lo, hi in (reversed(ranges) if reverse else ranges):
        if lo * low.layer_size <= code < hi * low.layer_size:
            low.evaluate(low.grid_block(lo, hi), want_parts=False, want_cols=False)
            return
        if init_first and not reverse and low.ir.init_predicate is not None:
            low.initial_support(low.grid_block(lo, hi))


def compile_full(low: Lowering, kern: jit.Kernels, progress: Progress = None) -> Optional[CompiledModel]:
    """The full-product model, built by the kernels; ``None`` when the numpy evaluator should build it.

    Raises
    ------
    MdpdslError
        At the first model error, as the numpy build reports it.
    """
    mir = low.ir
    S, A = low.n_codes, low.n_actions
    ranges = chunks(low)
    terminal = np.empty(S, dtype=np.bool_)
    mask = np.empty((S, A), dtype=np.bool_)
    R = np.empty((S, A), dtype=np.float64)
    counts, code, _ = jit.run_flagged(
        lambda lo, hi, bad: kern.count(lo, hi, terminal[lo:hi], mask[lo:hi], R[lo:hi], bad), ranges)
    if progress is not None:
        progress(1, 2)
    if code is not None:
        numpy_verdict(low, code, init_first=True)
        return None
    offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
    nnz = int(offsets[-1])
    idx_dtype = low.index_dtype if max(nnz, S) < 2**31 - 1 else np.int64
    indptr = np.empty(S * A + 1, dtype=idx_dtype)
    indptr[0] = 0
    indices = np.empty(nnz, dtype=idx_dtype)
    data = np.empty(nnz, dtype=np.float64)

    start = {lo: int(offsets[k]) for k, (lo, _hi) in enumerate(ranges)}
    ends, code, _ = jit.run_flagged(
        lambda lo, hi, bad: kern.fill(lo, hi, start[lo], indptr[1 + lo * A: 1 + hi * A], indices, data, bad), ranges)
    if progress is not None:
        progress(2, 2)
    if code is not None:
        numpy_verdict(low, code, init_first=True)
        return None
    if list(ends) != [int(x) for x in offsets[1:]]:  # pragma: no cover - the two passes see the same states
        raise RuntimeError("the kernel's two passes disagree on the number of transitions")
    return _model(low, mir, indptr, indices, data, R, mask, terminal)


def initial_codes(low: Lowering) -> np.ndarray:
    """The initial support, with the checks (and diagnostics) of the numpy build."""
    if low.ir.init_predicate is None:
        return low.initial_codes()  # the product of the init sets, as the blocks would give it
    found = []
    for lo, hi in low.block_ranges():
        block = low.grid_block(lo, hi)
        found.append(block.base[block.flat(low.initial_support(block))])
    codes = np.concatenate(found) if found else np.zeros(0, dtype=np.int64)
    checks.check_initial_support(low.ir, codes)
    return codes


def _model(low: Lowering, mir: ir.ModelIR, indptr, indices, data, R, mask, terminal) -> CompiledModel:
    import scipy.sparse as sp

    S, A = low.n_codes, low.n_actions
    codes = initial_codes(low)
    P = sp.csr_array((data, indices, indptr), shape=(S * A, S))
    parts = RewardParts([t.name for t in mir.rewards], [t.tag for t in mir.rewards], S, A, grid_shape=low.shape,
                        mask=mask, loader=reward_loader(low))
    return assemble_model(low, P=P, R=R, mask=mask, terminal=terminal, init_index=codes, parts=parts,
                          layers=full_layer_bounds(low))


def reward_loader(low: Lowering) -> Callable[[str], list]:
    """``loader(name)``: a reward term's compact per-action arrays over the whole grid (numpy, no checks).

    The values are the numpy build's (the same expressions over the same
    component values); the kernels have already checked the terms where
    they matter.
    """

    def load(name: str) -> list:
        block = low.grid_block(0, low.shape[0])
        out: list = [None] * low.n_actions
        for aid in range(low.n_actions):
            ev = block.ev.with_action(aid)
            for term in low.ir.rewards:
                if term.name != name or (term.actions is not None and aid not in term.actions):
                    continue
                if isinstance(term.value, ir.Lit) and term.value.value == 0:
                    continue
                out[aid] = np.asarray(ev.value(term.value), dtype=np.float64)
        return out

    return load


def validate(low: Lowering, kern: jit.Kernels, progress: Progress = None) -> bool:
    """Run every model check with the kernels; ``False`` when the numpy evaluator should run them instead.

    Raises
    ------
    MdpdslError
        At the first model error, as the numpy checks report it.
    """
    _, code, _ = jit.run_flagged(lambda lo, hi, bad: kern.check(lo, hi, bad), chunks(low))
    if progress is not None:
        progress(1, 1)
    if code is not None:
        numpy_verdict(low, code, init_first=False)
        return False
    low.initial_codes()
    return True
