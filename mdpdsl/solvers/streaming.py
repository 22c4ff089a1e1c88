"""Exact backward induction that never holds the whole model: one clock layer at a time.

Layers are built from the IR last-first (in blocks of consecutive layers when
they are small), backed up with the numba kernel, and dropped.  The values of
a layer are kept only while some layer still to be processed can reach it
(found from the clock updates before the pass), so memory is one layer wide
plus the layers it can reach — plus what the result needs: the values of the
layers asked for (by default the initial ones) and the actions of every state
(``int8``), optionally written to disk layer by layer instead.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write, make_directory
from ..lower.llvmpages import release_llvm_pages
from ..policy import LayerValues, Policy

__all__ = ["solve_streamed"]


def solve_streamed(low, model_ir, *, keep: str = "auto", keep_layers=(), actions_dir: Optional[str] = None,
                   progress=None, backend_name: str = "backward") -> Policy:
    """Backward induction over the clock layers of ``low`` (a :class:`~mdpdsl.lower.Lowering`)."""
    from . import layerops

    small = layerops.use_numpy(low.n_codes * low.n_actions * low.max_outcomes)
    t0 = time.perf_counter()
    S, A, L = low.n_codes, low.n_actions, low.layer_size
    gamma = model_ir.discount
    n_layers = low.shape[0]
    init = low.initial_codes()
    keep, wanted = _kept_layers(low, init, keep, keep_layers)
    # Which layers does each layer reach?  Values are dropped after their last reader.
    reaches = {t: low.clock_successors(t) for t in range(n_layers)}
    last_reader = _last_readers(reaches, n_layers)
    dtype = np.int8 if A < 127 else np.int16
    out_dir = None
    if actions_dir is not None:
        out_dir = make_directory(actions_dir)
        actions = None
    else:
        actions = np.full(S, -1, dtype=dtype)
    live: dict[int, np.ndarray] = {}
    kept: dict[int, np.ndarray] = {}
    done = 0
    peak_live = 0
    for lo_t, hi_t in reversed(list(low.block_ranges())):
        block = low.dense_layer(lo_t, hi_t)
        for t in range(hi_t - 1, lo_t - 1, -1):
            buf, base = _successor_buffer(live, [int(u) for u in reaches[t] if u != t], n_layers, L)
            V_t, pol_t = _backup_layer(block, t - lo_t, L, gamma, buf, base, small, model_ir)
            if done == 0 and not small:  # the first layer loaded the kernels from numba's cache
                release_llvm_pages()
            live[t] = V_t
            if t in wanted:
                kept[t] = V_t
            if actions is not None:
                actions[t * L:(t + 1) * L] = pol_t
            else:
                layer_actions = pol_t.astype(dtype)
                atomic_write(out_dir / f"actions_{t:05d}.npy", lambda f, a=layer_actions: np.save(f, a))
            for u in list(live):
                if u != t and last_reader.get(u, -1) >= t and u not in kept:
                    del live[u]
            peak_live = max(peak_live, len(live))
            done += 1
            if progress is not None:
                progress(done, n_layers)
        del block
    values = LayerValues(S, L, kept)
    if keep == "all":
        full = np.zeros(S)
        for u, v in kept.items():
            full[u * L:(u + 1) * L] = v
        values = full
    info = {"streamed": True, "keep_values": keep, "peak_live_layers": peak_live}
    if out_dir is not None:
        info["actions_dir"] = str(out_dir)
        actions = np.zeros(0, dtype=dtype)
    defaults = low.codec.constant_digits(init)
    return Policy(values=values, actions=actions, backend=backend_name, iterations=n_layers, residual=0.0,
                  converged=True, guarantee="exact (backward induction over clock layers, streamed)", error_bound=0.0,
                  seconds=time.perf_counter() - t0, codec=low.codec, action_names=[a.name for a in model_ir.actions],
                  discount=gamma, model_name=model_ir.name, init_index=init, init_prob=np.full(init.size, 1.0 / init.size),
                  init_defaults=defaults, info=info)


def _kept_layers(low, init: np.ndarray, keep: str, keep_layers) -> tuple[str, set[int]]:
    """``keep`` with ``"auto"`` decided (``E804`` for an unknown mode), and the layers whose values the result keeps."""
    n_layers = low.shape[0]
    init_layers = set(int(u) for u in np.unique(init // low.layer_size))
    if keep == "auto":
        keep = "all" if low.n_codes <= 50_000_000 else "initial"
    if keep not in ("all", "initial"):
        raise MdpdslError(Diagnostic("E804", f"keep_values must be 'auto', 'all' or 'initial', not '{keep}'"))
    return keep, set(range(n_layers)) if keep == "all" else (init_layers | set(int(u) for u in keep_layers))


def _last_readers(reaches: dict, n_layers: int) -> dict[int, int]:
    """For each layer another layer reaches: the earliest (last processed) layer that reads its values."""
    last_reader = {}
    for t in range(n_layers):
        for u in reaches[t]:
            if u != t:
                last_reader[int(u)] = min(last_reader.get(int(u), n_layers), t)
    return last_reader


def _successor_buffer(live: dict, succ: list[int], n_layers: int, L: int) -> tuple[np.ndarray, np.ndarray]:
    """The live successor layers gathered into one buffer, and each layer's offset in it (-1: not a successor)."""
    for u in succ:
        if u not in live:  # never written (nothing reaches it from later layers): a fresh layer of zeros
            live[u] = np.zeros(L)
    buf = np.concatenate([live[u] for u in succ]) if succ else np.zeros(1)
    base = np.full(n_layers, -1, dtype=np.int64)
    for i, u in enumerate(succ):
        base[u] = i * L
    return buf, base


def _backup_layer(block, i: int, L: int, gamma: float, buf: np.ndarray, base: np.ndarray, small: bool,
                  model_ir) -> tuple[np.ndarray, np.ndarray]:
    """Values and actions of layer ``i`` of ``block`` from its successors' values (numpy when small, else numba)."""
    a, b = i * L, (i + 1) * L
    cols = block.cols[a:b]
    unit = block.probs is None
    ent = block.entries[a:b]
    bad = np.zeros(L, dtype=np.bool_)
    if small:
        from . import layerops

        read = _live_reader(buf, base, L, bad)
        V_t, pol_t = layerops.backup_dense(cols, None if unit else block.probs[a:b], ent, block.R[a:b],
                                           block.mask[a:b], gamma, read)
    else:
        from . import kernels

        V_t = np.empty(L)
        pol_t = np.empty(L, dtype=np.int64)
        probs = np.zeros((1, 1, 1)) if unit else block.probs[a:b]
        kernels.backup_dense_layered(cols, probs, ent, block.R[a:b], block.mask[a:b],
                                     gamma, buf, base, L, unit, V_t, pol_t, bad)
    if bad.any():  # pragma: no cover - the clock analysis over-approximates the successors
        raise MdpdslError(Diagnostic("E404", "a transition reaches a clock layer the clock updates do not allow",
                                     model_ir.spans.get("model"), model_ir.path))
    return V_t, pol_t


def _live_reader(buf: np.ndarray, base: np.ndarray, L: int, bad: np.ndarray):
    """``read(codes, valid)``: successor values from the live-layer buffer; flags rows reading a dropped layer in ``bad``."""

    def read(codes, valid):
        codes = np.where(valid, codes, 0)
        u = codes // L
        pos = base[u]
        miss = valid & (pos < 0)
        if miss.any():
            bad[miss.any(axis=1)] = True
        return buf[np.where(valid, np.maximum(pos, 0) + codes - u * L, 0)]

    return read
