"""mdpdsl.lower.blocks: grid, box and batch blocks, and the first-bad-state helper."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

import mdpdsl
from mdpdsl.lower import BadState, Block, Lowering
from mdpdsl.lower.blocks import box_sizes, first_bad_state

# Axes (outermost first): t (clock, 3), f (bool, 2), m (enum, 2), x (range 1..4): 48 codes.
MODEL = """mdp b
discount 0.9
state x : 1..4
state m : {lo, hi}
state f : bool
state t : 0..2 clock
terminal when t == 2
action go : t' = t + 1, x' = min(x + 1, 4), f' = x == 4, m' = if m == lo then hi else lo
"""


@pytest.fixture(scope="module")
def low():
    return Lowering(mdpdsl.check(MODEL, path="b.mdp"))


def values_by_state(block):
    """Each component's values broadcast over the block, flat."""
    return {c.name: block.flat(block.comp_value(c.cid)) for c in block.lowering.ir.components}


def test_box_sizes():
    assert box_sizes((3, 2, 2, 4)) == [48, 16, 8, 4, 1]
    assert box_sizes(()) == [1]


def test_layout(low):
    assert low.shape == (3, 2, 2, 4) and low.n_codes == 48 and low.layer_size == 16


def test_grid_block(low):
    block = low.grid_block(1, 3)
    assert block.shape == (2, 2, 2, 4) and block.n == 32
    np.testing.assert_array_equal(block.base, np.arange(16, 48))
    # Compact: each component's array is singleton on every axis but its own.
    assert block.comp_value(low.ir.component("x").cid).shape == (1, 1, 1, 4)
    assert block.comp_value(low.ir.component("t").cid).reshape(-1).tolist() == [1, 2]
    assert block.comp_value(low.ir.component("f").cid).dtype == np.bool_
    vals = values_by_state(block)
    for i in (0, 5, 31):
        state = low.state_of_code(int(block.base[i]))
        assert {k: (v[i].item() if k != "m" else ["lo", "hi"][v[i]]) for k, v in vals.items()} == state


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_box_blocks_are_the_grid_states(low, k):
    box = box_sizes(low.shape)[k]
    prefixes = np.array([1, 3]) if 48 // box > 3 else np.array([0, 2])
    block = low.box_block(prefixes, k)
    assert block.shape == (2,) + low.shape[k:]
    codes = (prefixes[:, None] * box + np.arange(box)[None, :]).reshape(-1)
    np.testing.assert_array_equal(block.base, codes)
    full, batch = values_by_state(low.grid_block(0, 3)), values_by_state(low.batch_block(codes))
    for name, v in values_by_state(block).items():
        np.testing.assert_array_equal(v, full[name][codes], err_msg=name)
        np.testing.assert_array_equal(v, batch[name], err_msg=name)


def test_grid_block_is_the_box_block_of_its_layers(low):
    grid, box = low.grid_block(1, 3), low.box_block(np.array([1, 2]), 1)
    assert grid.shape == box.shape
    np.testing.assert_array_equal(grid.base, box.base)
    for c in low.ir.components:
        np.testing.assert_array_equal(grid.comp_value(c.cid), box.comp_value(c.cid))


def test_batch_block(low):
    codes = np.array([47, 0, 21])
    block = Block.batch(low, codes)
    assert block.shape == (3,) and block.n == 3
    assert [block.state_at(i) for i in range(3)] == [low.state_of_code(int(c)) for c in codes]
    assert block.comp_value(low.ir.component("x").cid).tolist() == [4, 1, 2]


def test_component_values_are_cached(low):
    block = low.grid_block(0, 1)
    cid = low.ir.component("x").cid
    assert block.comp_value(cid) is block.comp_value(cid)


def test_first_bad_state_helper():
    seen = []

    def state_at(pos):
        seen.append(pos)
        return {"pos": pos}

    shape = (2, 3)
    assert first_bad_state(np.zeros((2, 1), dtype=bool), shape, state_at) is None
    assert first_bad_state(False, shape, state_at) is None and seen == []
    flagged = np.array([[False], [True]])  # compact: the whole second row
    value = np.array([[10, 11, 12]])  # compact over the other axis
    assert first_bad_state(flagged, shape, state_at, value) == BadState(3, {"pos": 3}, 10)
    assert first_bad_state(np.asarray(True), shape, state_at) == BadState(0, {"pos": 0}, None)
    full = np.zeros(shape, dtype=bool)
    full[1, 2] = full[0, 2] = True
    bad = first_bad_state(full, shape, state_at, np.arange(6).reshape(shape) * 1.5)
    assert (bad.position, bad.value) == (2, 3.0) and isinstance(bad.value, np.floating)


def test_block_first_bad_and_example(low):
    block = low.grid_block(1, 2)
    x = block.comp_value(low.ir.component("x").cid)
    f = block.comp_value(low.ir.component("f").cid)
    bad = block.first_bad((x == 3) & f, x * 10)
    assert bad.position == 8 + 2  # f=true is the second half of the layer; x=3 is the third value
    assert bad.example == {"x": 3, "m": "lo", "f": True, "t": 1} and bad.value == 30
    assert block.example((x == 3) & f) == bad.example
    assert block.first_bad(x > 4) is None
    with pytest.raises(ValueError):
        block.example(x > 4)


def test_blocks_are_freed_without_the_garbage_collector(low):
    # A reference cycle (block -> evaluator -> block) would keep every block's arrays until a GC run.
    gc.disable()
    try:
        block = low.grid_block(0, 3)
        low.evaluate(block)
        ref = weakref.ref(block)
        del block
        assert ref() is None
    finally:
        gc.enable()
