"""``matrixfree``: exact solves that never build the transition matrix.

Given the model text (a resolved :class:`~mdpdsl.ir.ModelIR`), the model's
generated kernels (:mod:`mdpdsl.lower.jit`) evaluate each state's actions,
successors and rewards on the fly while backing it up:

- with a clock, *backward induction* over the clock layers, last first: each
  layer's values are computed from the values of the layers its clock
  updates lead to, which are kept only until their last reader is done —
  memory is the live layers' values, the int8 actions and the values asked
  for (``keep_values``);
- without one, *value iteration*: Jacobi sweeps over all states, each state's
  transitions recomputed every sweep, stopped by the rule of ``vi`` (the
  a-priori bound ``gamma / (1 - gamma) * max|V_k - V_{k-1}|`` at most ``tol``,
  default ``1e-8``) — except for models with outcome families, whose many
  outcomes per state would be evaluated again every sweep: those build the
  matrix once (with the kernels) and run ``vi`` on it, while it takes at most
  :data:`FAMILY_MATRIX_MAX_BYTES`.

Successors are summed in CSR order (sorted, equal successors merged) with the
arithmetic of the CSR kernels, so the values and actions are those of
``backward`` and ``vi`` on the compiled model, bit for bit.  Models too small
to repay numba (or that the generator declines) are evaluated block by block
with the numpy evaluator instead, and backed up with numpy — the same
arithmetic again.  Model errors are reported as the numpy build reports
them.  Given a compiled model (matrices already built), the backend runs the
matrix algorithms (``backward`` with a clock, else ``vi``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..ir import ModelIR
from ..model import CompiledModel
from ..policy import LayerValues, Policy
from .base import Backend, SolveOptions

__all__ = ["MatrixFree", "BACKENDS"]


class MatrixFree(Backend):
    name = "matrixfree"
    summary = ("exact, without building P: backward induction over clock layers (else value iteration) evaluating "
               "the model's generated kernels on the fly")
    streaming = True

    def solve_model(self, model: CompiledModel, opts: SolveOptions) -> Policy:
        """Matrices are built already: solve them with ``backward`` (clock) or ``vi``."""
        from .exact import BackwardInduction, ValueIteration

        inner = BackwardInduction() if model.layers is not None else ValueIteration()
        policy = inner.solve_model(model, opts)
        policy.backend = self.name
        policy.info["matrices"] = True
        return policy

    def solve_ir(self, model_ir: ModelIR, opts: SolveOptions) -> Policy:
        """Solve from the model text without materialising the transition matrix."""
        from ..lower import Lowering, jit

        low = Lowering(model_ir)
        if model_ir.clock is not None:
            try:
                return _Backward(low, opts, self.name, _kernels(low)).run()
            except (_NumpyInstead, jit.KernelFailure) as exc:
                if isinstance(exc, jit.KernelFailure) and jit.setting() == "always":
                    raise
                return _Backward(low, opts, self.name, None).run()
        if model_ir.discount >= 1.0:
            # Discount 1 needs the check that every run ends (E409), on the transition graph.
            from ..lower import compile_ir

            return self.solve_model(compile_ir(model_ir, max_states=None), opts)
        return _value_iteration(low, opts, self.name)


BACKENDS = (MatrixFree,)


def _kernels(low):
    from ..lower import jit

    return jit.load(low) if jit.wanted(low) else None


def _dense_rows(low, lo: int, hi: int, with_init: bool = False):
    """The numpy evaluator's rows of outermost digits ``lo..hi-1``, successors in CSR order."""
    from ..lower.assembly import canonical_outcomes

    block = low.grid_block(lo, hi)
    res = low.evaluate(block, want_parts=False)
    cols, probs, entries = res.cols, res.probs, res.entries
    if cols.shape[-1] > 1:
        cols, probs, entries = canonical_outcomes(cols, probs, entries)
    init = block.base[block.flat(low.initial_support(block))] if with_init else None
    return cols, probs, entries, res.R, res.mask, init


# --------------------------------------------------------------------- backward induction over clock layers


class _Backward:
    """Backward induction over the clock layers of a :class:`~mdpdsl.lower.Lowering`."""

    def __init__(self, low, opts: SolveOptions, name: str, kern):
        extra = opts.extra
        self.low, self.opts, self.name, self.kern = low, opts, name, kern
        self.mir = low.ir
        self.S, self.A, self.L = low.n_codes, low.n_actions, low.layer_size
        self.n_layers = low.shape[0]
        keep = extra.get("keep_values", "auto")
        if keep == "auto":
            keep = "all" if self.S <= 50_000_000 else "initial"
        if keep not in ("all", "initial"):
            raise MdpdslError(Diagnostic("E804", f"--keep-values must be 'all' or 'initial', not '{keep}'"))
        self.keep = keep
        self.keep_layers = tuple(int(u) for u in extra.get("keep_layers", ()))
        self.actions_dir = extra.get("actions_dir")
        self.gamma = self.mir.discount

    def run(self) -> Policy:
        t0 = time.perf_counter()
        low = self.low
        init = low.initial_codes()
        kern = self.kern
        wanted = set(range(self.n_layers)) if self.keep == "all" else (
            {int(u) for u in np.unique(init // self.L)} | set(self.keep_layers))
        store = _LayerStore(low, self.keep == "all", wanted)
        dtype = np.int8 if self.A < 127 else np.int16
        if self.actions_dir is not None:
            out_dir = Path(self.actions_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            actions = None
        else:
            out_dir, actions = None, np.empty(self.S, dtype=dtype)  # every state's action is written
        done = 0
        for lo_t, hi_t in reversed(list(low.block_ranges())):
            layers = range(hi_t - 1, lo_t - 1, -1)
            if kern is not None:
                self._kernel_block(kern, store, layers, actions, out_dir, dtype)
            else:
                self._numpy_block(store, lo_t, hi_t, actions, out_dir, dtype)
            done += len(layers)
            if self.opts.progress is not None:
                self.opts.progress(done, self.n_layers)
        return self._policy(store, init, actions, out_dir, dtype, kern is not None, time.perf_counter() - t0)

    def _kernel_block(self, kern, store, layers, actions, out_dir, dtype) -> None:
        """Back up a block's layers with the kernels (a flag: the numpy diagnostic, or :class:`_NumpyInstead`)."""
        from ..lower import jit, kernelbuild

        L = self.L
        for t in layers:
            V_t = store.open(t)
            pol_t = actions[t * L:(t + 1) * L] if actions is not None else np.empty(L, dtype=dtype)
            ranges = jit.split(t * L, (t + 1) * L, max(1, min(2 * jit.threads(), L // 4096)))
            _, code, kind = jit.run_flagged(self._layer_backup(kern, store, t, V_t, pol_t), ranges)
            if code is not None:
                if kind == 2:
                    _unreached_layer(self.mir)
                kernelbuild.numpy_verdict(self.low, code, init_first=False, reverse=True)
                raise _NumpyInstead()
            self._finish(store, t, pol_t, out_dir, dtype)

    def _layer_backup(self, kern, store, t: int, V_t, pol_t) -> Callable:
        first = t * self.L

        def backup(lo, hi, bad):
            a, b = lo - first, hi - first
            return kern.backup(lo, hi, self.gamma, store.values, store.base, V_t[a:b], pol_t[a:b], bad)

        return backup

    def _numpy_block(self, store, lo_t: int, hi_t: int, actions, out_dir, dtype) -> None:
        from . import layerops

        L = self.L
        cols, probs, entries, R, mask, _ = _dense_rows(self.low, lo_t, hi_t)
        for t in range(hi_t - 1, lo_t - 1, -1):
            a, b = (t - lo_t) * L, (t - lo_t + 1) * L
            V_t = store.open(t)
            V, pol = layerops.backup_dense(cols[a:b], None if probs is None else probs[a:b], entries[a:b], R[a:b],
                                           mask[a:b], self.gamma, store.reader(self.mir))
            V_t[:] = V
            pol_t = actions[t * L:(t + 1) * L] if actions is not None else np.empty(L, dtype=dtype)
            pol_t[:] = pol
            self._finish(store, t, pol_t, out_dir, dtype)

    def _finish(self, store, t: int, pol_t, out_dir, dtype) -> None:
        if out_dir is not None:
            np.save(out_dir / f"actions_{t:05d}.npy", pol_t.astype(dtype, copy=False))
        store.close(t)

    def _policy(self, store, init, actions, out_dir, dtype, kernels: bool, seconds: float) -> Policy:
        low = self.low
        values = store.result(self.S)
        info = {"streamed": True, "matrix_free": True, "kernels": kernels, "keep_values": self.keep,
                "peak_live_layers": store.peak}
        if out_dir is not None:
            info["actions_dir"] = str(out_dir)
            actions = np.zeros(0, dtype=dtype)
        return Policy(values=values, actions=actions, backend=self.name, iterations=self.n_layers, residual=0.0,
                      converged=True, guarantee="exact (backward induction over clock layers, matrix-free)",
                      error_bound=0.0, seconds=seconds, codec=low.codec,
                      action_names=[a.name for a in self.mir.actions], discount=self.gamma, model_name=self.mir.name,
                      init_index=init, init_prob=np.full(init.size, 1.0 / init.size),
                      init_defaults=low.codec.constant_digits(init), info=info)


def _unreached_layer(mir) -> None:  # pragma: no cover - the clock analysis over-approximates the successors
    raise MdpdslError(Diagnostic("E404", "a transition reaches a clock layer the clock updates do not allow",
                                 mir.spans.get("model"), mir.path))


class _LayerStore:
    """The values of the clock layers still to be read, in slots of one buffer the kernels index.

    ``base[u]`` is the offset of layer ``u``'s values in :attr:`values`
    (``-1``: not held).  With ``keep_all`` every layer has its own slot (the
    buffer is the values of every state); otherwise a layer's slot is reused
    once the last layer that reads it is done, and the layers asked for are
    copied out.
    """

    def __init__(self, low, keep_all: bool, wanted: set):
        n, L = low.shape[0], low.layer_size
        self.L, self.keep_all, self.wanted = L, keep_all, wanted
        self.kept: dict[int, np.ndarray] = {}
        self.base = np.full(n, -1, dtype=np.int64)
        self.readers_left: dict[int, int] = {}
        self.frees_after: dict[int, list] = {}
        if keep_all:
            self.values = np.zeros(n * L)
            self.slots_free: list[int] = []
            self.peak = n
            return
        # Which layers does each layer read?  A layer's slot is freed after its last (lowest) reader.
        last_reader: dict[int, int] = {}
        for t in range(n):
            for u in low.clock_successors(t):
                u = int(u)
                if u != t:
                    last_reader[u] = min(last_reader.get(u, n), t)
        for u, t in last_reader.items():
            self.frees_after.setdefault(t, []).append(u)
        self.unread = {u for u in range(n) if u not in last_reader}
        live, peak = set(), 0
        for t in range(n - 1, -1, -1):
            live.add(t)
            peak = max(peak, len(live))
            live -= set(self.frees_after.get(t, ()))
            if t in self.unread:
                live.discard(t)
        self.peak = peak
        self.values = np.empty(max(peak, 1) * L)  # a slot is written before anything reads it
        self.slots_free = list(range(max(peak, 1) - 1, -1, -1))

    def open(self, t: int) -> np.ndarray:
        """The buffer to write layer ``t``'s values into."""
        L = self.L
        slot = t if self.keep_all else self.slots_free.pop()
        self.base[t] = slot * L
        return self.values[slot * L:(slot + 1) * L]

    def close(self, t: int) -> None:
        """Layer ``t`` is done: keep it if asked for, free the layers nothing reads any more."""
        if self.keep_all:
            return
        L = self.L
        if t in self.wanted:
            self.kept[t] = self.values[self.base[t]:self.base[t] + L].copy()
        for u in list(self.frees_after.get(t, ())) + ([t] if t in self.unread else []):
            if self.base[u] >= 0:
                self.slots_free.append(int(self.base[u]) // L)
                self.base[u] = -1

    def reader(self, mir):
        """``read(codes, valid) -> values`` of successors, for the numpy backups."""

        def read(codes, valid):
            codes = np.where(valid, codes, 0)
            u = codes // self.L
            pos = self.base[u]
            if (valid & (pos < 0)).any():
                _unreached_layer(mir)
            return self.values[np.where(valid, pos + codes - u * self.L, 0)]

        return read

    def result(self, S: int):
        if self.keep_all:
            return self.values
        return LayerValues(S, self.L, self.kept)


# --------------------------------------------------------------------- value iteration without a clock


def _value_iteration(low, opts: SolveOptions, name: str) -> Policy:
    from ..lower.jit import KernelFailure
    from ..lower.jit import setting as jit_setting

    t0 = time.perf_counter()
    tol = 1e-8 if opts.tol is None else opts.tol
    max_iter = 100_000 if opts.max_iter is None else opts.max_iter
    kern = _kernels(low)
    init = None
    if kern is not None and _families_cheaper_as_matrix(low):
        return _compiled(low, opts, name, kernels=None)
    if kern is not None:
        sweep = _kernel_sweeper(low, kern)
    else:
        from . import layerops

        if not layerops.use_numpy(low.n_codes * max(low.n_actions, 1) * low.max_outcomes):
            return _compiled(low, opts, name)  # too big for numpy rows, and no kernels: the CSR algorithm
        sweep, init = _numpy_sweeper(low)
    gamma = low.ir.discount
    V, pol = np.zeros(low.n_codes), np.full(low.n_codes, -1, dtype=np.int64)
    it, residual, converged = 0, np.inf, False
    for it in range(1, max_iter + 1):
        try:
            V_new, pol, residual = sweep(V)
        except (_NumpyInstead, KernelFailure) as exc:
            if isinstance(exc, KernelFailure) and jit_setting() == "always":
                raise
            return _compiled(low, opts, name)
        if init is None:
            from ..lower.kernelbuild import initial_codes

            init = initial_codes(low)  # after the first sweep's checks, as the full build orders them
        V = V_new
        if opts.progress is not None:
            opts.progress(it, max_iter)
        bound = gamma / (1.0 - gamma) * residual if gamma < 1.0 else None
        if residual == 0.0 or (bound is not None and bound <= tol) or (bound is None and residual <= tol):
            converged = True
            break
    from .exact import vi_guarantee

    guarantee, err = vi_guarantee(gamma, residual, converged, tol)
    dtype = np.int8 if low.n_actions < 127 else np.int16
    mir = low.ir
    return Policy(values=V, actions=pol.astype(dtype), backend=name, iterations=it, residual=float(residual),
                  converged=converged, guarantee=guarantee, error_bound=err, seconds=time.perf_counter() - t0,
                  codec=low.codec, action_names=[a.name for a in mir.actions], discount=gamma, model_name=mir.name,
                  init_index=init, init_prob=np.full(init.size, 1.0 / init.size),
                  init_defaults=low.codec.constant_digits(init), info={"matrix_free": True, "kernels": kern is not None})


#: Largest matrix (its transitions' bytes, ~16 per outcome slot) a model with outcome families is solved on
#: instead of matrix-free: above it the backend keeps its promise not to build P (and the memory estimate,
#: which counts only values for this backend, stays true).
FAMILY_MATRIX_MAX_BYTES = 256 << 20


def _families_cheaper_as_matrix(low) -> bool:
    """An outcome family is many outcomes per state, which every sweep would evaluate and merge again
    (jack_car_rental: 441 per action, ~0.3 s a sweep): a small enough matrix, built once by the kernels,
    is cheaper."""
    if not any(o.family is not None for a in low.ir.actions for o in a.outcomes):
        return False
    slots = float(low.n_codes) * max(low.n_actions, 1) * max(low.max_outcomes, 1)
    return slots * 16 <= FAMILY_MATRIX_MAX_BYTES


def _compiled(low, opts: SolveOptions, name: str, kernels: Optional[str] = "never") -> Policy:
    """The CSR algorithm on the compiled model (built by the numpy evaluator, or as ``kernels`` says)."""
    from ..lower import compile_ir

    return MatrixFree().solve_model(compile_ir(low.ir, max_states=None, kernels=kernels), opts)


def _kernel_sweeper(low, kern) -> Callable:
    """``sweep(V) -> (V_new, actions, residual)`` by the kernels (:class:`_NumpyInstead` on an unconfirmed flag)."""
    from ..lower import jit, kernelbuild

    S = low.n_codes
    ranges = kernelbuild.chunks(low)
    spare = [np.empty(S)]
    pol = np.empty(S, dtype=np.int64)
    gamma = low.ir.discount

    def sweep(V):
        V_new = spare.pop()
        res, code, _ = jit.run_flagged(lambda lo, hi, bad: kern.sweep(lo, hi, gamma, V, V_new, pol, bad), ranges)
        if code is not None:
            kernelbuild.numpy_verdict(low, code, init_first=True)
            raise _NumpyInstead()
        spare.append(V)
        return V_new, pol, float(max(res)) if res else 0.0

    return sweep


class _NumpyInstead(Exception):
    """A kernel flag that the numpy checks do not confirm (never seen in practice)."""


def _numpy_sweeper(low):
    """``sweep(V)`` over numpy rows of every state (tiny models), and the initial support."""
    from . import layerops

    pieces = [_dense_rows(low, lo, hi, with_init=True) for lo, hi in low.block_ranges()]
    cols, probs, entries, R, mask = (None if any(p[k] is None for p in pieces) else np.concatenate([p[k] for p in pieces])
                                     for k in range(5))
    init = np.concatenate([p[5] for p in pieces]) if pieces else np.zeros(0, dtype=np.int64)
    from ..lower.checks import check_initial_support

    check_initial_support(low.ir, init)
    gamma = low.ir.discount

    def sweep(V):
        V_new, pol = layerops.backup_dense(cols, probs, entries, R, mask, gamma, lambda c, e: V[np.where(e, c, 0)])
        return V_new, pol, float(np.max(np.abs(V_new - V))) if V.size else 0.0

    return sweep, init
