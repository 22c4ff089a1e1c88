"""Blocks: sets of states that the lowering evaluates together.

A block gives every state component's values as an array broadcastable to
the block's ``shape``, and an :class:`~mdpdsl.evaluate.Evaluator` over them.
Three kinds:

- a *grid* block, whole clock layers ``lo..hi-1`` of the outermost digit:
  shape ``(hi - lo,) + shape[1:]``, each component's array singleton on every
  axis but its own (an expression over ``x, y, t`` never touches the other
  axes);
- a *box* block, explicit prefixes over the axes ``< k`` times the full box
  over the axes ``>= k`` (shape ``(len(prefixes),) + shape[k:]``); a grid
  block is the box block of consecutive prefixes with ``k = 1``;
- a *batch* block, an explicit 1-D array of state codes.

Every block evaluates with the same broadcasting rules, so the rows of a box
or batch block are the full build's rows, entry for entry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from ..evaluate import Evaluator

__all__ = ["Block", "BadState", "first_bad_state", "box_sizes"]


def box_sizes(shape: Sequence[int]) -> list[int]:
    """``U[k]`` = number of codes in a box over axes ``k..`` (``U[0]`` = all codes, ``U[ndim]`` = 1)."""
    out = [1] * (len(shape) + 1)
    for k in range(len(shape) - 1, -1, -1):
        out[k] = out[k + 1] * int(shape[k])
    return out


@dataclass(frozen=True)
class BadState:
    """The first state a model check flags.

    Attributes
    ----------
    position:
        Its flat position (in the block, or among the model's states).
    example:
        Its named valuation, for the diagnostic's example state.
    value:
        The offending value there (a numpy scalar), for checks that report one.
    """

    position: int
    example: dict
    value: object = None


def first_bad_state(flagged, shape: tuple, state_at: Callable[[int], dict], value=None) -> Optional[BadState]:
    """The first state (in flat order) where ``flagged`` holds; ``None`` if there is none.

    Parameters
    ----------
    flagged:
        Boolean array broadcastable to ``shape`` (tested compact, broadcast only
        when something is flagged).
    shape:
        The shape of the states (a block's shape, or ``(S,)``).
    state_at:
        Flat position -> named valuation.
    value:
        An array broadcastable to ``shape``: its entry at that state is
        returned as :attr:`BadState.value`.
    """
    flagged = np.asarray(flagged)
    if not flagged.any():
        return None
    position = int(np.flatnonzero(np.broadcast_to(flagged, shape).reshape(-1))[0])
    got = None
    if value is not None:
        got = np.broadcast_to(np.asarray(value), shape)[np.unravel_index(position, shape)]
    return BadState(position, state_at(position), got)


class Block:
    """A set of states to evaluate: component values, an evaluator, the states' codes.

    Build blocks with :meth:`grid`, :meth:`box` or :meth:`batch` (or the
    :class:`~mdpdsl.lower.Lowering` methods of the same names).

    Attributes
    ----------
    lowering:
        The :class:`~mdpdsl.lower.Lowering` the block belongs to.
    shape:
        The block's array shape; ``n`` states in all.
    base:
        The states' codes, flat (``(n,)``, in the order of ``shape``).
    comp_value:
        ``comp_value(cid)``: the IR values of component ``cid`` over the block
        (compact, broadcastable to :attr:`shape`; computed once).
    ev:
        An :class:`~mdpdsl.evaluate.Evaluator` over the block's component values.
    """

    def __init__(self, lowering, shape: tuple, values_of: Callable[[int], np.ndarray], base: np.ndarray):
        self.lowering = lowering
        self.shape = shape
        self.n = int(np.prod(shape)) if shape else 1
        self.base = base
        # Not a bound method: the evaluator (and its memo of block-sized arrays) must not keep the
        # block alive in a reference cycle, or every block would wait for the garbage collector.
        self.comp_value = _CachedValues(values_of)
        self.ev = Evaluator(lowering.ir.tables, self.comp_value)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def grid(cls, lowering, lo: int, hi: int) -> "Block":
        """The states whose outermost digit is ``lo..hi-1`` (whole clock layers, with a clock)."""
        prefixes = np.arange(lo, hi, dtype=np.int64)
        start = lo * lowering.layer_size
        base = np.arange(start, start + (hi - lo) * lowering.layer_size, dtype=np.int64)
        return cls(lowering, (hi - lo,) + tuple(lowering.shape[1:]), _box_values(lowering, prefixes, 1), base)

    @classmethod
    def box(cls, lowering, prefixes: np.ndarray, k: int) -> "Block":
        """Explicit prefixes over the axes ``< k`` times the full box over the axes ``>= k``.

        Prefix ``p`` stands for the codes ``p*box .. p*box + box - 1``, where
        ``box = box_sizes(shape)[k]`` is the number of codes of the axes ``>= k``.
        """
        prefixes = np.asarray(prefixes, dtype=np.int64)
        box = box_sizes(lowering.shape)[k]
        shape = (prefixes.size,) + tuple(lowering.shape[k:])
        base = (prefixes[:, None] * box + np.arange(box, dtype=np.int64)[None, :]).reshape(-1)
        return cls(lowering, shape, _box_values(lowering, prefixes, k), base)

    @classmethod
    def batch(cls, lowering, codes: np.ndarray) -> "Block":
        """An explicit 1-D batch of state codes (every component array is ``(n,)``)."""
        codes = np.asarray(codes, dtype=np.int64)
        comps = lowering.ir.components
        strides = lowering.strides

        def values_of(cid):
            c = comps[cid]
            return c.values_of((codes // int(strides[cid])) % c.size)

        return cls(lowering, (codes.size,), values_of, codes)

    # ---------------------------------------------------------------- values
    def flat(self, arr, dtype=None) -> np.ndarray:
        """``arr`` broadcast to the block and flattened to ``(n,)`` (optionally cast)."""
        a = np.broadcast_to(np.asarray(arr), self.shape).reshape(-1)
        return a.astype(dtype, copy=False) if dtype is not None else a

    def state_at(self, position: int) -> dict:
        """The named valuation of the block's state at flat ``position``."""
        return self.lowering.state_of_code(int(self.base[position]))

    def first_bad(self, flagged, value=None) -> Optional[BadState]:
        """The block's first state where ``flagged`` holds (see :func:`first_bad_state`)."""
        return first_bad_state(flagged, self.shape, self.state_at, value)

    def example(self, mask) -> dict:
        """The named valuation of the first state where ``mask`` holds (``mask`` must hold somewhere)."""
        bad = self.first_bad(mask)
        if bad is None:
            raise ValueError("no state of the block is flagged")
        return bad.example


class _CachedValues:
    """``cid -> values``, each component's computed once."""

    __slots__ = ("_compute", "_cache")

    def __init__(self, compute: Callable[[int], np.ndarray]):
        self._compute = compute
        self._cache: dict[int, np.ndarray] = {}

    def __call__(self, cid: int) -> np.ndarray:
        got = self._cache.get(cid)
        if got is None:
            got = self._cache[cid] = self._compute(cid)
        return got


def _box_values(lowering, prefixes: np.ndarray, k: int) -> Callable[[int], np.ndarray]:
    """``cid -> values`` for a box block: prefix digits on axis 0, full ranges on axes ``k..``."""
    shape = tuple(lowering.shape)
    U = box_sizes(shape)
    box = U[k]
    ndim = 1 + len(shape) - k
    comps = lowering.ir.components

    def values_of(cid):
        axis = lowering.axis[cid]
        sh = [1] * ndim
        if axis < k:
            digits = (prefixes // (U[axis + 1] // box)) % shape[axis]
            sh[0] = prefixes.size
        else:
            digits = np.arange(shape[axis], dtype=np.int64)
            sh[1 + axis - k] = shape[axis]
        return comps[cid].values_of(digits).reshape(sh)

    return values_of
