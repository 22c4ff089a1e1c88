"""Textbook MDPs: compiled matrices against hand-written / independent ones,
and values from an independent numpy solve against known results."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.indep import best_over_policies, dense_model, q_values, value_iteration
from support.paths import EXAMPLES

import mdpdsl

# ----------------------------------------------------------------------------- Puterman 3.1

PUTERMAN = os.path.join(EXAMPLES, "puterman.mdp")


def test_puterman_matrices_entry_by_entry():
    m = mdpdsl.compile_file(PUTERMAN)
    assert m.action_names == ["a11", "a12", "a21"]
    assert m.n_states == 2
    s1, s2 = m.state_index({"s": "s1"}), m.state_index({"s": "s2"})
    assert {s1, s2} == {0, 1}
    # Hand-written, in (s1, s2) order; rows of unavailable actions are empty.
    P = {
        "a11": [[0.5, 0.5], [0.0, 0.0]],
        "a12": [[0.0, 1.0], [0.0, 0.0]],
        "a21": [[0.0, 0.0], [0.0, 1.0]],
    }
    R = [[5.0, 10.0, 0.0], [0.0, 0.0, -1.0]]
    mask = [[True, True, False], [False, False, True]]
    order = [s1, s2]
    for name, expected in P.items():
        got = m.transition(name).toarray()[np.ix_(order, order)]
        np.testing.assert_array_equal(got, np.array(expected), err_msg=name)
    np.testing.assert_array_equal(m.R[order], np.array(R))
    np.testing.assert_array_equal(m.mask[order], np.array(mask))
    assert not m.terminal.any()
    assert m.discount == 0.95


def _puterman_analytic(gamma):
    v2 = -1.0 / (1.0 - gamma)
    v1_a12 = 10.0 + gamma * v2
    v1_a11 = (5.0 + 0.5 * gamma * v2) / (1.0 - 0.5 * gamma)
    # The closed forms written in examples/puterman.mdp.
    assert v1_a12 == pytest.approx((10 - 11 * gamma) / (1 - gamma), abs=1e-12)
    assert v1_a11 == pytest.approx((10 - 11 * gamma) / ((1 - gamma) * (2 - gamma)), abs=1e-12)
    return max(v1_a11, v1_a12), v2, ("a11" if v1_a11 > v1_a12 else "a12")


@pytest.mark.parametrize("gamma, v1, v2, best", [
    (0.95, -60.0 / 7.0, -20.0, "a11"),
    (0.9, 1.0, -10.0, "a12"),
    (0.5, 9.0, -2.0, "a12"),
    (0.99, (10 - 11 * 0.99) / (0.01 * 1.01), -100.0, "a11"),
])
def test_puterman_optimal_values(gamma, v1, v2, best):
    a1, a2, which = _puterman_analytic(gamma)
    assert (a1, a2, which) == (pytest.approx(v1, abs=1e-12), pytest.approx(v2, abs=1e-12), best)
    params = {} if gamma == 0.95 else {"GAMMA": gamma}
    m = mdpdsl.compile_file(PUTERMAN, params=params)
    assert m.discount == gamma
    P, R, mask = dense_model(m)
    s1, s2 = m.state_index({"s": "s1"}), m.state_index({"s": "s2"})
    exact = best_over_policies(P, R, mask, m.discount)
    vi = value_iteration(P, R, mask, m.discount)
    for V in (exact, vi):
        assert abs(V[s1] - v1) < 1e-10
        assert abs(V[s2] - v2) < 1e-10
    Q = q_values(P, R, mask, m.discount, exact)
    assert m.action_names[int(np.argmax(Q[s1]))] == best


# ----------------------------------------------------------------------------- MDPtoolbox forest

FOREST = os.path.join(EXAMPLES, "forest.mdp")


@pytest.mark.parametrize("params", [
    {},
    {"S": 10},
    {"S": 2},
    {"S": 7, "p": 0.25, "r1": 3.5, "r2": 9},
    {"S": 5, "p": 0.0},
    {"S": 4, "p": 1.0},
])
def test_forest_equals_mdptoolbox(params):
    example = pytest.importorskip("mdptoolbox.example")
    m = mdpdsl.compile_file(FOREST, params={k: v for k, v in params.items()})
    P, R = example.forest(**params)
    S = P.shape[1]
    assert m.action_names == ["wait", "cut"]
    assert m.n_states == S and m.n_actions == 2
    assert [m.state(i)["age"] for i in range(S)] == list(range(S))
    for a in range(2):
        np.testing.assert_array_equal(m.transition(a).toarray(), P[a], err_msg=f"action {a}")
    np.testing.assert_array_equal(m.R, R)
    assert m.mask.all() and not m.terminal.any()
    assert m.discount == 0.96


def test_forest_cli_params_and_saved_model(tmp_path):
    """The same check through the command line: -p overrides, -o model.npz, mdpdsl.load."""
    import subprocess
    import sys

    example = pytest.importorskip("mdptoolbox.example")
    out = tmp_path / "forest.npz"
    run = subprocess.run([sys.executable, "-m", "mdpdsl.cli", "compile", FOREST, "-p", "S=10", "-p", "p=0.05",
                          "-p", "r1=7", "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    m = mdpdsl.load(out)
    P, R = example.forest(S=10, p=0.05, r1=7)
    for a in range(2):
        np.testing.assert_array_equal(m.transition(a).toarray(), P[a])
    np.testing.assert_array_equal(m.R, R)


def test_forest_values_match_mdptoolbox_value_iteration():
    mdp = pytest.importorskip("mdptoolbox.mdp")
    example = pytest.importorskip("mdptoolbox.example")
    m = mdpdsl.compile_file(FOREST)
    P, R, mask = dense_model(m)
    ours = best_over_policies(P, R, mask, m.discount)
    tb = mdp.PolicyIteration(*example.forest(), 0.96)
    tb.run()
    np.testing.assert_allclose(ours, np.asarray(tb.V), atol=1e-9)
    Q = q_values(P, R, mask, m.discount, ours)
    assert tuple(int(a) for a in Q.argmax(axis=1)) == tuple(tb.policy)


# ----------------------------------------------------------------------------- Russell & Norvig 4x3

GRID = os.path.join(EXAMPLES, "slippery_grid.mdp")
WALL = (2, 2)
WIN, PIT = (4, 3), (4, 2)
MOVES = {"north": (0, 1), "south": (0, -1), "west": (-1, 0), "east": (1, 0)}


def _grid_by_hand(m, step, slip):
    """P[a] (S x S), R, mask, terminal for the model's state enumeration, by plain loops."""
    S, A = m.n_states, m.n_actions
    P = np.zeros((A, S, S))
    R = np.zeros((S, A))
    mask = np.zeros((S, A), dtype=bool)
    terminal = np.zeros(S, dtype=bool)

    def free(x, y):
        return 1 <= x <= 4 and 1 <= y <= 3 and (x, y) != WALL

    def go(x, y, d):
        nx, ny = x + d[0], y + d[1]
        return (nx, ny) if free(nx, ny) else (x, y)

    for s in range(S):
        st = m.state(s)
        x, y, done = st["x"], st["y"], st["done"]
        if done or (x, y) == WALL:
            terminal[s] = True
            continue
        if (x, y) in (WIN, PIT):
            a = m.action_names.index("finish")
            mask[s, a] = True
            R[s, a] = 1.0 if (x, y) == WIN else -1.0
            P[a, s, m.state_index({"x": x, "y": y, "done": True})] += 1.0
            continue
        for name, d in MOVES.items():
            a = m.action_names.index(name)
            mask[s, a] = True
            R[s, a] = step
            perp = [(d[1], d[0]), (-d[1], -d[0])]
            for prob, dd in [(1 - 2 * slip, d), (slip, perp[0]), (slip, perp[1])]:
                if prob > 0:
                    nx, ny = go(x, y, dd)
                    P[a, s, m.state_index({"x": nx, "y": ny, "done": False})] += prob
    return P, R, mask, terminal


@pytest.mark.parametrize("params", [{}, {"SLIP": 0.2, "STEP": -0.5}, {"SLIP": 0.0}, {"SLIP": 0.5, "STEP": 0.1}])
def test_slippery_grid_matches_independent_construction(params):
    m = mdpdsl.compile_file(GRID, params=params)
    step, slip = params.get("STEP", -0.04), params.get("SLIP", 0.1)
    assert m.action_names == ["north", "south", "west", "east", "finish"]
    assert m.n_states == 4 * 3 * 2
    P, R, mask, terminal = _grid_by_hand(m, step, slip)
    for a in range(m.n_actions):
        np.testing.assert_allclose(m.transition(a).toarray(), P[a], rtol=0, atol=1e-15, err_msg=m.action_names[a])
    np.testing.assert_array_equal(m.R, R)
    np.testing.assert_array_equal(m.mask, mask)
    np.testing.assert_array_equal(m.terminal, terminal)
    start = m.state_index({"x": 1, "y": 1, "done": False})
    assert list(m.init_index) == [start] and list(m.init_prob) == [1.0]


# Russell & Norvig, AIMA 3rd ed., Figure 17.3: utilities of the 4x3 world with
# R(s) = -0.04 and discount 1 (also reproduced by aima-python's mdp.py).
AIMA_UTILITIES = {
    (1, 3): 0.812, (2, 3): 0.868, (3, 3): 0.918, (4, 3): 1.0,
    (1, 2): 0.762, (3, 2): 0.660, (4, 2): -1.0,
    (1, 1): 0.705, (2, 1): 0.655, (3, 1): 0.611, (4, 1): 0.388,
}
# Figure 17.2(a): the optimal policy for -0.0850 < R(s) < -0.0221 (R = -0.04 included).
AIMA_POLICY = {
    (1, 3): "east", (2, 3): "east", (3, 3): "east",
    (1, 2): "north", (3, 2): "north",
    (1, 1): "north", (2, 1): "west", (3, 1): "west", (4, 1): "west",
}


def test_slippery_grid_reproduces_aima_utilities_and_policy():
    m = mdpdsl.compile_file(GRID)
    P, R, mask = dense_model(m)
    # Discount 1 (the book's setting) on the compiled P and R.
    V = value_iteration(P, R, mask, 1.0, tol=1e-12)
    for (x, y), u in AIMA_UTILITIES.items():
        s = m.state_index({"x": x, "y": y, "done": False})
        assert abs(V[s] - u) <= 0.0005 + 1e-9, ((x, y), V[s], u)
    Q = q_values(P, R, mask, 1.0, V)
    for (x, y), best in AIMA_POLICY.items():
        s = m.state_index({"x": x, "y": y, "done": False})
        assert m.action_names[int(np.argmax(Q[s]))] == best, (x, y)


def test_slippery_grid_refuses_discount_one():
    # A robot can bump into a wall forever, so discount 1 must be rejected.
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(GRID, params={"GAMMA": 1})
    assert exc.value.diagnostics[0].code == "E409"
