"""The automatic bi-level decomposition: structure, values, reference behaviour, plans, errors."""

import json

import numpy as np
import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive, lowlevel, subset_of, update_hl_state
from mdpdsl.bilevel.reference import ReferenceBiLevel
from mdpdsl.errors import MdpdslError
from mdpdsl.simulate import simulate
from mdpdsl.solvers import solve

EXAMPLES = ROOT / "examples"


def solved(example, params=None, fidelity="exact"):
    bl = derive(mdpdsl.check_file(EXAMPLES / example, params or {}), fidelity=fidelity)
    bl.solve()
    return bl


# ---------------------------------------------------------------- structure

@pytest.mark.parametrize("example,params", [
    ("rover_visit.mdp", {"N": 6, "T": 12}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {}),
])
def test_low_levels_are_projections_of_the_flat_model(example, params):
    # The optimistic and declared fidelities' low levels are compiled models of their own.
    flat = mdpdsl.compile_file(EXAMPLES / example, params)
    bl = derive(flat, fidelity="optimistic")
    bl.solve()
    S, A = flat.n_states, flat.n_actions
    digits = flat.codec.digits(np.arange(S))
    for k, low in enumerate(bl.lows):
        m = low.model
        p = low.project(digits)
        live = ~m.terminal[p] & ~flat.terminal
        rewards = sum(flat.reward_parts[n] for n in bl.structure.low_level_rewards(k if k < bl.n_targets else None))
        for la, fa in enumerate(low.flat_actions):
            states = np.flatnonzero(live & flat.mask[:, fa])
            assert np.array_equal(flat.mask[states, fa], m.mask[p[states], la])
            # rewards: the low level pays exactly obst + its own target's tgts terms
            assert np.allclose(m.R[p[states], la], rewards[states, fa], atol=0, rtol=0)
            # dynamics: the flat successor distribution, projected, is the low level's row
            Pf = flat.P[states * A + fa].tocoo()
            succ_ll = p[Pf.col]
            got = {}
            for r, c, v in zip(states[Pf.row], succ_ll, Pf.data, strict=True):
                got[(int(r), int(c))] = got.get((int(r), int(c)), 0.0) + v
            Pl = m.P[p[states] * m.n_actions + la].tocoo()
            want = {}
            for r, c, v in zip(states[Pl.row], Pl.col, Pl.data, strict=True):
                want[(int(r), int(c))] = want.get((int(r), int(c)), 0.0) + v
            assert got.keys() == want.keys()
            assert all(abs(got[key] - want[key]) < 1e-12 for key in got)


@pytest.mark.parametrize("example,params", [
    ("rover_visit.mdp", {"N": 6, "T": 12}),
    ("rover_measure_drill.mdp", {}),
    ("helicopter.mdp", {"T": 14, "B": 6}),
])
def test_exact_low_levels_are_the_compiled_low_level_models(example, params):
    # The exact fidelity reads every low level off one evaluation of the flat step; the result must be the
    # low level the compiler builds from its own IR (no goal terminal), row for row.
    from mdpdsl.bilevel.structure import low_level_ir
    from mdpdsl.lower import compile_ir

    bl = solved(example, params)
    for low in bl.lows[:bl.n_targets + 1]:
        got = low.model
        want = compile_ir(low_level_ir(bl.structure, low.target, until_goal=False).ir, max_states=None)
        assert got.action_names == want.action_names
        assert np.array_equal(got.mask, want.mask) and np.array_equal(got.terminal, want.terminal)
        assert np.array_equal(got.R, want.R)
        assert np.array_equal(got.P.indptr, want.P.indptr) and np.array_equal(got.P.indices, want.P.indices)
        assert np.allclose(got.P.data, want.P.data, rtol=0, atol=1e-15)


INDEPENDENT = """
mdp independent
discount 0.9
set targets = {a, b, c}
const value[targets] = {a: 3, b: 10, c: 6}
param T = 6
state t : 1..T + 1 telemetry clock init 1
state done[k in targets] : bool tracking init false
action wait : t' = t + 1
action collect[k in targets] when not done[k] : done[k]' = true, t' = t + 1
reward tgts gain[k in targets] : value[k] on collect[k]
reward obst idle : -0.5 on wait
terminal when t == T + 1
"""


def test_non_interacting_targets_bilevel_equals_flat():
    flat = mdpdsl.compile(INDEPENDENT)
    opt = solve(flat, "backward").value_at_init()
    for fidelity in ("exact", "optimistic"):
        bl = derive(flat, fidelity=fidelity)
        bl.solve()
        assert bl.value_at_init() == pytest.approx(opt, abs=1e-12)
    bl = derive(flat)
    bl.solve()
    assert bl.hl_value_at_init() == pytest.approx(opt, abs=1e-12)
    plan = bl.plan({"t": 1})
    assert [leg.target for leg in plan.legs] == ["b", "c", "a", None]  # largest value first, then finish
    assert plan.legs[-1].option == "finish"


@pytest.mark.parametrize("params", [{"N": 10}, {"N": 20}])
def test_exact_bilevel_is_optimal_on_the_experiment3_ladder(params):
    # Not guaranteed in general, but here the targets only interact through their order.
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", params)
    flat = solve(mir, "backward").value_at_init()
    bl = derive(mir)
    bl.solve()
    assert bl.value_at_init() >= 0.95 * flat
    assert bl.value_at_init() == pytest.approx(flat, rel=1e-12)


@pytest.mark.parametrize("example", ["rover_measure.mdp", "rover_measure_drill.mdp"])
def test_exact_bilevel_at_least_95_percent_with_measurements(example):
    mir = mdpdsl.check_file(EXAMPLES / example)
    flat = solve(mir, "backward").value_at_init()
    bl = derive(mir)
    bl.solve()
    assert bl.value_at_init() >= 0.95 * flat


def test_each_low_level_is_solved_exactly_once(monkeypatch):
    from mdpdsl.bilevel import exact

    calls, inside = [], []  # low levels solved: one at a time, or several at once (the numpy engine)
    real, real_many = exact.solve_target, exact.solve_targets

    def counting(bl, F, goals, k):
        if not inside:
            calls.append(k)
        return real(bl, F, goals, k)

    def counting_many(bl, F, goals, ks, executor=None):
        calls.extend(ks)
        inside.append(True)
        try:
            return real_many(bl, F, goals, ks, executor)
        finally:
            inside.pop()

    monkeypatch.setattr("mdpdsl.bilevel.exact.solve_target", counting)
    monkeypatch.setattr("mdpdsl.bilevel.exact.solve_targets", counting_many)
    bl = derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp"))
    bl.solve()
    bl.value_at_init()
    for s in ["x=1,y=1", "x=3,y=9,t=5,visited[2]=true", "x=10,y=1,t=19"]:
        bl.plan(s)
    sim = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    simulate(sim, bl.controller(sim), n=50, seed=1)
    assert sorted(calls, key=str) == sorted([0, 1, 2, None], key=str)
    assert bl.stats["low_level_solves"] == 4


def test_simulated_controller_matches_its_exact_value():
    flat = mdpdsl.compile_file(EXAMPLES / "rover_measure_drill.mdp")
    bl = derive(flat)
    bl.solve()
    exact = bl.value_at_init()
    res = simulate(flat, bl.controller(flat), n=4000, seed=11)
    assert abs(res.mean - exact) < 4 * res.stderr
    again = simulate(flat, bl.controller(flat), n=4000, seed=11)
    assert np.array_equal(res.returns, again.returns)


@pytest.mark.parametrize("example", ["rover_measure.mdp", "rover_visit.mdp"])
@pytest.mark.parametrize("fidelity", ["exact", "declared"])
def test_controller_exact_value_equals_its_simulation_from_every_start(example, fidelity):
    # Deterministic models: simulating once from every initial state is exact.  The declared high level
    # offers targets whose option has already ended (as the reference does); the controller must still
    # take a real action there, the same one in simulate() and in value_at_init().
    flat = mdpdsl.compile_file(EXAMPLES / example)
    bl = derive(flat, fidelity=fidelity)
    bl.solve()
    res = simulate(flat, bl.controller(flat), start=flat.init_index)
    assert res.mean == pytest.approx(bl.value_at_init(), abs=1e-9)


# ---------------------------------------------------------------- the reference's high level and bookkeeping

def hl_path(bl, start):
    code = bl.state_code(start)
    out = []
    while True:
        b = int(bl.high.best_of([code])[0])
        st = bl.codec.state(code)
        out.append((st["x"], st["y"], st["t"], bl.option_labels[b] if b >= 0 else None, float(bl.high.value_of([code])[0])))
        if b < 0:
            return out
        tr, row = bl.high.transitions_of(code)
        r = row * bl.n_options + b
        if tr.indptr[r + 1] == tr.indptr[r]:
            return out
        code = int(tr.succ[tr.indptr[r]])


def test_declared_fidelity_reproduces_the_reference_high_level():
    bl = solved("rover_visit.mdp", fidelity="declared")
    path = hl_path(bl, "x=6,y=7")
    # semantics.md 6.1: the current heuristic gives (9,2,10) -> (9,8,17) -> exit -> (10,10,20).
    assert [(x, y, t) for x, y, t, _o, _v in path] == [(6, 7, 1), (9, 2, 10), (9, 8, 17), (10, 10, 20)]
    assert [o for *_r, o, _v in path][:3] == ["1", "2", "finish"]
    g = 0.95
    values = [v for *_r, v in path]
    assert values[3] == pytest.approx(5.0)
    assert values[2] == pytest.approx(50 + g * 5)
    assert values[1] == pytest.approx(50 + g * (50 + g * 5))
    assert values[0] == pytest.approx(g * (50 + g * (50 + g * 5)))


def test_declared_fidelity_on_the_measurement_rover_picks_target_1_first():
    bl = solved("rover_measure.mdp", fidelity="declared")
    path = hl_path(bl, "x=6,y=8")
    assert [o for *_r, o, _v in path][:2] == ["1", "2"]


def test_reference_bookkeeping_reproduces_the_printed_case011_returns():
    ref = ReferenceBiLevel(mdpdsl.check_file(EXAMPLES / "rover_measure.mdp"), max_iters=200)
    ref.solve()
    ep = ref.episode("x=6,y=8")
    assert ep.reward == 49.47076627360481  # VizRoverWorld seed 11, printed to all digits
    assert [label for _s, label in ep.legs] == ["1", "2", "1"]
    assert [(s["x"], s["y"], s["t"]) for s, a, r in ep.steps if r == 50.0] == [(9, 2, 11), (9, 8, 18)]
    ep = ref.episode("x=1,y=4")
    assert round(ep.reward, 4) == 46.9972  # the seed-22 episode of the paper's figure
    # ... while the same path scores 50.5078 with the flat accounting
    flat = mdpdsl.compile_file(EXAMPLES / "rover_measure.mdp")
    res = simulate(flat, solve(flat, "backward"), n=1, start=np.array([flat.state_index("x=1,y=4")]))
    assert round(res.returns[0], 4) == 50.5078


def test_reference_bookkeeping_runs_every_case010_start_including_the_exit_leg():
    # semantics.md 4: from (5,6) the reference's high level picks the exit after target 1 (the reference
    # crashed there with a KeyError); the decision point at the exit then spawns one more one-step leg,
    # which starts with the target's own tracking reset (the reference's LLState is (x, y, t) only).
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    ref = ReferenceBiLevel(mir, max_iters=50)
    ref.solve()
    ep = ref.episode("x=5,y=6")
    assert [label for _s, label in ep.legs] == ["1", "finish", "1"]
    assert [(s["x"], s["y"], s["t"]) for s, _a, r in ep.steps if r == 50.0] == [(9, 2, 11)]
    flat = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    returns = ref.episodes(flat.codec.code_of_index(flat.init_index))
    assert returns.shape == (100,) and np.all(np.isfinite(returns))


# ---------------------------------------------------------------- plans, persistence, graph

def test_plan_from_off_nominal_states_and_stochastic_branches(tmp_path):
    bl = solved("rover_measure_drill.mdp")
    plan = bl.plan("x=2,y=2,t=9,measured[b]=true")
    doc = plan.to_json()
    assert doc["legs"] and doc["legs"][0]["steps"]
    assert doc["branches"], "stochastic durations must produce contingency branches"
    b = doc["branches"][0]
    assert 0 < b["probability"] < 1 and b["plan"]["legs"]
    assert abs(plan.value - bl.value("x=2,y=2,t=9,measured[b]=true")) < 1e-12
    text = plan.to_text()
    assert "leg 1" in text and "contingencies" in text
    json.dumps(doc)


def test_mission_save_load_plans_without_resolving(tmp_path, monkeypatch):
    bl = solved("rover_visit.mdp")
    path = bl.save(tmp_path / "mission.npz")

    def fail(*a, **k):
        raise AssertionError("re-solved a low level")

    monkeypatch.setattr("mdpdsl.bilevel.core.solve_low_level", fail)
    monkeypatch.setattr("mdpdsl.bilevel.exact.solve_target", fail)
    monkeypatch.setattr("mdpdsl.bilevel.exact.flat_step", fail)
    again = derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")).load(path)
    for s in ["x=6,y=7", "x=2,y=9,t=5,visited[2]=true"]:
        assert again.plan(s).to_json() == bl.plan(s).to_json()
    with pytest.raises(MdpdslError) as e:
        derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": 12})).load(path)
    assert e.value.diagnostics[0].code == "E803"


def _as_layout_3(path, out):
    """The mission at ``path`` rewritten as an ``exact-3`` mission (what commits before the option rows wrote):
    a reward and a row pointer per option state of the high level's options, no row ranks."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    stop, ropt, eptr = arrays.pop("opts_stop"), arrays.pop("opts_Ropt"), arrays.pop("opts_Eptr").astype(np.int64)
    arrays.pop("opts_rshift")
    arrays.pop("opts_Orank")
    n_hl = int(arrays["opts_loff"][sum(o["exit"] in ("continue", "next") for o in meta["options"])])
    run = np.flatnonzero(~stop[:n_hl])  # the high level's options' states with a row
    assert run.size == ropt.size
    per_state = np.zeros(n_hl)
    per_state[run] = ropt
    ends = np.zeros(n_hl + 1, dtype=np.int64)
    ends[run + 1] = np.diff(eptr)
    arrays.update(opts_stop=stop, opts_Ropt=per_state, opts_Eptr=np.cumsum(ends))
    meta["layout"] = "exact-3"
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez_compressed(out, **arrays)
    return out


@pytest.mark.parametrize("example,params", [("rover_visit.mdp", {}), ("rover_measure_drill.mdp", {}),
                                            ("helicopter.mdp", {"T": 20})])
def test_missions_of_the_per_state_option_layout_load_and_plan_the_same(tmp_path, example, params):
    bl = solved(example, params)
    codes = bl.roots()[:3]
    old = _as_layout_3(bl.save(tmp_path / "new.npz"), tmp_path / "old.npz")
    again = derive(mdpdsl.check_file(EXAMPLES / example, params)).load(old)
    for f in bl.exact.opts._fields:
        a, b = np.asarray(getattr(bl.exact.opts, f)), np.asarray(getattr(again.exact.opts, f))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), f
    assert [again.plan(int(c)).to_json() for c in codes] == [bl.plan(int(c)).to_json() for c in codes]
    assert again.values(codes).tobytes() == bl.values(codes).tobytes()


def test_subset_of_and_update_hl_state_round_trip():
    bl = solved("rover_visit.mdp")
    state = {"x": 3, "y": 4, "t": 7, "visited[1]": True, "visited[2]": False, "visited[3]": False}
    ll = subset_of(bl, state, "2")
    assert ll == {"x": 3, "y": 4, "t": 7, "visited[2]": False}
    moved = dict(ll, x=9, y=8, t=12)
    moved["visited[2]"] = True
    up = update_hl_state(bl, state, "2", moved)
    assert up == {"x": 9, "y": 8, "t": 12, "visited[1]": True, "visited[2]": True, "visited[3]": False}


def test_graph_and_exported_levels(tmp_path):
    bl = solved("rover_visit.mdp")
    g = bl.graph
    assert g.number_of_nodes() == bl.high.codes.size + 1
    assert all("option" in d and d["weight"] >= 0 for _u, _v, d in g.edges(data=True))
    out = bl.export(tmp_path / "levels")
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["low_level"]) == 4 and manifest["high_level"]["options"] == bl.option_labels
    hl = mdpdsl.load(out / manifest["high_level"]["file"])
    pol = solve(hl, "backward")
    idx = hl.codec.index_of_code(bl.high.codes)
    assert np.allclose(pol.values[idx], bl.high.values, atol=1e-12)
    low = mdpdsl.load(out / manifest["low_level"][0]["file"])
    assert low.n_states == bl.lows[0].model.n_states


def test_the_dependency_graph_records_what_each_expression_reads():
    dec = derive(mdpdsl.check_file(EXAMPLES / "rover_measure.mdp", {})).structure
    g = dec.dependencies  # built on first use, then kept
    assert g is dec.dependencies
    components = {n for n, d in g.nodes(data=True) if d["kind"] == "component"}
    assert components == {f"state:{c.name}" for c in dec.ir.components}
    expressions = [n for n, d in g.nodes(data=True) if d["kind"] == "expression"]
    assert expressions
    assert all(u in expressions and v in components for u, v in g.edges())
    assert any(v == "state:x" for _u, v in g.edges())


def test_the_exact_solve_imports_neither_networkx_nor_scipy_sparse():
    # Both cost start-up time and memory in every `solve --bilevel` process; the exact fidelity needs neither.
    import subprocess
    import sys

    code = ("import sys, mdpdsl\n"
            "from mdpdsl.bilevel import derive\n"
            "bl = derive(mdpdsl.check_file(sys.argv[1], {'N': 6, 'T': 12}))\n"
            "bl.solve(); bl.value_at_init(); bl.plan('x=2,y=2,t=1')\n"
            "print(' '.join(m for m in ('networkx', 'scipy.sparse') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code, str(EXAMPLES / "rover_visit.mdp")], capture_output=True,
                         text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


# ---------------------------------------------------------------- errors

def err(text_or_ir, fidelity="exact"):
    mir = mdpdsl.check(text_or_ir) if isinstance(text_or_ir, str) else text_or_ir
    with pytest.raises(MdpdslError) as e:
        bl = derive(mir, fidelity=fidelity)
        bl.solve()
    return e.value.diagnostics[0]


def test_clear_errors():
    base = INDEPENDENT
    d = err(base.replace("state done[k in targets] : bool tracking init false", "state done[k in targets] : bool telemetry init false"))
    assert d.code == "E700"
    d = err(base.replace("param T = 6", "param T = 6\nstate fuel : 0..3 tracking init 3").replace(
        "action wait : t' = t + 1", "action wait : t' = t + 1, fuel' = max(fuel - 1, 0)"))
    assert d.code == "E704" and "fuel" in d.message
    d = err(base + "\ngoal[k in targets] : done[k] and t == 0\n")
    assert d.code == "E702"
    d = err(base, fidelity="declared")
    assert d.code == "E703" and "heuristic" in d.message
    d = err(base, fidelity="perfect")
    assert d.code == "E703" and "exact" in d.hint
    design = mdpdsl.check_file(ROOT / "tests" / "fixtures" / "design_example.mdp")
    d = err(design)
    assert d.code == "E701" and "guard of action 'measure'" in d.message and d.span.line > 0
    assert "measured[" in d.message


@pytest.mark.parametrize("example", ["rover_measure_drill.mdp", "rover_visit.mdp"])
def test_simulation_from_the_model_text_matches_the_matrices(example):
    flat = mdpdsl.compile_file(EXAMPLES / example)
    bl = derive(flat)
    bl.solve()
    on_matrices = simulate(flat, bl.controller(flat), n=400, seed=21)
    on_text = simulate(flat.ir, bl.controller(None), n=400, seed=21)
    assert np.array_equal(on_matrices.returns, on_text.returns)
    # and a stationary flat policy on the matrices samples the same successors
    pol = solve(flat, "backward")
    again = simulate(flat, pol, n=400, seed=21)
    assert again.returns.shape == on_matrices.returns.shape


def test_simulate_bilevel_cli_needs_no_flat_matrices(cli):
    # 65 M flat states, far past 3 GB as matrices: the simulation runs from the model text (a few episodes show it)
    r = cli("simulate", EXAMPLES / "rover_targets.mdp", "-p", "TARGETS=8", "--bilevel", "-n", "10", "--seed", "2",
            "--json", "--max-memory", "3G")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["n"] == 10


def _whole_matrix_reach_and_pre_goal(model, policy, goal):
    """The definitions as whole-matrix products and a fixed point: slow and obviously right."""
    S, A = model.n_states, model.n_actions
    P = model.P
    reach = goal.copy()
    while True:
        hit = (P @ reach.astype(float)).reshape(S, A) > 0
        new = reach | (~model.terminal & (hit & model.mask).any(axis=1))
        if (new == reach).all():
            break
        reach = new
    stops0 = model.terminal | ~reach
    V = policy.values
    Q = model.R + model.discount * (P @ V).reshape(S, A)
    optimal = model.mask & (Q >= (V - 1e-9 * (1 + np.abs(V)))[:, None])
    positive = (P > 0).astype(float)
    completes = ((positive @ np.ones(S)) > 0) & ((positive @ (~goal).astype(float)) == 0)
    completes = completes.reshape(S, A)
    pre = ~stops0 & optimal.any(axis=1) & ~(optimal & ~completes).any(axis=1)
    return reach, stops0, pre, optimal & completes & pre[:, None]


@pytest.mark.parametrize("example,params", [
    ("rover_visit.mdp", {}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {}),
])
def test_reach_and_pre_goal_match_their_definitions(example, params):
    from mdpdsl.bilevel.structure import low_level_ir
    from mdpdsl.lower import Lowering, compile_ir

    dec = derive(mdpdsl.check_file(EXAMPLES / example, params)).structure
    found_pre = False
    for k in range(len(dec.targets)):
        spec = low_level_ir(dec, k)
        model = compile_ir(spec.ir, max_states=None)
        policy = solve(model, "backward")
        goal = lowlevel._mask_of(Lowering(spec.ir), spec.goal, model.n_states)
        reach, stops0, pre, completing = _whole_matrix_reach_and_pre_goal(model, policy, goal)
        assert np.array_equal(lowlevel._reach(model, goal), reach)
        got_pre, got_completing = lowlevel._pre_goal(model, policy, goal, stops0)
        assert np.array_equal(got_pre, pre) and np.array_equal(got_completing, completing)
        found_pre |= bool(pre.any())
    assert found_pre  # the comparison is not vacuous
