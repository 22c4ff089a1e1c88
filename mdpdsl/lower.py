"""Stage 3: IR -> :class:`~mdpdsl.model.CompiledModel` (vectorised, sparse).

States are enumerated as mixed-radix codes (clock outermost).  Work proceeds
in *blocks*: contiguous ranges of the outermost digit, i.e. whole clock
layers.  Inside a block every guard, probability, update and reward is one
numpy expression over arrays that are singleton on every axis the expression
does not read (an obstacle map over ``x, y, t`` never touches the tracking
axes), broadcast only when the block's transition triples are materialised.
Transition rows are assembled directly in CSR order (state-major: row
``s*A + a``), so no COO sort is needed.

The same block evaluator serves three builds: the full product (default),
one clock layer at a time (:func:`iter_layers`, for streaming solvers), and
reachable-only (frontier expansion from the initial distribution, evaluating
explicit 1-D batches of states).

All model checks happen here, where the values are: updates leaving a
domain, probabilities outside [0, 1] or not summing to 1, non-terminal states
without an available action, a false ``clock`` claim, division by zero and
out-of-range table indices — each reported with an example state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterator, Optional

import numpy as np

if TYPE_CHECKING:  # scipy is imported where matrices are built (importing it costs ~0.25 s of start-up)
    import scipy.sparse as sp

from . import ir
from .errors import Diagnostic, MdpdslError, Span
from .evaluate import Evaluator
from .model import CompiledModel, ComponentSpec, RewardParts, StateCodec

__all__ = ["Lowering", "compile_ir", "iter_layers", "validate", "DEFAULT_MAX_STATES", "PROB_TOLERANCE", "Layer"]

#: Refuse to build full models with more states than this unless told otherwise.
DEFAULT_MAX_STATES = 50_000_000
#: Outcome probabilities of an action must sum to 1 within this tolerance.
PROB_TOLERANCE = 1e-9
#: Target number of (state, action, outcome) entries materialised per block.
_BLOCK_ENTRIES = 1 << 23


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


class _Block:
    """Evaluation context for a set of states (a grid block or an explicit batch)."""

    def __init__(self, lowering: "Lowering", shape: tuple, comp_value: Callable, base: np.ndarray):
        self.lowering = lowering
        self.shape = shape
        self.n = int(np.prod(shape)) if shape else 1
        self.base = base  # codes of the block's states, flat
        self.ev = Evaluator(lowering.ir.tables, comp_value)
        self.comp_value = comp_value

    def flat(self, arr, dtype=None) -> np.ndarray:
        a = np.broadcast_to(np.asarray(arr), self.shape).reshape(-1)
        return a.astype(dtype, copy=False) if dtype is not None else a

    def example(self, mask) -> dict:
        flat = np.broadcast_to(np.asarray(mask), self.shape).reshape(-1)
        pos = int(np.flatnonzero(flat)[0])
        code = int(self.base[pos])
        return self.lowering.state_of_code(code)


class Lowering:
    """Everything needed to enumerate a model's states and evaluate its IR.

    Parameters
    ----------
    model_ir:
        The resolved model.
    """

    def __init__(self, model_ir: ir.ModelIR):
        self.ir = model_ir
        comps = model_ir.components
        clock = model_ir.clock
        order = ([clock.cid] if clock is not None else []) + [c.cid for c in reversed(comps) if not c.is_clock]
        self.order = order
        self.axis = {cid: i for i, cid in enumerate(order)}
        self.shape = tuple(comps[cid].size for cid in order)
        self.specs = [
            ComponentSpec(c.name, c.kind, c.lo, c.size, tuple(c.labels) if c.labels else None, c.tag, c.is_clock, c.family, c.index)
            for c in comps
        ]
        self.codec = StateCodec(self.specs, order)
        self.strides = self.codec.strides
        self.n_codes = self.codec.n_codes
        self.layer_size = int(np.prod(self.shape[1:])) if len(self.shape) > 1 else 1
        self.n_actions = len(model_ir.actions)
        self.max_outcomes = max((len(a.outcomes) for a in model_ir.actions), default=1)
        self.index_dtype = np.int32 if self.n_codes * max(self.n_actions, 1) * self.max_outcomes < 2**31 - 1 else np.int64

    # ---------------------------------------------------------------- states
    def state_of_code(self, code: int) -> dict:
        out = {}
        for c, spec in zip(self.ir.components, self.specs):
            d = (code // int(self.strides[c.cid])) % c.size
            out[c.name] = spec.value(d)
        return out

    def size_report(self) -> list[tuple[str, int]]:
        """Component families by the factor they contribute to the state count, largest first."""
        fams: dict[str, int] = {}
        for c in self.ir.components:
            fams[c.family] = fams.get(c.family, 1) * c.size
        return sorted(fams.items(), key=lambda kv: -kv[1])

    def check_size(self, max_states: Optional[int]):
        if max_states is None or self.n_codes <= max_states:
            return
        parts = ", ".join(f"{name} ({n:,})" for name, n in self.size_report()[:4])
        raise MdpdslError(Diagnostic(
            "E600", f"the model has {self.n_codes:,} states, more than --max-states {max_states:,}",
            self.ir.spans.get("model"), self.ir.path,
            notes=(f"largest components: {parts}",),
            hint="raise --max-states, build --reachable, use a streaming backend (--backend backward) or --bilevel",
        ), {self.ir.path: self.ir.text})

    # ---------------------------------------------------------------- contexts
    def grid_block(self, lo: int, hi: int) -> _Block:
        shape = (hi - lo,) + self.shape[1:]
        comps = self.ir.components
        cache: dict[int, np.ndarray] = {}
        ndim = len(shape)

        def comp_value(cid):
            got = cache.get(cid)
            if got is not None:
                return got
            axis = self.axis[cid]
            c = comps[cid]
            digits = np.arange(shape[axis], dtype=np.int64) + (lo if axis == 0 else 0)
            vals = _digits_to_values(c, digits)
            sh = [1] * ndim
            sh[axis] = shape[axis]
            got = vals.reshape(sh)
            cache[cid] = got
            return got

        start = lo * self.layer_size
        base = np.arange(start, start + int(np.prod(shape)), dtype=np.int64)
        return _Block(self, shape, comp_value, base)

    def batch_block(self, codes: np.ndarray) -> _Block:
        codes = np.asarray(codes, dtype=np.int64)
        comps = self.ir.components
        cache: dict[int, np.ndarray] = {}

        def comp_value(cid):
            got = cache.get(cid)
            if got is None:
                c = comps[cid]
                digits = (codes // int(self.strides[cid])) % c.size
                got = _digits_to_values(c, digits)
                cache[cid] = got
            return got

        return _Block(self, (codes.size,), comp_value, codes)

    # ---------------------------------------------------------------- errors
    def fail(self, code: str, message: str, span: Optional[Span], example: Optional[dict] = None, hint=None, notes=()):
        raise MdpdslError(
            Diagnostic(code, message, span, self.ir.path, hint=hint, example_state=example, notes=tuple(notes)),
            {self.ir.path: self.ir.text},
        )

    def check_fault(self, block: _Block, ev: Evaluator, node: Optional[ir.Node], relevant, where: str):
        if node is None or isinstance(node, ir.Lit):
            return
        fault = ev.find_fault(node, relevant)
        if fault is not None:
            self.fail(fault.code, f"{fault.message} in {where}", fault.node.span or node.span, block.example(fault.mask))

    # ---------------------------------------------------------------- the block evaluator
    def evaluate(self, block: _Block, *, want_parts: bool = True, want_cols: bool = True):
        """Evaluate a block.

        Returns ``(terminal, avail, cols, probs, entries, R, parts)``: flat
        terminal mask ``(n,)``; available actions ``(n, A)``; successor codes,
        probabilities and valid-entry mask ``(n, A, O)`` (``probs`` is ``None``
        when every entry has probability 1); rewards ``(n, A)``; and each reward
        term's compact per-action arrays.
        """
        mir = self.ir
        ev = block.ev
        shape = block.shape
        n, A, O = block.n, self.n_actions, self.max_outcomes
        if mir.terminal is not None:
            self.check_fault(block, ev, mir.terminal, True, "the terminal condition")
            term = ev.value(mir.terminal)
        else:
            term = np.asarray(False)
        nonterm = ~term
        deterministic = all(len(a.outcomes) == 1 and isinstance(a.outcomes[0].prob, ir.Lit)
                            and float(a.outcomes[0].prob.value) == 1.0 for a in mir.actions)
        avail_all = np.zeros((n, A), dtype=np.bool_)
        avail_view = avail_all.reshape(shape + (A,))
        cols = probs = entries = None
        if want_cols:
            cols = np.zeros((n, A, O), dtype=self.index_dtype)
            cols_view = cols.reshape(shape + (A, O))
            if deterministic:
                entries = avail_all.reshape(n, A, 1)
            else:
                probs = np.zeros((n, A, O), dtype=np.float64)
                entries = np.zeros((n, A, O), dtype=np.bool_)
                probs_view = probs.reshape(shape + (A, O))
                entries_view = entries.reshape(shape + (A, O))
        base = block.base.reshape(shape)
        clock = mir.clock
        compact_avail = {}
        any_avail = np.asarray(False)
        for a in mir.actions:
            if a.guard is not None:
                self.check_fault(block, ev, a.guard, nonterm, f"the guard of action '{a.name}'")
                avail = ev.value(a.guard) & nonterm
            else:
                avail = nonterm
            if not np.any(avail):
                continue
            compact_avail[a.aid] = avail
            any_avail = any_avail | avail
            avail_view[..., a.aid] = avail
            total = 0.0
            for j, o in enumerate(a.outcomes):
                where = f"action '{a.name}'" + (f", outcome {j + 1}" if len(a.outcomes) > 1 else "")
                self.check_fault(block, ev, o.prob, avail, f"the probability of {where}")
                p = np.asarray(ev.value(o.prob), dtype=np.float64)
                if not isinstance(o.prob, ir.Lit):
                    bad = avail & ((p < 0) | (p > 1) | np.isnan(p))
                    if np.any(bad):
                        ex = block.example(bad)
                        val = float(np.broadcast_to(p, shape).reshape(-1)[np.flatnonzero(block.flat(bad))[0]])
                        self.fail("E402", f"the probability of {where} is {val:g}, outside [0, 1]", o.prob.span or o.span, ex)
                total = total + p
                rel = avail & (p > 0)
                if not np.any(rel):
                    continue
                delta = np.asarray(0, dtype=np.int64)
                clock_new = None
                for cid, node in o.updates.items():
                    comp = mir.components[cid]
                    self.check_fault(block, ev, node, rel, f"the update of '{comp.name}' in {where}")
                    v = ev.value(node)
                    d_new = _values_to_digits(comp, v)
                    outside = rel & ((d_new < 0) | (d_new >= comp.size))
                    if np.any(outside):
                        ex = block.example(outside)
                        pos = np.flatnonzero(block.flat(outside))[0]
                        got = np.broadcast_to(v, shape).reshape(-1)[pos]
                        self.fail("E400", f"{where} sets '{comp.name}' to {_fmt(comp, got)}, outside its domain {comp.domain_text()}",
                                  node.span or o.span, ex,
                                  hint=f"clip the update, e.g. {comp.name}' = min(max(..., {comp.lo}), {comp.lo + comp.size - 1})" if comp.kind == "range" else None)
                    d_old = _values_to_digits(comp, block.comp_value(cid))
                    delta = delta + (d_new - d_old) * int(self.strides[cid])
                    if clock is not None and cid == clock.cid:
                        clock_new = v
                if clock is not None:
                    old = block.comp_value(clock.cid)
                    new = old if clock_new is None else clock_new
                    bad = rel & ~(new > old)
                    if np.any(bad):
                        ex = block.example(bad)
                        kept = "keeps it" if clock_new is None else "does not increase it"
                        self.fail("E404", f"'{clock.name}' is declared clock, but {where} {kept}", o.span, ex,
                                  hint=f"a clock must strictly increase on every transition out of a non-terminal state (e.g. {clock.name}' = {clock.name} + 1), or drop 'clock'")
                if want_cols:
                    np.add(base, delta, out=cols_view[..., a.aid, j], casting="unsafe")
                    if not deterministic:
                        probs_view[..., a.aid, j] = p
                        entries_view[..., a.aid, j] = rel
            if not all(isinstance(o.prob, ir.Lit) for o in a.outcomes) or len(a.outcomes) > 1:
                off = avail & (np.abs(total - 1.0) > PROB_TOLERANCE)
                if np.any(off):
                    ex = block.example(off)
                    pos = np.flatnonzero(block.flat(off))[0]
                    val = float(np.broadcast_to(total, shape).reshape(-1)[pos])
                    span = a.outcomes[0].span.merge(a.outcomes[-1].span) if a.outcomes else a.span
                    self.fail("E401", f"the probabilities of action '{a.name}' sum to {val:.12g}, not 1", span, ex,
                              hint=f"outcome probabilities must sum to 1 (tolerance {PROB_TOLERANCE:g}) wherever the action is available")
        # Every non-terminal state needs an action.
        stuck = nonterm & ~any_avail
        if np.any(stuck):
            ex = block.example(stuck)
            span = mir.spans.get("terminal") or (mir.actions[0].span if mir.actions else None)
            guarded = [f"'{a.name}' (line {(a.guard_span or a.span).line})" for a in mir.actions]
            more = f" and {len(guarded) - 5} more" if len(guarded) > 5 else ""
            self.fail("E403", "a non-terminal state has no available action", span, ex,
                      notes=(f"the guard of every action is false here: {', '.join(guarded[:5])}{more}",),
                      hint="make the state terminal (terminal when ...) or give it an action whose guard holds")
        # Rewards.
        R = np.zeros((n, A), dtype=np.float64)
        R_view = R.reshape(shape + (A,))
        parts: dict[str, list] = {t.name: [None] * A for t in mir.rewards}
        for aid, avail in compact_avail.items():
            eva = ev.with_action(aid)
            acc = None
            for rt in mir.rewards:
                if rt.actions is not None and aid not in rt.actions:
                    continue
                if isinstance(rt.value, ir.Lit) and rt.value.value == 0:
                    continue
                self.check_fault(block, eva, rt.value, avail, f"reward '{rt.name}'")
                val = np.asarray(eva.value(rt.value), dtype=np.float64)
                if want_parts:
                    parts[rt.name][aid] = val
                acc = val if acc is None else acc + val
            if acc is not None:
                R_view[..., aid] = np.where(avail, acc, 0.0) if avail.ndim else (acc if bool(avail) else 0.0)
        return block.flat(term, np.bool_).copy(), avail_all, cols, probs, entries, R, parts

    # ---------------------------------------------------------------- assembly
    def csr_rows(self, cols, probs, entries, n_cols: int, remap: Optional[Callable] = None) -> sp.csr_array:
        """CSR rows (state-major) from ``(n, A, O)`` outcome arrays (``probs=None``: all 1)."""
        import scipy.sparse as sp

        n, A, O = cols.shape
        if O > 1:
            key = np.where(entries, cols.astype(np.int64), np.iinfo(np.int64).max)
            order = np.argsort(key, axis=-1, kind="stable")
            cols = np.take_along_axis(key, order, axis=-1)
            probs = np.take_along_axis(np.where(entries, probs, 0.0), order, axis=-1)
            entries = np.take_along_axis(entries, order, axis=-1)
            for j in range(O - 1, 0, -1):
                dup = entries[..., j] & entries[..., j - 1] & (cols[..., j] == cols[..., j - 1])
                if dup.any():
                    probs[..., j - 1] += np.where(dup, probs[..., j], 0.0)
                    entries[..., j] &= ~dup
        flat_entries = entries.reshape(-1)
        nnz = int(np.count_nonzero(flat_entries))
        idx_dtype = self.index_dtype if max(nnz, n_cols) < 2**31 - 1 else np.int64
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

    def block_ranges(self, lo: int = 0, hi: Optional[int] = None) -> Iterator[tuple[int, int]]:
        hi = self.shape[0] if hi is None else hi
        per_layer = max(self.layer_size * max(self.n_actions, 1) * self.max_outcomes, 1)
        step = max(1, _BLOCK_ENTRIES // per_layer)
        for s in range(lo, hi, step):
            yield s, min(hi, s + step)

    def layer(self, lo: int, hi: Optional[int] = None) -> Layer:
        """Build the rows of outermost-digit values ``lo..hi-1`` (clock layers, if there is a clock)."""
        hi = lo + 1 if hi is None else hi
        block = self.grid_block(lo, hi)
        term, avail, cols, probs, entries, R, parts = self.evaluate(block)
        P = self.csr_rows(cols, probs, entries, self.n_codes)
        start = lo * self.layer_size
        return Layer(start, start + block.n, P, R, avail, term, parts)

    def dense_layer(self, lo: int, hi: Optional[int] = None) -> "DenseLayer":
        """Like :meth:`layer`, but fixed-width: ``(n, A, O)`` successor codes, no CSR assembly.

        For deterministic models (``probs is None``) each available action has
        exactly one successor, so the arrays are all a kernel needs.
        """
        hi = lo + 1 if hi is None else hi
        block = self.grid_block(lo, hi)
        term, avail, cols, probs, entries, R, _parts = self.evaluate(block, want_parts=False)
        start = lo * self.layer_size
        return DenseLayer(start, start + block.n, cols, probs, entries, R, avail, term)

    def clock_successors(self, t: int) -> np.ndarray:
        """Clock digits that states of clock layer ``t`` can move to (from the IR, no matrices built)."""
        mir = self.ir
        clock = mir.clock
        block = self.grid_block(t, t + 1)
        ev = block.ev
        term = ev.value(mir.terminal) if mir.terminal is not None else np.asarray(False)
        out = set()
        with np.errstate(all="ignore"):
            for a in mir.actions:
                avail = (ev.value(a.guard) & ~term) if a.guard is not None else ~term
                if not np.any(avail):
                    continue
                for o in a.outcomes:
                    p = np.asarray(ev.value(o.prob), dtype=np.float64)
                    rel = np.asarray(avail & (p > 0))
                    if not rel.any():
                        continue
                    node = o.updates.get(clock.cid)
                    if node is None:
                        out.add(t)
                        continue
                    # Broadcast only over the axes the two compact arrays read, not the whole layer.
                    v, rel = np.broadcast_arrays(np.asarray(ev.value(node)), rel)
                    out.update(int(x) - clock.lo for x in np.unique(v[rel]))
        return np.array(sorted(out), dtype=np.int64)

    # ---------------------------------------------------------------- initial distribution
    def initial_support(self, block: _Block) -> np.ndarray:
        """Boolean mask (block shape, compact) of the initial support."""
        mir = self.ir
        mask = np.asarray(True)
        for c in mir.components:
            vals = block.comp_value(c.cid)
            digits = _values_to_digits(c, vals)
            if c.init is not None:
                m = np.isin(digits, c.init)
            elif mir.init_predicate is None:
                m = digits == 0
            else:
                continue
            mask = mask & m
        if mir.init_predicate is not None:
            self.check_fault(block, block.ev, mir.init_predicate, mask, "the init condition")
            mask = mask & block.ev.value(mir.init_predicate)
        return mask

    def initial_codes(self) -> np.ndarray:
        """Sorted codes of the initial support (uniform distribution over them).

        Enumerates only the product of the components' init sets (then filters
        it by the ``init when`` predicate), never the whole state space.
        """
        mir = self.ir
        allowed = []
        for c in mir.components:
            if c.init is not None:
                allowed.append(np.asarray(c.init, dtype=np.int64))
            elif mir.init_predicate is None:
                allowed.append(np.zeros(1, dtype=np.int64))
            else:
                allowed.append(np.arange(c.size, dtype=np.int64))
        total = int(np.prod([a.size for a in allowed], dtype=np.float64))
        chunk = 1 << 22
        out = []
        # Mixed-radix enumeration of the product, in chunks, innermost component fastest.
        sizes = np.array([a.size for a in allowed], dtype=np.int64)
        order = list(self.order)
        for start in range(0, total, chunk):
            idx = np.arange(start, min(total, start + chunk), dtype=np.int64)
            codes = np.zeros(idx.size, dtype=np.int64)
            rem = idx
            for cid in reversed(order):
                d = allowed[cid][rem % sizes[cid]]
                rem = rem // sizes[cid]
                codes += d * int(self.strides[cid])
            if mir.init_predicate is not None:
                block = self.batch_block(codes)
                self.check_fault(block, block.ev, mir.init_predicate, True, "the init condition")
                keep = block.flat(block.ev.value(mir.init_predicate), np.bool_)
                codes = codes[keep]
            out.append(codes)
        codes = np.sort(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)
        if codes.size == 0:
            self.fail("E408", "the initial distribution is empty: no state satisfies every init", self.ir.spans.get("init") or self.ir.spans.get("model"),
                      hint="check the components' init values against the init condition")
        return codes


def _digits_to_values(c: ir.Component, digits: np.ndarray) -> np.ndarray:
    if c.kind == "bool":
        return digits.astype(np.bool_)
    if c.kind == "range":
        return digits + c.lo
    return digits


def _values_to_digits(c: ir.Component, values) -> np.ndarray:
    v = np.asarray(values)
    if c.kind == "bool":
        return v.astype(np.int64)
    if c.kind == "range":
        return v.astype(np.int64) - c.lo
    return v.astype(np.int64)


def _fmt(c: ir.Component, v) -> str:
    v = v.item() if hasattr(v, "item") else v
    if c.kind == "bool":
        return "true" if v else "false"
    if c.kind == "enum":
        return c.labels[int(v)] if 0 <= int(v) < len(c.labels) else str(v)
    return str(v)


def _check_discount(low: Lowering, model: CompiledModel):
    if low.ir.discount < 1.0:
        return
    # γ = 1 is only meaningful if every run ends: no cycle among non-terminal states.
    if low.ir.clock is not None:
        return
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    S, A = model.n_states, model.n_actions
    G = model.P.tocoo()
    src = G.row // A
    keep = ~model.terminal[src] & ~model.terminal[G.col] if model.terminal.any() else np.ones(G.nnz, dtype=bool)
    adj = sp.csr_array((np.ones(int(keep.sum())), (src[keep], G.col[keep])), shape=(S, S))
    ncomp, labels = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=ncomp)
    loops = adj.diagonal() > 0
    cyc = (sizes[labels] > 1) | loops
    if cyc.any():
        s = int(np.flatnonzero(cyc)[0])
        low.fail("E409", "discount 1 needs every run to end, but non-terminal states can cycle", low.ir.spans.get("discount"),
                 model.codec.state(s), hint="use a discount below 1, add a clock, or make the cycle's states terminal")


def compile_ir(model_ir: ir.ModelIR, *, reachable: bool = False, max_states: Optional[int] = DEFAULT_MAX_STATES,
               progress: Optional[Callable[[int, int], None]] = None) -> CompiledModel:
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
    """
    # ``build_seconds`` measures the build, not loading scipy.sparse (~0.25 s once per process).
    import scipy.sparse  # noqa: F401

    t0 = time.perf_counter()
    low = Lowering(model_ir)
    if reachable:
        model = _compile_reachable(low, max_states, progress)
    else:
        low.check_size(max_states)
        model = _compile_full(low, progress)
    model.build_seconds = time.perf_counter() - t0
    _check_discount(low, model)
    return model


def _compile_full(low: Lowering, progress) -> CompiledModel:
    import scipy.sparse as sp

    mir = low.ir
    S, A = low.n_codes, low.n_actions
    parts_acc: dict[str, list] = {t.name: [[] for _ in range(A)] for t in mir.rewards}
    ranges = list(low.block_ranges())
    pieces = []
    init_codes = []
    for i, (lo, hi) in enumerate(ranges):
        block = low.grid_block(lo, hi)
        term, avail, cols, probs, entries, Rb, parts = low.evaluate(block)
        rows = low.csr_rows(cols, probs, entries, S)
        del cols, probs, entries
        pieces.append((rows, Rb, avail, term))
        init_codes.append(block.base[block.flat(low.initial_support(block))])
        for name, per_action in parts.items():
            for a, arr in enumerate(per_action):
                parts_acc[name][a].append(arr)
        if progress is not None:
            progress(i + 1, len(ranges))
    if len(pieces) == 1:
        # One block is the whole model: its arrays are the result (no copies).
        P, R, mask, terminal = pieces[0]
    else:
        nnz = sum(p[0].nnz for p in pieces)
        idx_dtype = low.index_dtype if nnz < 2**31 - 1 else np.int64
        indptr = np.empty(S * A + 1, dtype=idx_dtype)
        indptr[0] = 0
        indices = np.empty(nnz, dtype=idx_dtype)
        data = np.empty(nnz)
        R = np.empty((S, A))
        mask = np.empty((S, A), dtype=np.bool_)
        terminal = np.empty(S, dtype=np.bool_)
        row = e = s0 = 0
        while pieces:
            rows, Rb, avail, term = pieces.pop(0)
            n = Rb.shape[0]
            indptr[row + 1: row + n * A + 1] = rows.indptr[1:] + e
            indices[e:e + rows.nnz] = rows.indices
            data[e:e + rows.nnz] = rows.data
            R[s0:s0 + n], mask[s0:s0 + n], terminal[s0:s0 + n] = Rb, avail, term
            row, e, s0 = row + n * A, e + rows.nnz, s0 + n
        P = sp.csr_array((data, indices, indptr), shape=(S * A, S))
    codes = np.concatenate(init_codes) if init_codes else np.zeros(0, dtype=np.int64)
    if codes.size == 0:
        low.fail("E408", "the initial distribution is empty: no state satisfies every init",
                 mir.spans.get("init") or mir.spans.get("model"), hint="check the components' init values against the init condition")
    parts = RewardParts([t.name for t in mir.rewards], [t.tag for t in mir.rewards], S, A, grid_shape=low.shape, mask=mask)
    for name, per_action in parts_acc.items():
        for a, arrs in enumerate(per_action):
            present = [x for x in arrs if x is not None]
            if not present:
                continue
            parts.set(name, a, _concat_compact(arrs, [hi - lo for lo, hi in ranges], low.shape))
    clock = mir.clock
    layers = np.arange(0, S + 1, low.layer_size, dtype=np.int64) if clock is not None else None
    return CompiledModel(
        name=mir.name, discount=mir.discount, action_names=[a.name for a in mir.actions], P=P, R=R, mask=mask,
        terminal=terminal, init_index=codes, init_prob=np.full(codes.size, 1.0 / codes.size), codec=low.codec,
        reward_parts=parts, layers=layers, clock=clock.name if clock is not None else None,
        params=dict(mir.params), source_path=mir.path, ir=mir,
    )


def _concat_compact(arrs: list, sizes: list[int], full_shape: tuple) -> np.ndarray:
    """Join per-block compact arrays back into one compact array over the full grid."""
    ndim = len(full_shape)
    fixed = []
    for arr, n in zip(arrs, sizes):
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
    for a, n in zip(fixed, sizes):
        target = (n,) + tuple(max(x.shape[k] for x in fixed) for k in range(1, ndim))
        widened.append(np.broadcast_to(a, target))
    return np.concatenate(widened, axis=0)


def _compile_reachable(low: Lowering, max_states: Optional[int], progress) -> CompiledModel:
    import scipy.sparse as sp

    mir = low.ir
    A = low.n_actions
    init = low.initial_codes()
    known = np.unique(init)
    frontier = known
    chunk = max(1, _BLOCK_ENTRIES // max(A * low.max_outcomes, 1))
    rounds = 0
    while frontier.size:
        found = []
        for s in range(0, frontier.size, chunk):
            block = low.batch_block(frontier[s:s + chunk])
            _t, _a, cols, _p, entries, _R, _parts = low.evaluate(block, want_parts=False)
            found.append(np.unique(cols[entries]))
        new = np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)
        new = new[~np.isin(new, known, assume_unique=True)]
        known = np.union1d(known, new)
        frontier = new
        rounds += 1
        if max_states is not None and known.size > max_states:
            low.fail("E600", f"more than {max_states:,} states are reachable (--max-states)", mir.spans.get("model"),
                     hint="raise --max-states, or use --bilevel")
        if progress is not None:
            progress(rounds, 0)
    codes = known
    codec = StateCodec(low.specs, low.order, codes)
    S = codes.size
    R = np.empty((S, A), dtype=np.float64)
    mask = np.empty((S, A), dtype=np.bool_)
    terminal = np.empty(S, dtype=np.bool_)
    parts = RewardParts([t.name for t in mir.rewards], [t.tag for t in mir.rewards], S, A)
    part_cols: dict[str, list] = {t.name: [np.zeros(S) for _ in range(A)] for t in mir.rewards}
    pieces = []
    for s in range(0, S, chunk):
        block = low.batch_block(codes[s:s + chunk])
        term, avail, cols, probs, entries, Rb, bparts = low.evaluate(block)
        rows = low.csr_rows(cols, probs, entries, S, remap=lambda c: codec.index_of_code(c))
        pieces.append(rows)
        R[s:s + block.n] = Rb
        mask[s:s + block.n] = avail
        terminal[s:s + block.n] = term
        for name, per_action in bparts.items():
            for a, arr in enumerate(per_action):
                if arr is not None:
                    part_cols[name][a][s:s + block.n] = np.broadcast_to(arr, (block.n,)) * avail[:, a]
    for name, cols_ in part_cols.items():
        for a, col in enumerate(cols_):
            parts.set(name, a, col)
    P = sp.csr_array(sp.vstack(pieces, format="csr")) if pieces else sp.csr_array((0, 0))
    init_index = codec.index_of_code(np.unique(init))
    layers = None
    clock = mir.clock
    if clock is not None:
        layer_of = codes // low.layer_size
        layers = np.searchsorted(layer_of, np.arange(low.shape[0] + 1), side="left").astype(np.int64)
    return CompiledModel(
        name=mir.name, discount=mir.discount, action_names=[a.name for a in mir.actions], P=P, R=R, mask=mask,
        terminal=terminal, init_index=init_index, init_prob=np.full(init_index.size, 1.0 / init_index.size),
        codec=codec, reward_parts=parts, layers=layers, clock=clock.name if clock is not None else None,
        params=dict(mir.params), source_path=mir.path, reachable_only=True, ir=mir,
    )


def validate(model_ir: ir.ModelIR, *, max_states: Optional[int] = DEFAULT_MAX_STATES,
             progress: Optional[Callable[[int, int], None]] = None) -> None:
    """Run every model check of a full build without assembling matrices.

    Raises
    ------
    MdpdslError
        At the first model error (with an example state).
    """
    low = Lowering(model_ir)
    low.check_size(max_states)
    if model_ir.discount >= 1.0 and model_ir.clock is None:
        compile_ir(model_ir, max_states=max_states)  # the γ = 1 check needs the transition graph
        return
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
