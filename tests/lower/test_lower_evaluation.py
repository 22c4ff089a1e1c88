"""mdpdsl.lower.evaluation: BlockResult of a tiny model, worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

import mdpdsl
from mdpdsl.lower import BlockResult, Lowering, compile_ir
from mdpdsl.lower.evaluation import is_deterministic

# States: code = 3*f + x (f is declared last, so it is the outer digit).
#   code  0     1     2     3     4     5
#   x     0     1     2     0     1     2
#   f     F     F     F     T     T     T
#   term  .     .     T     .     .     T
TINY = """mdp tiny
discount 0.9
state x : 0..2
state f : bool
terminal when x == 2
action go : 0.75 : x' = x + 1 | 0.25 : f' = not f
action stay when not f : skip
reward step : -1 on go
reward flag : 2 when f
"""


@pytest.fixture(scope="module")
def low():
    return Lowering(mdpdsl.check(TINY, path="tiny.mdp"))


@pytest.fixture(scope="module")
def result(low):
    return low.evaluate(low.grid_block(0, 2))


def test_layout(low):
    assert low.shape == (2, 3) and low.n_codes == 6 and low.layer_size == 3
    assert [low.state_of_code(c) for c in (2, 3)] == [{"x": 2, "f": False}, {"x": 0, "f": True}]


def test_block_result_by_hand(result):
    assert isinstance(result, BlockResult)
    np.testing.assert_array_equal(result.terminal, [False, False, True, False, False, True])
    # go wherever the state is not terminal; stay only while f is false
    np.testing.assert_array_equal(result.mask, [[1, 1], [1, 1], [0, 0], [1, 0], [1, 0], [0, 0]])
    assert result.cols.shape == result.probs.shape == result.entries.shape == (6, 2, 2)
    # go: outcome 1 moves x (+1 in the code), outcome 2 flips f (+-3); stay keeps the state.
    expected = {
        (0, 0): [(1, 0.75), (3, 0.25)], (1, 0): [(2, 0.75), (4, 0.25)],
        (3, 0): [(4, 0.75), (0, 0.25)], (4, 0): [(5, 0.75), (1, 0.25)],
        (0, 1): [(0, 1.0)], (1, 1): [(1, 1.0)],
    }
    for s in range(6):
        for a in range(2):
            got = [(int(c), float(p)) for c, p, e in zip(result.cols[s, a], result.probs[s, a], result.entries[s, a],
                                                         strict=True) if e]
            assert got == expected.get((s, a), []), (s, a)
    # R = step (-1 on go) + flag (2 when f), 0 where unavailable
    np.testing.assert_array_equal(result.R, [[-1, 0], [-1, 0], [0, 0], [1, 0], [1, 0], [0, 0]])


def test_reward_parts_are_compact(result):
    step_go, step_stay = result.parts["step"]
    assert step_stay is None and np.asarray(step_go).size == 1 and float(step_go) == -1.0
    flag_go, flag_stay = result.parts["flag"]
    assert flag_go.shape == (2, 1)  # reads f only: singleton on the x axis
    np.testing.assert_array_equal(flag_go.reshape(-1), [0.0, 2.0])


def test_without_columns_or_parts(low, result):
    lean = low.evaluate(low.grid_block(0, 2), want_parts=False, want_cols=False)
    assert lean.cols is None and lean.probs is None and lean.entries is None
    assert all(x is None for per in lean.parts.values() for x in per)
    np.testing.assert_array_equal(lean.mask, result.mask)
    np.testing.assert_array_equal(lean.R, result.R)


def test_batch_and_grid_blocks_agree(low, result):
    codes = np.array([4, 0, 3])
    batch = low.evaluate(low.batch_block(codes))
    for field in ("terminal", "mask", "cols", "probs", "entries", "R"):
        np.testing.assert_array_equal(getattr(batch, field), getattr(result, field)[codes], err_msg=field)


def test_deterministic_models_store_no_probabilities():
    mir = mdpdsl.check("mdp d\ndiscount 0.9\nstate x : 0..2\naction up : x' = min(x + 1, 2)\naction stay : skip\n")
    assert is_deterministic(mir) and not is_deterministic(mdpdsl.check(TINY))
    low = Lowering(mir)
    res = low.evaluate(low.grid_block(0, 3))
    assert res.probs is None and res.cols.shape == (3, 2, 1)
    np.testing.assert_array_equal(res.cols[:, 0, 0], [1, 2, 2])
    np.testing.assert_array_equal(res.entries[..., 0], res.mask)


def test_layer_rows_are_the_full_build(low, result):
    full = compile_ir(low.ir)
    layer = low.layer(0, 2)
    assert (layer.P != full.P).nnz == 0 and (layer.start, layer.stop) == (0, 6)
    np.testing.assert_array_equal(layer.R, full.R)
    row = full.P[[0]].toarray()[0]  # state 0, action go
    np.testing.assert_array_equal(row, [0, 0.75, 0, 0.25, 0, 0])


def test_clock_successors():
    mir = mdpdsl.check("mdp c\ndiscount 1\nstate t : 0..3 clock\nstate x : 0..1\nterminal when t == 3\n"
                       "action step : t' = t + 1\naction jump when x == 1 : t' = min(t + 2, 3)\n")
    low = Lowering(mir)
    assert [low.clock_successors(t).tolist() for t in range(4)] == [[1, 2], [2, 3], [3], []]
