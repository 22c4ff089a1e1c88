"""The initial distribution: uniform over the states that satisfy every ``init``.

A component's ``init`` gives its allowed digits; a component without one
starts at its first value, unless an ``init when`` predicate is given (then
any value it allows).
"""

from __future__ import annotations

import numpy as np

from . import checks
from .blocks import Block

__all__ = ["initial_support", "initial_codes"]

#: States enumerated per chunk of the product of the init sets.
_CHUNK = 1 << 22


def initial_support(block: Block) -> np.ndarray:
    """Boolean mask (block shape, compact) of the initial support within a block."""
    mir = block.lowering.ir
    mask = np.asarray(True)
    for c in mir.components:
        digits = c.digits_of(block.comp_value(c.cid))
        if c.init is not None:
            m = np.isin(digits, c.init)
        elif mir.init_predicate is None:
            m = digits == 0
        else:
            continue
        mask = mask & m
    if mir.init_predicate is not None:
        checks.check_fault(block, block.ev, mir.init_predicate, mask, "the init condition")
        mask = mask & block.ev.value(mir.init_predicate)
    return mask


def initial_codes(low) -> np.ndarray:
    """Sorted codes of the initial support of a :class:`~mdpdsl.lower.Lowering`.

    Enumerates only the product of the components' init sets (then filters
    it by the ``init when`` predicate), never the whole state space.

    Raises
    ------
    MdpdslError
        ``E408`` if no state satisfies every init.
    """
    mir = low.ir
    allowed = []
    for c in mir.components:
        if c.init is not None:
            allowed.append(np.asarray(c.init, dtype=np.int64))
        elif mir.init_predicate is None:
            allowed.append(np.zeros(1, dtype=np.int64))
        else:
            allowed.append(np.arange(c.size, dtype=np.int64))
    total = int(np.prod([a.size for a in allowed], dtype=np.float64))
    out = []
    # Mixed-radix enumeration of the product, in chunks, innermost component fastest.
    sizes = np.array([a.size for a in allowed], dtype=np.int64)
    for start in range(0, total, _CHUNK):
        idx = np.arange(start, min(total, start + _CHUNK), dtype=np.int64)
        codes = np.zeros(idx.size, dtype=np.int64)
        rem = idx
        for cid in reversed(low.order):
            d = allowed[cid][rem % sizes[cid]]
            rem = rem // sizes[cid]
            codes += d * int(low.strides[cid])
        if mir.init_predicate is not None:
            block = Block.batch(low, codes)
            checks.check_fault(block, block.ev, mir.init_predicate, True, "the init condition")
            keep = block.flat(block.ev.value(mir.init_predicate), np.bool_)
            codes = codes[keep]
        out.append(codes)
    codes = np.sort(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)
    checks.check_initial_support(mir, codes)
    return codes
