""":class:`Lowering`: a model's state layout, its blocks, and the evaluation of a block."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Iterator, Optional

import numpy as np

from .. import ir
from ..evaluate import static_range
from ..model import ComponentSpec, StateCodec
from ..numeric import REAL_LIMIT, Bounds
from . import checks, initial
from .assembly import DenseLayer, Layer, csr_rows
from .blocks import Block
from .evaluation import (
    BlockResult,
    TransitionArrays,
    clock_successors,
    evaluate_action,
    evaluate_labels,
    evaluate_rewards,
    evaluate_terminal,
)

if TYPE_CHECKING:  # scipy is imported where matrices are built (importing it costs ~0.25 s of start-up)
    import scipy.sparse as sp

__all__ = ["Lowering", "BLOCK_ENTRIES"]

#: Target number of (state, action, outcome) entries materialised per block.
BLOCK_ENTRIES = 1 << 23


def successor_rewards(model_ir: ir.ModelIR) -> dict:
    """``(reward index, action id) -> [(outcome, value)]`` for the rewards that read the successor (``x'``).

    Each value is the reward with the outcome's updates in place of its
    successor reads, an expression of the current state (and of the
    outcome family's variables), so that lowering can take the expectation
    over the outcomes exactly.
    """
    out = {}
    for i, term in enumerate(model_ir.rewards):
        if not ir.reads_successor(term.value):
            continue
        for a in model_ir.actions:
            if term.actions is None or a.aid in term.actions:
                out[(i, a.aid)] = [(o, ir.successor_substitute(term.value, o.updates)) for o in a.outcomes]
    return out


class Lowering:
    """Everything needed to enumerate a model's states and evaluate its IR.

    States are mixed-radix codes over the components' digits, the clock (if
    any) outermost, so a clock layer is a contiguous range of codes.

    Parameters
    ----------
    model_ir:
        The resolved model.

    Attributes
    ----------
    ir:
        The model.
    order:
        Component ids from the outermost (slowest) digit to the innermost.
    axis:
        Component id -> its axis in :attr:`shape`.
    shape:
        The components' sizes in :attr:`order`: the grid of all codes.
    codec:
        The :class:`~mdpdsl.model.StateCodec` of the full product.
    layer_size:
        Codes per value of the outermost digit (per clock layer).
    """

    def __init__(self, model_ir: ir.ModelIR):
        self.ir = model_ir
        comps = model_ir.components
        clock = model_ir.clock
        order = ([clock.cid] if clock is not None else []) + [c.cid for c in reversed(comps) if not c.is_clock]
        self.order = order
        self.axis = {cid: i for i, cid in enumerate(order)}
        self.shape = tuple(comps[cid].size for cid in order)
        checks.check_code_space(model_ir, math.prod(self.shape), self.size_report())
        self.specs = [
            ComponentSpec(c.name, c.kind, c.lo, c.size, tuple(c.labels) if c.labels else None, c.tag, c.is_clock, c.family, c.index)
            for c in comps
        ]
        self.codec = StateCodec(self.specs, order)
        self.strides = self.codec.strides
        self.n_codes = self.codec.n_codes
        self.layer_size = int(np.prod(self.shape[1:])) if len(self.shape) > 1 else 1
        self.n_actions = len(model_ir.actions)
        self.max_outcomes = max((ir.outcome_slots(a) for a in model_ir.actions), default=1)
        self.bounds = Bounds(model_ir.tables, self.component_range)
        self.successor_rewards = successor_rewards(model_ir)
        self.index_dtype = np.int32 if self.n_codes * max(self.n_actions, 1) * self.max_outcomes < 2**31 - 1 else np.int64

    # ---------------------------------------------------------------- states
    def component_range(self, cid: int) -> tuple[int, int]:
        """The smallest and largest value of component ``cid`` (enums and bools: their digits)."""
        c = self.ir.components[cid]
        lo = c.lo if c.kind == "range" else 0
        return lo, lo + c.size - 1

    def reward_total_can_overflow(self, aid: int) -> bool:
        """Whether the reward terms of action ``aid`` might add up beyond the 64-bit reals (else the check is skipped)."""
        memo = self.__dict__.setdefault("_total_can_overflow", {})
        got = memo.get(aid)
        if got is None:
            total = 0.0
            for term in self.ir.rewards:
                if term.actions is not None and aid not in term.actions:
                    continue
                b = self.bounds.of(term.value)
                if b is None:
                    total = math.inf
                    break
                total += max(abs(float(b[0])), abs(float(b[1])))
            got = memo[aid] = not total <= REAL_LIMIT
        return got

    def update_within_domain(self, cid: int, node: ir.Node, value) -> bool:
        """Whether an update of component ``cid`` to ``node`` (its ``value`` over a block) cannot leave the component's
        domain: a boolean array, or a node whose static range (:func:`~mdpdsl.evaluate.static_range`) lies inside it
        (then the E400 check is spared)."""
        comp = self.ir.components[cid]
        if comp.kind == "bool":
            return np.asarray(value).dtype == np.bool_
        memo = self.__dict__.setdefault("_update_within", {})
        key = (cid, node)
        got = memo.get(key)
        if got is None:
            lo, hi = self.component_range(cid)
            iv = static_range(self.bounds, node)
            got = memo[key] = iv is not None and lo <= iv[0] and iv[1] <= hi
        return got

    def state_of_code(self, code: int) -> dict:
        """The named valuation of a state code."""
        return {c.name: spec.value_of((code // int(self.strides[c.cid])) % c.size)
                for c, spec in zip(self.ir.components, self.specs, strict=True)}

    def size_report(self) -> list[tuple[str, int]]:
        """Component families by the factor they contribute to the state count, largest first."""
        fams: dict[str, int] = {}
        for c in self.ir.components:
            fams[c.family] = fams.get(c.family, 1) * c.size
        return sorted(fams.items(), key=lambda kv: -kv[1])

    def check_size(self, max_states: Optional[int]) -> None:
        """Raise ``E600`` if the full product has more than ``max_states`` states (``None``: no limit)."""
        checks.check_state_count(self.ir, self.n_codes, self.size_report(), max_states)

    # ---------------------------------------------------------------- blocks
    def grid_block(self, lo: int, hi: int) -> Block:
        """The block of outermost-digit values ``lo..hi-1`` (see :meth:`Block.grid`)."""
        return Block.grid(self, lo, hi)

    def box_block(self, prefixes: np.ndarray, k: int) -> Block:
        """Explicit prefixes over the axes ``< k`` times the full box over the others (see :meth:`Block.box`)."""
        return Block.box(self, prefixes, k)

    def batch_block(self, codes: np.ndarray) -> Block:
        """An explicit 1-D batch of state codes (see :meth:`Block.batch`)."""
        return Block.batch(self, codes)

    def block_ranges(self, lo: int = 0, hi: Optional[int] = None) -> Iterator[tuple[int, int]]:
        """``(lo, hi)`` ranges of the outermost digit whose grid blocks hold about :data:`BLOCK_ENTRIES` entries."""
        hi = self.shape[0] if hi is None else hi
        per_layer = max(self.layer_size * max(self.n_actions, 1) * self.max_outcomes, 1)
        step = max(1, BLOCK_ENTRIES // per_layer)
        for s in range(lo, hi, step):
            yield s, min(hi, s + step)

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, block: Block, *, want_parts: bool = True, want_cols: bool = True) -> BlockResult:
        """Evaluate a block, running every model check on its states.

        Parameters
        ----------
        block:
            The states.
        want_parts:
            Keep each reward term's compact arrays (:attr:`BlockResult.parts`).
        want_cols:
            Build the ``(n, A, O)`` successor arrays (else only the checks, mask and rewards).

        Raises
        ------
        MdpdslError
            At the first model error, with an example state.
        """
        terminal = evaluate_terminal(block)
        nonterminal = ~terminal
        arrays = TransitionArrays(block, want_cols)
        available = {}
        any_available = np.asarray(False)
        for action in self.ir.actions:
            avail = evaluate_action(block, action, nonterminal, arrays)
            if avail is not None:
                available[action.aid] = avail
                any_available = any_available | avail
        checks.check_some_action(block, nonterminal, any_available)
        arrays.finish()
        R, parts = evaluate_rewards(block, available, want_parts)
        labels = evaluate_labels(block) if self.ir.labels else {}
        return BlockResult(block.flat(terminal, np.bool_).copy(), arrays.mask, arrays.cols, arrays.probs,
                           arrays.entries, R, parts, labels)

    def csr_rows(self, result: BlockResult, n_cols: int, remap: Optional[Callable] = None) -> sp.csr_array:
        """CSR rows (state-major) of an evaluated block (see :func:`mdpdsl.lower.assembly.csr_rows`)."""
        return csr_rows(result, n_cols, self.index_dtype, remap)

    def block_layer(self, block: Block, result: BlockResult) -> Layer:
        """The rows of an evaluated grid block, with global column indices."""
        start = int(block.base[0]) if block.n else 0
        return Layer(start, start + block.n, self.csr_rows(result, self.n_codes), result.R, result.mask,
                     result.terminal, result.parts, result.labels)

    def layer(self, lo: int, hi: Optional[int] = None) -> Layer:
        """Build the rows of outermost-digit values ``lo..hi-1`` (clock layers, if there is a clock)."""
        block = self.grid_block(lo, lo + 1 if hi is None else hi)
        return self.block_layer(block, self.evaluate(block))

    def dense_layer(self, lo: int, hi: Optional[int] = None) -> DenseLayer:
        """Like :meth:`layer`, but fixed-width: ``(n, A, O)`` successor codes, no CSR assembly.

        For deterministic models (``probs is None``) each available action has
        exactly one successor, so the arrays are all a kernel needs.
        """
        block = self.grid_block(lo, lo + 1 if hi is None else hi)
        res = self.evaluate(block, want_parts=False)
        start = lo * self.layer_size
        return DenseLayer(start, start + block.n, res.cols, res.probs, res.entries, res.R, res.mask, res.terminal)

    def clock_successors(self, t: int) -> np.ndarray:
        """Clock digits that states of clock layer ``t`` can move to (from the IR, no matrices built)."""
        return clock_successors(self.grid_block(t, t + 1), t)

    # ---------------------------------------------------------------- initial distribution
    def initial_support(self, block: Block) -> np.ndarray:
        """Boolean mask (block shape, compact) of the initial support."""
        return initial.initial_support(block)

    def initial_codes(self) -> np.ndarray:
        """Sorted codes of the initial support (uniform distribution over them); ``E408`` if empty."""
        return initial.initial_codes(self)
