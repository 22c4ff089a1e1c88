"""mdpdsl.lower.assembly: canonical outcome order, CSR rows, joining blocks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import mdpdsl
from mdpdsl.lower import Lowering, compile_ir
from mdpdsl.lower.assembly import (
    canonical_outcomes,
    concat_compact,
    csr_rows,
    join_layers,
)

# x' = x + d with d in {-1, 0, 1}, clipped: at the walls two outcomes reach the same state.
WALK = """mdp w
discount 0.9
state x : 0..3
state c : 0..1
action step : 0.2 : x' = max(x - 1, 0) | 0.3 : skip | 0.5 : x' = min(x + 1, 3), c' = 1 - c
action flip when x > 0 : c' = 1 - c
"""


def test_canonical_outcomes_sort_and_merge():
    cols = np.array([[5, 2, 5, 9], [7, 7, 7, 1]])
    probs = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.25, 0.25, 0.0]])
    entries = np.array([[True, True, True, False], [True, True, True, False]])
    c, p, e = canonical_outcomes(cols, probs, entries)
    assert c.dtype == np.int64
    assert [c[0][e[0]].tolist(), p[0][e[0]].tolist()] == [[2, 5], [0.2, pytest.approx(0.4)]]
    assert [c[1][e[1]].tolist(), p[1][e[1]].tolist()] == [[7], [1.0]]
    assert c[0, 3] == np.iinfo(np.int64).max  # invalid entries sort last


@pytest.fixture(scope="module")
def walk():
    mir = mdpdsl.check(WALK)
    return Lowering(mir), compile_ir(mir)


def test_csr_rows_merge_duplicate_successors(walk):
    low, full = walk
    res = low.evaluate(low.grid_block(0, low.shape[0]))
    rows = csr_rows(res, low.n_codes, low.index_dtype)
    assert rows.shape == (low.n_codes * low.n_actions, low.n_codes) and rows.indices.dtype == np.int32
    assert (rows != full.P).nnz == 0
    # code = 4*c + x; state x=0, c=0: step stays with 0.2 + 0.3, moves to x=1, c=1 (code 5) with 0.5
    assert rows[[0]].toarray()[0].tolist() == [0.5, 0, 0, 0, 0, 0.5, 0, 0]
    assert rows.sum(axis=1).tolist()[:2] == [pytest.approx(1.0), 0.0]  # flip is unavailable at x=0


def test_rows_of_any_block_are_the_full_rows(walk):
    low, full = walk
    codes = np.array([6, 1, 3])
    batch = low.csr_rows(low.evaluate(low.batch_block(codes)), low.n_codes)
    A = low.n_actions
    want = full.P[np.ravel(codes[:, None] * A + np.arange(A)[None, :])]
    assert (batch != want).nnz == 0
    box = low.csr_rows(low.evaluate(low.box_block(np.array([1, 3]), 2)), low.n_codes)  # codes 1 and 3
    assert (box != full.P[[2, 3, 6, 7]]).nnz == 0


def test_remap_gives_subset_columns(walk):
    low, _full = walk
    res = low.evaluate(low.batch_block(np.array([0])))
    rows = csr_rows(res, 3, low.index_dtype, remap=lambda c: np.searchsorted([0, 5, 7], c))
    assert rows.shape == (2, 3) and rows.toarray()[0].tolist() == [0.5, 0.5, 0]


def test_join_layers_is_the_stacked_rows():
    mir = mdpdsl.check("mdp t\ndiscount 0.9\nstate t : 0..3 clock\nstate x : 0..2\nterminal when t == 3\n"
                       "action go : 0.5 : t' = t + 1 | 0.5 : t' = t + 1, x' = min(x + 1, 2)\nreward r : x\n")
    low = Lowering(mir)
    layers = [low.layer(t) for t in range(4)]
    stacked = sp.vstack([lay.P for lay in layers], format="csr")
    R = np.vstack([lay.R for lay in layers])
    P, R2, mask, terminal = join_layers(layers, low.n_codes, low.n_actions, low.index_dtype)
    assert layers == []  # consumed
    assert (P != stacked).nnz == 0 and P.shape == (12, 12)
    np.testing.assert_array_equal(R2, R)
    np.testing.assert_array_equal(terminal, np.arange(12) >= 9)
    one = [low.layer(0, 4)]
    P1 = one[0].P
    assert join_layers(one, low.n_codes, low.n_actions, low.index_dtype)[0] is P1  # a single block: no copy


def test_concat_compact():
    same = np.array([[1.0, 2.0]])
    assert concat_compact([same, same.copy()], [2, 3], (5, 2)) is same  # constant along the blocks: kept compact
    joined = concat_compact([np.array([[1.0], [2.0]]), None], [2, 1], (3, 4))
    assert joined.shape == (3, 1) and joined.reshape(-1).tolist() == [1.0, 2.0, 0.0]
    widened = concat_compact([np.array([[1.0, 2.0]]), np.array([[3.0], [4.0]])], [1, 2], (3, 2))
    assert widened.tolist() == [[1.0, 2.0], [3.0, 3.0], [4.0, 4.0]]
