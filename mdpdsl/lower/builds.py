"""The builds: the full product, reachable states only, clock layers one by one, and checks only.

All four evaluate the same blocks (:meth:`mdpdsl.lower.Lowering.evaluate`),
so they run the same model checks and give the same rows.
"""

from __future__ import annotations

import time
from typing import Callable, Iterator, Optional

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError
from ..model import CompiledModel, RewardParts, StateCodec
from . import checks
from .assembly import Layer, assemble_model, concat_compact, full_layer_bounds, join_layers
from .lowering import BLOCK_ENTRIES, Lowering

__all__ = ["compile_ir", "validate", "iter_layers", "reachable_codes", "DEFAULT_MAX_STATES"]

#: Refuse to build full models with more states than this unless told otherwise.
DEFAULT_MAX_STATES = 50_000_000

Progress = Optional[Callable[[int, int], None]]


def compile_ir(model_ir: ir.ModelIR, *, reachable: bool = False, max_states: Optional[int] = DEFAULT_MAX_STATES,
               progress: Progress = None, kernels: Optional[str] = None) -> CompiledModel:
    """Lower a resolved model to sparse matrices.

    Parameters
    ----------
    model_ir:
        The resolved model.
    reachable:
        Build only the states reachable from the initial distribution.
    max_states:
        Refuse full-product builds above this many states (``None``: no limit).
    progress:
        Called as ``progress(done, total)`` after each block.
    kernels:
        ``"auto"``, ``"always"`` or ``"never"``: evaluate with generated
        kernels (:mod:`mdpdsl.lower.jit`; default ``$MDPDSL_KERNELS`` or
        ``auto``).  Both ways give identical models and diagnostics.
    """
    # ``build_seconds`` measures the build, not loading scipy.sparse (~0.25 s once per process).
    import scipy.sparse  # noqa: F401

    t0 = time.perf_counter()
    low = Lowering(model_ir)
    if reachable:
        model = _compile_reachable(low, max_states, progress)
    else:
        low.check_size(max_states)
        model = _kernel_build(low, kernels, progress) or _compile_full(low, progress)
    model.build_seconds = time.perf_counter() - t0
    checks.check_discount_cycles(model_ir, model)
    return model


def _kernels(low: Lowering, kernels: Optional[str]):
    """The model's generated kernels when they should be used (``None``: use the numpy evaluator)."""
    from . import jit

    return jit.load(low) if jit.wanted(low, kernels) else None


def _kernel_build(low: Lowering, kernels: Optional[str], progress: Progress) -> Optional[CompiledModel]:
    kern = _kernels(low, kernels)
    if kern is None:
        return None
    from . import jit
    from .kernelbuild import compile_full

    try:
        return compile_full(low, kern, progress)
    except jit.KernelFailure:
        if jit.setting(kernels) == "always":
            raise
        return None  # the numpy evaluator builds it


def _compile_full(low: Lowering, progress: Progress) -> CompiledModel:
    mir = low.ir
    S, A = low.n_codes, low.n_actions
    ranges = list(low.block_ranges())
    layers: list[Layer] = []
    init_codes = []
    for i, (lo, hi) in enumerate(ranges):
        block = low.grid_block(lo, hi)
        layers.append(low.block_layer(block, low.evaluate(block)))
        init_codes.append(block.base[block.flat(low.initial_support(block))])
        if progress is not None:
            progress(i + 1, len(ranges))
    block_parts = [lay.parts for lay in layers]
    labels = join_labels(mir, [lay.labels for lay in layers])
    P, R, mask, terminal = join_layers(layers, S, A, low.index_dtype)
    codes = np.concatenate(init_codes) if init_codes else np.zeros(0, dtype=np.int64)
    checks.check_initial_support(mir, codes)
    parts = RewardParts([t.name for t in mir.rewards], [t.tag for t in mir.rewards], S, A, grid_shape=low.shape, mask=mask)
    sizes = [hi - lo for lo, hi in ranges]
    for name in dict.fromkeys(t.name for t in mir.rewards):
        for a in range(A):
            arrs = [bp[name][a] for bp in block_parts]
            if any(x is not None for x in arrs):
                parts.set(name, a, concat_compact(arrs, sizes, low.shape))
    return assemble_model(low, P=P, R=R, mask=mask, terminal=terminal, init_index=codes, parts=parts,
                          layers=full_layer_bounds(low), labels=labels)


def join_labels(mir: ir.ModelIR, per_block: list) -> dict:
    """Label name -> ``(S,)`` over the whole model, from each block's labels in state order."""
    return {lab.name: np.concatenate([b[lab.name] for b in per_block]) if per_block else np.zeros(0, dtype=np.bool_)
            for lab in mir.labels}


def _batch_size(low: Lowering) -> int:
    """States per batch block of a reachable build (about :data:`BLOCK_ENTRIES` entries)."""
    return max(1, BLOCK_ENTRIES // max(low.n_actions * low.max_outcomes, 1))


def reachable_codes(low: Lowering, init: np.ndarray, max_states: Optional[int], progress: Progress = None) -> np.ndarray:
    """Sorted codes of the states reachable from ``init`` (frontier expansion, checks on every state).

    Raises
    ------
    MdpdslError
        ``E600`` once more than ``max_states`` states are reachable; any model error of the states found.
    """
    known = np.unique(init)
    frontier = known
    chunk = _batch_size(low)
    rounds = 0
    while frontier.size:
        found = []
        for s in range(0, frontier.size, chunk):
            res = low.evaluate(low.batch_block(frontier[s:s + chunk]), want_parts=False)
            found.append(np.unique(res.cols[res.entries]))
        new = np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)
        new = new[~np.isin(new, known, assume_unique=True)]
        known = np.union1d(known, new)
        frontier = new
        rounds += 1
        checks.check_reachable_count(low.ir, known.size, max_states)
        if progress is not None:
            progress(rounds, 0)
    return known


def _compile_reachable(low: Lowering, max_states: Optional[int], progress: Progress) -> CompiledModel:
    import scipy.sparse as sp

    mir = low.ir
    A = low.n_actions
    init = low.initial_codes()
    codes = reachable_codes(low, init, max_states, progress)
    codec = StateCodec(low.specs, low.order, codes)
    S = codes.size
    R = np.empty((S, A), dtype=np.float64)
    mask = np.empty((S, A), dtype=np.bool_)
    terminal = np.empty(S, dtype=np.bool_)
    parts = RewardParts([t.name for t in mir.rewards], [t.tag for t in mir.rewards], S, A)
    part_cols: dict[str, list] = {t.name: [np.zeros(S) for _ in range(A)] for t in mir.rewards}
    pieces, block_labels = [], []
    chunk = _batch_size(low)
    for s in range(0, S, chunk):
        block = low.batch_block(codes[s:s + chunk])
        res = low.evaluate(block)
        block_labels.append(res.labels)
        pieces.append(low.csr_rows(res, S, remap=codec.index_of_code))
        R[s:s + block.n] = res.R
        mask[s:s + block.n] = res.mask
        terminal[s:s + block.n] = res.terminal
        for name, per_action in res.parts.items():
            for a, arr in enumerate(per_action):
                if arr is not None:
                    part_cols[name][a][s:s + block.n] = np.broadcast_to(arr, (block.n,)) * res.mask[:, a]
    for name, cols_ in part_cols.items():
        for a, col in enumerate(cols_):
            parts.set(name, a, col)
    P = sp.csr_array(sp.vstack(pieces, format="csr")) if pieces else sp.csr_array((0, 0))
    init_index = codec.index_of_code(np.unique(init))
    layer_bounds = None
    clock = mir.clock
    if clock is not None:
        layer_of = codes // low.layer_size
        layer_bounds = np.searchsorted(layer_of, np.arange(low.shape[0] + 1), side="left").astype(np.int64)
    return assemble_model(low, P=P, R=R, mask=mask, terminal=terminal, init_index=init_index, parts=parts,
                          layers=layer_bounds, labels=join_labels(mir, block_labels), codec=codec, reachable_only=True)


def validate(model_ir: ir.ModelIR, *, max_states: Optional[int] = DEFAULT_MAX_STATES, progress: Progress = None,
             kernels: Optional[str] = None) -> None:
    """Run every model check of a full build without assembling matrices (``kernels``: see :func:`compile_ir`).

    Raises
    ------
    MdpdslError
        At the first model error (with an example state).
    """
    low = Lowering(model_ir)
    low.check_size(max_states)
    if model_ir.discount >= 1.0 and model_ir.clock is None:
        compile_ir(model_ir, max_states=max_states, kernels=kernels)  # the γ = 1 check needs the transition graph
        return
    kern = _kernels(low, kernels)
    if kern is not None:
        from . import jit
        from .kernelbuild import validate as kernel_validate

        try:
            if kernel_validate(low, kern, progress):
                return
        except jit.KernelFailure:
            if jit.setting(kernels) == "always":
                raise
    ranges = list(low.block_ranges())
    for i, (lo, hi) in enumerate(ranges):
        low.evaluate(low.grid_block(lo, hi), want_parts=False, want_cols=False)
        if progress is not None:
            progress(i + 1, len(ranges))
    low.initial_codes()


def iter_layers(model_ir: ir.ModelIR, *, reverse: bool = False) -> Iterator[Layer]:
    """Yield the model one clock layer at a time (states of layer t only lead to later layers).

    Concatenating the layers' rows in order gives exactly the full build.

    Raises
    ------
    MdpdslError
        ``E801`` if the model has no clock.
    """
    low = Lowering(model_ir)
    if model_ir.clock is None:
        raise MdpdslError(Diagnostic("E801", "the model has no clock, so it cannot be built layer by layer",
                                     model_ir.spans.get("model"), model_ir.path,
                                     hint="mark a strictly increasing component 'clock'"), {model_ir.path: model_ir.text})
    rng = range(low.shape[0] - 1, -1, -1) if reverse else range(low.shape[0])
    for t in rng:
        yield low.layer(t)
