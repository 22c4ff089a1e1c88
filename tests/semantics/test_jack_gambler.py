"""Jack's car rental and the gambler's problem (Sutton & Barto, Examples 4.2 and 4.3).

Each is checked against an independent numpy solver written here from the
book's definition, with no mdpdsl code: Jack's daily dynamics by enumerating
requests and returns one by one (not the examples' closed forms with Poisson
tails), then policy iteration; the gambler by value iteration on the
capital.  ``examples/jack_car_rental.mdp`` writes each day as one outcome family
(441 outcomes per action) and ``examples/gambler.mdp`` its goal reward once,
as a reward on the successor ``s'``.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.solvers import solve

JACK = os.path.join(EXAMPLES, "jack_car_rental.mdp")
GAMBLER = os.path.join(EXAMPLES, "gambler.mdp")

MAXC, MAXM, GAMMA = 20, 5, 0.9
REQUESTS, RETURNS = (3, 4), (3, 2)
#: Requests and returns are enumerated up to this count: P(Poisson(4) > 80) is below 1e-60.
POISSON_CUT = 80


def _poisson(lam: float) -> np.ndarray:
    """P(X = n) for n = 0..POISSON_CUT, from the textbook formula e^-lam lam^n / n!."""
    return np.array([math.exp(-lam) * lam**n / math.factorial(n) for n in range(POISSON_CUT + 1)])


def _one_location(req: float, ret: float) -> tuple[np.ndarray, np.ndarray]:
    """``(T, income)``: T[m, j] = P(j cars in the evening | m in the morning), income[m] = E[$10 per car rented].

    Straight from the book: min(requests, m) cars are rented, the returns are
    added (usable the next day) and cars beyond MAXC go back to the company.
    """
    p_req, p_ret = _poisson(req), _poisson(ret)
    T = np.zeros((MAXC + 1, MAXC + 1))
    income = np.zeros(MAXC + 1)
    for m in range(MAXC + 1):
        for r, pr in enumerate(p_req):
            rented = min(r, m)
            income[m] += pr * 10 * rented
            for q, pq in enumerate(p_ret):
                T[m, min(m - rented + q, MAXC)] += pr * pq
    return T, income


def _jack_reference():
    """Policy iteration on (n1, n2) from the book's definition: values ``V[n1, n2]`` and the policy (cars moved)."""
    T1, inc1 = _one_location(REQUESTS[0], RETURNS[0])
    T2, inc2 = _one_location(REQUESTS[1], RETURNS[1])
    n = MAXC + 1
    moves = np.arange(-MAXM, MAXM + 1)
    # P[a][(n1, n2) -> (j1, j2)] and R[(n1, n2), a]; infeasible moves get -inf.
    P = np.zeros((moves.size, n * n, n * n))
    R = np.full((n * n, moves.size), -np.inf)
    for i, a in enumerate(moves):
        for n1 in range(n):
            for n2 in range(n):
                if a > n1 or -a > n2:
                    continue
                m1, m2 = min(n1 - a, MAXC), min(n2 + a, MAXC)
                P[i, n1 * n + n2] = np.outer(T1[m1], T2[m2]).reshape(-1)
                R[n1 * n + n2, i] = inc1[m1] + inc2[m2] - 2 * abs(a)
    policy = np.full(n * n, MAXM)  # moving nothing is feasible everywhere
    rows = np.arange(n * n)
    while True:
        Ppi, Rpi = P[policy, rows], R[rows, policy]
        V = np.linalg.solve(np.eye(n * n) - GAMMA * Ppi, Rpi)
        Q = R + GAMMA * np.einsum("ast,t->sa", P, V)
        better = np.argmax(Q, axis=1)
        # Keep the current action unless another is strictly better (no flip-flopping on ties).
        keep = Q[rows, policy] >= Q[rows, better] - 1e-9
        new = np.where(keep, policy, better)
        if np.array_equal(new, policy):
            return V.reshape(n, n), moves[policy].reshape(n, n), Q
        policy = new


@pytest.fixture(scope="module")
def jack():
    m = mdpdsl.compile_file(JACK)
    pol = solve(m, backend="pi")
    ref_V, ref_pi, ref_Q = _jack_reference()
    # mdpdsl's state index: n1 varies fastest (first-declared component) -> V[n2, n1].
    V = pol.values.reshape(MAXC + 1, MAXC + 1).T
    moved = np.array([int(m.action_names[a].split("[")[1].rstrip("]")) for a in pol.actions]).reshape(MAXC + 1, MAXC + 1).T
    return m, V, moved, ref_V, ref_pi, ref_Q


def test_jack_is_the_books_size_in_few_lines_without_written_outcomes():
    text = open(JACK).read()
    assert len(text.splitlines()) < 50
    assert text.count("for j1 in cars, j2 in cars:") == 1 and "|" not in text.split("mdp jack_car_rental")[1]
    m = mdpdsl.compile_file(JACK)
    assert m.n_states == 21 * 21 and m.action_names == [f"move[{a}]" for a in range(-5, 6)]
    assert m.discount == 0.9
    # 441 outcomes per action: every evening count pair is reachable.
    row = m.transition("move[0]")[m.state_index({"n1": 10, "n2": 10})]
    assert row.nnz == 441 and abs(row.sum() - 1) < 1e-12


def test_jack_matches_independent_policy_iteration(jack):
    m, V, moved, ref_V, ref_pi, ref_Q = jack
    assert np.max(np.abs(V - ref_V)) < 1e-8
    # The best move is never a near tie (the smallest gap to the second best is about 7e-4),
    # so the policies must agree in every state.
    Qs = np.sort(ref_Q, axis=1)
    assert np.min(Qs[:, -1] - Qs[:, -2]) > 1e-5
    np.testing.assert_array_equal(moved, ref_pi)


def test_jack_policy_has_the_books_shape(jack):
    """Figure 4.2 (pi_4): move cars to the second location when the first is full and the second empty,
    the other way (at most 4) in the opposite corner, nothing on the diagonal below a handful of cars."""
    _m, V, moved, _rv, _rp, _rq = jack
    assert moved.max() == 5 and moved.min() == -4
    assert moved[20, 0] == 5 and moved[0, 20] == -4 and moved[20, 20] == 0
    assert all(moved[k, k] == 0 for k in range(0, 8))
    # Monotone: more cars at the first location never means moving fewer away from it.
    assert np.all(np.diff(moved, axis=0) >= 0) and np.all(np.diff(moved, axis=1) <= 0)
    # The value surface of Figure 4.2 lies between about 420 and 640.
    assert 400 < V.min() < 430 and 600 < V.max() < 650


def test_jack_follows_its_parameters():
    m = mdpdsl.compile_file(JACK, params={"MAXC": 10, "MAXM": 3})
    assert m.n_states == 121 and m.n_actions == 7
    row = m.transition("move[0]")[m.state_index({"n1": 5, "n2": 5})]
    assert row.nnz == 121 and abs(row.sum() - 1) < 1e-12


def _gambler_reference(goal=100, ph=0.4, tol=1e-15):
    """Value iteration on the capital 0..goal (V = P(reaching goal)), from the book's definition."""
    V = np.zeros(goal + 1)
    V[goal] = 1.0  # the reward of reaching the goal, as a boundary value
    while True:
        new = V.copy()
        for s in range(1, goal):
            bets = np.arange(1, min(s, goal - s) + 1)
            new[s] = np.max(ph * V[s + bets] + (1 - ph) * V[s - bets])
        if np.max(np.abs(new - V)) < tol:
            return new
        V = new


def test_gambler_values_match_independent_value_iteration():
    text = open(GAMBLER).read()
    assert "discount 1\n" in text and "clock" not in text.split("mdp gambler")[1]
    assert len(re.findall(r"(?m)^reward ", text)) == 1 and "s' == GOAL" in text
    m = mdpdsl.compile_file(GAMBLER)
    assert m.discount == 1.0 and m.layers is None
    ref = _gambler_reference()
    ref[100] = 0.0  # mdpdsl pays the goal on the step into it; the terminal state itself is worth 0
    for backend in ("pi", "vi"):
        V = solve(m, backend=backend, tol=1e-13).values
        s = [m.state_index({"s": k}) for k in range(101)]
        assert np.max(np.abs(V[s] - ref)) < 1e-9, backend
        for k, want in ((25, 0.16), (50, 0.4), (75, 0.64)):
            assert abs(V[s[k]] - want) < 1e-9, (backend, k, V[s[k]])


def test_gambler_reward_is_the_expectation_over_successors():
    m = mdpdsl.compile_file(GAMBLER)
    # From 60, bet[40] wins (reaches 100) with probability 0.4: R = 0.4; bet[39] never reaches it.
    s = m.state_index({"s": 60})
    assert m.R[s, m.action_index("bet[40]")] == pytest.approx(0.4, abs=1e-15)
    assert m.R[s, m.action_index("bet[39]")] == 0.0
    assert np.count_nonzero(m.R) == 50  # from s = 50..99, exactly one bet reaches the goal
