"""Solver backends: textbook values, cross-checks between backends, the reference's capped GS."""

import json

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.errors import MdpdslError
from mdpdsl.policy import load_policy
from mdpdsl.simulate import simulate
from mdpdsl.solvers import backends, solve

PUTERMAN = """
mdp puterman
discount 0.95
state s : {s1, s2} init s1
action a11 when s == s1 : 0.5 : s' = s1 | 0.5 : s' = s2
action a12 when s == s1 : s' = s2
action a21 when s == s2 : s' = s2
reward r11 : 5 on a11
reward r12 : 10 on a12
reward r21 : -1 on a21
"""

FOREST = """
mdp forest
discount 0.96
param S = 3
param r1 = 4
param r2 = 2
param p = 0.1
state age : 0..S - 1 init 0
action wait : p : age' = 0 | 1 - p : age' = min(age + 1, S - 1)
action cut : age' = 0
reward harvest_wait : r1 when age == S - 1 on wait
reward harvest_cut : (if age == S - 1 then r2 else if age == 0 then 0 else 1) on cut
"""

EXACT = ["vi", "gs", "numba", "pi"]


def exact_options(name):
    # gs defaults to the reference's loose stopping rule; tighten it for value comparisons.
    return {"tol": 1e-13, "max_iter": 100_000} if name == "gs" else ({"tol": 1e-13} if name in ("vi", "numba") else {})


@pytest.mark.parametrize("backend", EXACT)
def test_puterman_analytic_values(backend):
    lam = 0.95
    m = mdpdsl.compile(PUTERMAN)
    pol = solve(m, backend, **exact_options(backend))
    v2 = -1 / (1 - lam)
    v1 = max((5 + 0.5 * lam * v2) / (1 - 0.5 * lam), 10 + lam * v2)
    assert abs(pol.value({"s": "s1"}) - v1) < 1e-10
    assert abs(pol.value({"s": "s2"}) - v2) < 1e-10
    assert pol.action({"s": "s1"}) == "a11"  # (5 - 9.5)/0.525 = -8.57 > -9
    assert pol.converged


@pytest.mark.parametrize("lam", [0.5, 0.9, 0.99])
def test_puterman_other_discounts(lam):
    m = mdpdsl.compile(PUTERMAN.replace("discount 0.95", f"discount {lam}"))
    pol = solve(m, "pi")
    v2 = -1 / (1 - lam)
    a11 = (5 + 0.5 * lam * v2) / (1 - 0.5 * lam)
    a12 = 10 + lam * v2
    assert abs(pol.value("s=s1") - max(a11, a12)) < 1e-10
    assert pol.action("s=s1") == ("a11" if a11 > a12 else "a12")


def test_forest_documented_policy_and_toolbox_agreement():
    pytest.importorskip("mdptoolbox.example")
    import mdptoolbox.example
    import mdptoolbox.mdp

    m = mdpdsl.compile(FOREST)
    P, R = mdptoolbox.example.forest()
    for a in range(2):
        assert np.array_equal(m.transition(a).toarray(), P[a])
    assert np.array_equal(m.R, R)
    for backend in EXACT:
        pol = solve(m, backend, **exact_options(backend))
        # MDPtoolbox documents the optimal policy (0, 0, 0): always wait.
        assert [pol.action(f"age={s}") for s in range(3)] == ["wait"] * 3
    # Its policy iteration (exact) agrees with our values.
    pi = mdptoolbox.mdp.PolicyIteration(P, R, 0.96)
    pi.run()
    ours = solve(m, "pi")
    assert np.allclose(ours.values, pi.V, atol=1e-9)


@pytest.mark.parametrize("example,params", [
    ("rover_visit.mdp", {}),
    ("rover_visit.mdp", {"N": 12}),
    ("rover_measure.mdp", {}),
])
def test_exact_backends_agree_on_rovers(example, params):
    m = mdpdsl.compile_file(EXAMPLES / example, params)
    ref = solve(m, "backward")
    assert ref.guarantee.startswith("exact")
    for backend in EXACT:
        pol = solve(m, backend, **exact_options(backend))
        assert np.max(np.abs(pol.values - ref.values)) <= 1e-8, backend
    streamed = solve(mdpdsl.check_file(EXAMPLES / example, params), "backward")
    assert np.array_equal(streamed.values, ref.values)
    assert np.array_equal(streamed.actions, ref.actions)


def test_deterministic_backends_agree_bitwise_with_the_reference_tiebreak():
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    ref = solve(m, "backward")
    for backend in ("vi", "gs", "numba"):
        pol = solve(m, backend, **exact_options(backend))
        assert np.array_equal(pol.values, ref.values), backend
        assert np.array_equal(pol.actions, ref.actions), backend


def test_reference_flat_return_case011():
    # BiMDPs.jl VizRoverWorld (seed 11, start (6,8,1)): flat return 72.2308159332722.
    m = mdpdsl.compile_file(EXAMPLES / "rover_measure.mdp")
    pol = solve(m, "backward")
    start = m.state_index({"x": 6, "y": 8})
    res = simulate(m, pol, n=1, start=np.array([start]))
    assert res.returns[0] == 72.2308159332722
    # Seed-22 start (1,4,1): flat return 50.5078 (printed to 4 decimals).
    res = simulate(m, pol, n=1, start=np.array([m.state_index("x=1,y=4")]))
    assert round(res.returns[0], 4) == 50.5078


def exact_return(m, actions):
    """Expected return of a stationary policy from the initial distribution (clock models)."""
    S, A = m.n_states, m.n_actions
    V = np.zeros(S)
    for i in range(m.layers.size - 2, -1, -1):
        lo, hi = m.layers[i], m.layers[i + 1]
        a = np.maximum(actions[lo:hi].astype(int), 0)
        v = m.R[np.arange(lo, hi), a] + m.discount * (m.P[np.arange(lo, hi) * A + a] @ V)
        V[lo:hi] = np.where(actions[lo:hi] < 0, 0.0, v)
    return float(m.init_prob @ V[m.init_index])


def test_gs_iteration_caps_reproduce_reference_curve():
    # Experiment 1 (case010): capped Gauss-Seidel = k-step lookahead; converges at sweep T + 1 = 21.
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    caps = [1, 5, 8, 10, 15, 20, 21, 30, 50]
    exact, sims = [], []
    for cap in caps:
        pol = solve(m, "gs", max_iter=cap)
        exact.append(exact_return(m, pol.actions))
        sims.append(simulate(m, pol, n=500, seed=2023).mean)
        assert pol.converged == (cap >= 21)
        assert pol.iterations == min(cap, 21)
    assert all(b >= a - 1e-9 for a, b in zip(exact[:6], exact[1:7], strict=True))  # rising up to T + 1
    assert exact[0] < 0 < exact[1] < exact[2] < exact[3] < exact[4] < exact[5]
    assert exact[6] == exact[7] == exact[8]  # flat from T + 1 on
    assert sims[6] == sims[7] == sims[8]  # same policy, same seeds
    optimum = solve(m, "backward").value_at_init()
    assert abs(exact[6] - optimum) < 1e-9
    # The reference's 500-episode means (semantics.md 6.1) lie within 4 standard errors of ours.
    reference = {1: -0.9560, 5: 32.8203, 8: 55.6666, 10: 61.4410, 15: 62.8898, 20: 62.6801, 50: 62.4856}
    reference_std = {1: 20.18, 5: 33.25, 8: 28.33, 10: 20.98, 15: 19.15, 20: 18.35, 50: 17.65}
    for cap, mu in reference.items():
        ours = exact[caps.index(cap)]
        assert abs(ours - mu) < 4 * reference_std[cap] / np.sqrt(500), cap


def test_model_free_learners_are_seeded_and_improve():
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    for name in ("qlearning", "sarsa"):
        a = solve(m, name, max_iter=2000, seed=5)
        b = solve(m, name, max_iter=2000, seed=5)
        assert np.array_equal(a.values, b.values)
        assert len(a.info["curve"]) == 200
        c = solve(m, name, max_iter=2000, seed=6)
        assert not np.array_equal(a.values, c.values)
    few = simulate(m, solve(m, "qlearning", max_iter=50, seed=1), 500, seed=3).mean
    many = simulate(m, solve(m, "qlearning", max_iter=20000, seed=1), 500, seed=3).mean
    assert many > few + 20


def test_policy_queries_save_load_csv(tmp_path):
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    pol = solve(m, "backward")
    s = {"x": 6, "y": 7}
    v = pol.value(s)
    assert v == pol.values[m.state_index(s)]
    assert pol.action("x=6,y=7,t=1,visited[1]=false,visited[2]=false,visited[3]=false") in m.action_names
    path = pol.save(tmp_path / "p.npz")
    back = load_policy(path)
    assert np.array_equal(back.values, pol.values) and np.array_equal(back.actions, pol.actions)
    assert back.value(s) == v and back.value_at_init() == pol.value_at_init()
    csv_path = pol.to_csv(tmp_path / "p.csv")
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",")[:4] == ["state", "x", "y", "t"]
    assert len(lines) == m.n_states + 1
    with pytest.raises(MdpdslError) as e:
        pol.value({"x": 60, "y": 1})
    assert e.value.diagnostics[0].code == "E802"


def test_simulation_is_deterministic_for_a_seed_and_stochastic_models_work():
    m = mdpdsl.compile(FOREST)
    pol = solve(m, "pi")
    a = simulate(m, pol, n=2000, seed=9)
    b = simulate(m, pol, n=2000, seed=9)
    assert np.array_equal(a.returns, b.returns)
    assert abs(a.mean - pol.value_at_init()) < 5 * a.stderr


def test_unknown_backend_and_unsupported_model():
    m = mdpdsl.compile(FOREST)
    with pytest.raises(MdpdslError) as e:
        solve(m, "bakward")
    d = e.value.diagnostics[0]
    assert d.code == "E800" and "backward" in d.hint
    with pytest.raises(MdpdslError) as e:
        solve(m, "backward")
    assert e.value.diagnostics[0].code == "E801"
    assert "clock" in e.value.diagnostics[0].message
    assert set(EXACT + ["backward", "qlearning", "sarsa"]) <= set(backends())


def test_cli_solve_json_and_exit_codes(cli, tmp_path):
    r = cli("solve", EXAMPLES / "rover_visit.mdp", "--json", "--at", "x=6,y=7", "-o", tmp_path / "p.npz")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("backend", "value_at_init", "solve_seconds", "iterations", "residual", "value", "action"):
        assert key in out
    assert out["backend"] == "matrixfree"  # the default for a model file (issue 17)
    r = cli("solve", EXAMPLES / "rover_visit.mdp", "--backend", "vi", "--max-iter", "3")
    assert r.returncode == 3 and "warning" in r.stderr and "residual" in r.stderr
    r = cli("solve", EXAMPLES / "rover_visit.mdp", "--backend", "nope")
    assert r.returncode == 1 and "unknown backend" in r.stderr and "Traceback" not in r.stderr
    r = cli("simulate", EXAMPLES / "rover_visit.mdp", "--policy", tmp_path / "p.npz", "-n", "50", "--seed", "1", "--json")
    assert r.returncode == 0, r.stderr
    sim = json.loads(r.stdout)
    assert set(sim) >= {"mean", "std", "stderr", "n"} and sim["n"] == 50
    r = cli("solve", EXAMPLES / "rover_visit.mdp", "--at", "x=6")
    assert r.returncode == 1 and "'y'" in r.stderr


@pytest.mark.parametrize("example,params", [
    ("puterman.mdp", {}),
    ("forest.mdp", {}),
    ("forest.mdp", {"S": 10}),
    ("slippery_grid.mdp", {}),
    ("rover_visit.mdp", {}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {}),
    ("rover_targets.mdp", {"N": 12, "TARGETS": 3}),
])
def test_all_exact_backends_agree_on_every_example(example, params):
    m = mdpdsl.compile_file(EXAMPLES / example, params)
    names = EXACT + (["backward"] if m.layers is not None else [])
    pols = {b: solve(m, b, **exact_options(b)) for b in names}
    ref = pols["backward" if m.layers is not None else "pi"]
    for b, pol in pols.items():
        assert np.max(np.abs(pol.values - ref.values)) <= 1e-8, b
        assert pol.converged, b


EVERY_EXAMPLE = [
    ("puterman.mdp", {}), ("forest.mdp", {}), ("slippery_grid.mdp", {}), ("rover_visit.mdp", {"N": 8}),
    ("rover_measure.mdp", {"N": 6}), ("rover_measure_drill.mdp", {}), ("rover_targets.mdp", {"N": 8, "TARGETS": 3}),
    ("helicopter.mdp", {}), ("jack_car_rental.mdp", {}), ("gambler.mdp", {}), ("site_survey.mdp", {}),
]


@pytest.mark.parametrize("example,params", EVERY_EXAMPLE, ids=lambda v: v if isinstance(v, str) else "")
def test_every_exact_backend_agrees_to_1e_12_on_every_example(example, params):
    """vi, gs, numba, pi, matrixfree (and backward with a clock) against each other, relative to the values' size,
    and against an independent dense value iteration where the model is small enough to hold densely."""
    from support.indep import dense_model, value_iteration

    mir = mdpdsl.check_file(EXAMPLES / example, params)
    m = mdpdsl.lower.compile_ir(mir)
    names = EXACT + (["backward"] if m.layers is not None else [])
    values = {b: solve(m, b, **exact_options(b)).values for b in names}
    values["matrixfree"] = solve(mir, "matrixfree", **exact_options("vi")).values
    ref = values["backward" if m.layers is not None else "pi"]
    scale = max(1.0, float(np.max(np.abs(ref))))
    for b, v in values.items():
        assert np.max(np.abs(v - ref)) <= 1e-12 * scale, (b, np.max(np.abs(v - ref)))
    if m.n_states * m.n_states * m.n_actions <= 3e7:
        P, R, mask = dense_model(m)
        indep = value_iteration(P, R, mask, m.discount, tol=1e-14 * scale)
        assert np.max(np.abs(indep - ref)) <= 1e-12 * scale


def test_simulate_does_not_modify_the_start_states_it_is_given():
    # Experiments reuse one array of start states for every solver.
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    pol = solve(m, "backward")
    start = np.random.default_rng(0).choice(np.asarray(m.init_index, dtype=np.int64), size=50)
    before = start.copy()
    first = simulate(m, pol, n=50, start=start)
    assert np.array_equal(start, before)
    assert np.array_equal(simulate(m, pol, n=50, start=start).returns, first.returns)
