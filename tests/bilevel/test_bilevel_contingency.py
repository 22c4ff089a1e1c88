"""Issue 13: the exact bi-level controller off-nominal — the audit, plan = controller, simulation, memory.

Every figure is the controller's exact value (not a sample) against the flat
optimum (exact backward induction), except the simulation check, which is a
Monte-Carlo run of the controller on the model text compared within 4
standard errors.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from support.paths import MISSIONS, ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.bilevel.audit import flat_optimum
from mdpdsl.errors import MdpdslError
from mdpdsl.simulate import simulate

EXAMPLES = ROOT / "examples"

#: Every example with a bi-level structure (small sizes), and the test missions that are not examples.
CASES = [
    (EXAMPLES / "rover_visit.mdp", {}),
    (EXAMPLES / "rover_measure.mdp", {}),
    (EXAMPLES / "rover_measure_drill.mdp", {}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 5, "T": 8}),
    (EXAMPLES / "helicopter.mdp", {}),
    (MISSIONS / "drill3.mdp", {}),
    (MISSIONS / "patrol.mdp", {}),
    (MISSIONS / "relay.mdp", {}),
    (MISSIONS / "sample_return.mdp", {}),
    (MISSIONS / "windows.mdp", {"FAIL": 0.35}),
    (EXAMPLES / "helicopter.mdp", {"TARGETS": 6, "T": 30, "B": 8, "WIND": 0.3}),
    (MISSIONS / "windy_search.mdp", {"WIND": 0.3}),
    (MISSIONS / "heli_graph.mdp", {"SAMPLE_OK": 0.5, "FAIL": 0.2}),
    (MISSIONS / "orbit_inspect.mdp", {"F": 6, "T": 28}),
    (MISSIONS / "mars_cache.mdp", {"CORE_OK": 0.5, "SEAL_OK": 0.65, "SEAL_LOSS": 0.15, "BACK": 0.2}),
    (MISSIONS / "glider_vents.mdp", {}),
]
IDS = [f"{p.stem}-{'-'.join(f'{k}{v}' for k, v in q.items()) or 'defaults'}" for p, q in CASES]
#: The first cases are small: their solved controllers are kept for the tests that ask them more (the plan, a
#: simulation, the audit against a made-up optimum), which run on one pytest-xdist worker to share them.
SMALL = 5
SMALL_GROUP = pytest.mark.xdist_group("bilevel-contingency-small-cases")
CASE_PARAMS = [pytest.param(p, q, id=i, marks=SMALL_GROUP if n < SMALL else ())
               for n, ((p, q), i) in enumerate(zip(CASES, IDS, strict=True))]

_SOLVED: dict = {}


def _key(path, params):
    return str(path), tuple(sorted(params.items()))


def solved(path, params):
    """``(bl, audit, V)`` of a case: the solved controller, its audit at 60 states (seed 3), the flat optimum."""
    key = _key(path, params)
    if key not in _SOLVED:
        bl = derive(mdpdsl.check_file(path, params))
        bl.solve()
        V, _pol = flat_optimum(bl.ir)
        small = {_key(*case) for case in CASES[:SMALL]}
        for old in [k for k in _SOLVED if k not in small]:  # keep one larger solved model at a time
            del _SOLVED[old]
        _SOLVED[key] = (bl, bl.audit(60, seed=3, flat=V), V)
    return _SOLVED[key]


@pytest.mark.parametrize("path,params", CASE_PARAMS)
def test_the_controller_is_near_optimal_from_random_states(path, params):
    bl, audit, _V = solved(path, params)
    assert audit.n == 60
    assert audit.mean_ratio >= 0.995
    assert audit.within_1pct >= 0.99
    assert audit.worst_ratio >= 0.9
    assert audit.init_ratio >= 0.999
    # Re-deciding at every step never lowers the exact value against re-deciding only where options stop, and the
    # rollout never lowers it against the controller it improves on.
    assert np.all(audit.controller >= audit.high_level - 1e-9 * np.maximum(1.0, np.abs(audit.high_level)))
    assert bl.rollout == 2
    base = bl.exact.base_values(bl.keys_of_codes(audit.codes))
    assert np.all(audit.controller >= base - 1e-9 * np.maximum(1.0, np.abs(base)))


def test_moves_tied_for_the_leg_are_weighed_by_what_follows():
    # patrol with a longer horizon and a larger battery: from the start, option 3's leg is as short going down
    # as going right, its low level takes the first (down, through the rough terrain) and the optimum the other.
    # Weighing every flat action as good by one step and the high level's values (weigh_ties) takes the ratio at
    # the initial distribution from 0.9941 to 0.9996, and can only raise the controller's value.  (The default
    # lookahead does not see it: the two moves tie on the high level's values too.)
    mir = mdpdsl.check_file(MISSIONS / "patrol.mdp", {"T": 34, "B": 18})
    V, _pol = flat_optimum(mir)  # solved once for both audits
    plain = derive(mir, weigh_ties=False, rollout=0)  # the base controller: the rollout would hide it
    plain.solve()
    a0 = plain.audit(60, seed=3, flat=V)
    assert a0.init_ratio < 0.995
    bl = derive(mir, rollout=0)  # a small split: weighs ties by default
    assert bl.weigh_ties
    assert not derive(mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", {"TARGETS": 5})).weigh_ties  # 8 M keys
    bl.solve()
    a1 = bl.audit(60, seed=3, flat=V)
    assert a1.init_ratio >= 0.999 and a1.mean_ratio >= 0.995 and a1.worst_ratio >= 0.9
    assert np.all(a1.controller >= a0.controller - 1e-9 * np.maximum(1.0, np.abs(a0.controller)))


@SMALL_GROUP
@pytest.mark.parametrize("path,params", CASES[:SMALL], ids=IDS[:SMALL])
def test_the_plan_value_is_the_controller_value_and_a_simulation_agrees(path, params):
    bl, audit, _V = solved(path, params)
    rng = np.random.default_rng(11)
    for code in rng.choice(audit.codes, size=3, replace=False):
        code = int(code)
        exact = bl.value(code)
        plan = bl.plan(code)
        assert abs(plan.value - exact) <= 1e-9 * max(1.0, abs(exact))
        assert abs(plan.to_json()["value"] - exact) <= 1e-9 * max(1.0, abs(exact))
        n = 2000
        res = simulate(bl.ir, bl.controller(None), n=n, seed=5, start=np.full(n, code, dtype=np.int64))
        assert abs(res.mean - exact) <= 4 * res.stderr + 1e-9, (bl.codec.state(code), res.mean, res.stderr, exact)


@SMALL_GROUP
def test_the_audit_can_fail():
    # The same audit against a made-up optimum twice the real one: every ratio is about 1/2.
    bl, _audit, V = solved(*CASES[0])
    worse = bl.audit(40, seed=3, flat=2 * V)
    assert worse.mean_ratio == pytest.approx(0.5, abs=1e-9)
    assert worse.within_1pct == 0.0


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mdpdsl", *map(str, args)], capture_output=True, text=True, cwd=ROOT)


def test_solve_audit_json_and_text():
    out = _cli("solve", EXAMPLES / "rover_measure.mdp", "--bilevel", "--audit", "25", "--seed", "2", "--json")
    assert out.returncode == 0, out.stderr
    a = json.loads(out.stdout)["audit"]
    assert a["n"] == 25 and a["seed"] == 2
    for key in ("mean_ratio", "worst_ratio", "within_1pct", "init_ratio"):
        assert 0.99 <= a[key] <= 1.0 + 1e-9, key
    text = _cli("solve", EXAMPLES / "rover_measure.mdp", "--bilevel", "--audit", "25", "--seed", "2")
    assert text.returncode == 0, text.stderr
    assert "audit over 25 random non-terminal states" in text.stdout
    assert "within 1 %: 100.0 %" in text.stdout


@pytest.mark.parametrize("args,message", [
    (("--audit", "5"), "--audit only applies with --bilevel"),
    (("--bilevel", "--audit", "0"), "must be at least 1"),
    (("--bilevel", "--audit-min-value", "1"), "--audit-min-value only applies with --audit"),
])
def test_solve_audit_refusals(args, message):
    out = _cli("solve", EXAMPLES / "rover_visit.mdp", *args)
    assert out.returncode != 0
    assert message in out.stderr
    assert "Traceback" not in out.stderr


@SMALL_GROUP
def test_the_audit_refuses_a_flat_model_over_the_memory_limit():
    bl, _audit, _V = solved(*CASES[0])
    with pytest.raises(MdpdslError) as err:
        bl.audit(5, max_memory=1 << 20)
    assert err.value.diagnostics[0].code == "E601"


@pytest.mark.parametrize("name, params", [
    ("rover_visit.mdp", {"N": 20}),  # deterministic moves: at most one end per option state
    ("helicopter.mdp", {}),  # wind failures: end distributions spread over arrival times
    ("rover_measure.mdp", {"N": 30, "T": 60}),
    ("rover_visit.mdp", {"N": 50}),  # past the numpy engine's limit: the numba engine
])
def test_the_bilevel_memory_estimate_is_within_1_5x_of_the_measured_peak(name, params):
    # E601 refuses a split on this estimate: it must not be below what the solve really takes (measured as
    # the peak resident set of a fresh `mdpdsl solve --bilevel`, the command it guards), nor far above it.
    from mdpdsl.parallel.memory import estimate

    mir = mdpdsl.check_file(EXAMPLES / name, params)
    est = estimate(mir, "bilevel").bytes / 2**20
    pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
    command = [sys.executable, "-m", "mdpdsl", "solve", EXAMPLES / name, *pargs, "--bilevel", "--json"]
    # Run twice, measure the second: with a cold numba cache the first compiles the kernels it uses (LLVM takes
    # ~50-250 MB more, once per machine), which the estimate does not count.
    for _ in range(2):
        r = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=600)
        assert r.returncode == 0, r.stderr
    peak = json.loads(r.stdout)["peak_memory_mb"]
    assert peak <= est <= 1.5 * peak, (est, peak)


def test_more_alternatives_never_lower_the_controller_value_and_the_mission_keeps_them(tmp_path):
    # The controller's candidates with N alternatives include those with fewer, and it takes the best option
    # unless another candidate is strictly better by its exact one-step value: more can only raise its value.
    mir = mdpdsl.check_file(MISSIONS / "sample_return.mdp", {"T": 30})
    codes = None
    values = []
    for alt in (0, 1, 2):
        bl = derive(mir, alternatives=alt, rollout=0)  # the base controller's candidates
        bl.solve()
        if codes is None:
            codes = bl.audit(200, seed=1).codes
        values.append(bl.values(codes))
        hl = bl.high_level_values(codes)
        assert np.all(values[-1] >= hl - 1e-9 * np.maximum(1.0, np.abs(hl)))
    tol = 1e-9 * np.maximum(1.0, np.abs(values[0]))
    assert np.all(values[1] >= values[0] - tol) and np.all(values[2] >= values[1] - tol)
    assert np.any(values[1] > values[0] + tol)  # and on this mission it matters
    path = bl.save(tmp_path / "m.npz")
    back = derive(mir).load(path)
    assert back.alternatives == 2
    code = int(codes[0])
    assert abs(back.plan(code).value - values[2][0]) <= 1e-9 * max(1.0, abs(values[2][0]))


def test_a_mission_that_keeps_three_courses_open():
    # Without the lookahead, one option besides the best leaves the worst audited state of sample_return6 at ~0.80
    # of the optimum (300 states, seed 7; two alternatives: 0.98); the default controller holds the thresholds.
    mir = mdpdsl.check_file(MISSIONS / "sample_return6.mdp")
    bl = derive(mir)
    bl.solve()
    audit = bl.audit(60, seed=3)
    assert audit.mean_ratio >= 0.995 and audit.within_1pct >= 0.99 and audit.worst_ratio >= 0.9
    assert audit.init_ratio >= 0.999


def test_the_lookahead_takes_the_move_no_option_takes(tmp_path):
    # windy_search in strong wind: from x=1,y=0,t=16 with targets 3 and 4 found, the optimum heads north between
    # targets 1 and 2 (a gust east makes 1 the better goal) while every option's next move is west or east; only
    # the one-step lookahead on the high level's values weighs north.  Without it the worst of 300 audited
    # states is 0.70 of the optimum; with it every one is at the optimum, and no state's value is lower.
    mir = mdpdsl.check_file(MISSIONS / "windy_search.mdp", {"WIND": 0.3})
    V, _pol = flat_optimum(mir)  # solved once for both audits
    plain = derive(mir, lookahead=False, weigh_ties=False, rollout=0)
    plain.solve()
    a0 = plain.audit(300, seed=7, flat=V)
    assert a0.worst_ratio < 0.9
    bl = derive(mir, weigh_ties=False, rollout=0)
    assert bl.lookahead
    bl.solve()
    a1 = bl.audit(300, seed=7, flat=V)
    assert a1.worst_ratio >= 0.999 and a1.mean_ratio >= 0.999
    assert np.all(a1.controller >= a0.controller - 1e-9 * np.maximum(1.0, np.abs(a0.controller)))
    state = "x=1,y=0,hp=2,t=16,found[3]=true,found[4]=true"
    assert bl.value(state) > plain.value(state) + 1.0
    back = derive(mir, lookahead=False, weigh_ties=True).load(bl.save(tmp_path / "m.npz"))
    assert back.lookahead and not back.weigh_ties  # the mission keeps the controller it was solved with
    assert abs(back.plan(state).value - bl.value(state)) <= 1e-9 * max(1.0, abs(bl.value(state)))
    for flag in (["--no-lookahead"], ["--no-weigh-ties"], ["--rollout", "1"], ["--rollout", "0"],
                 ["--alternatives", "0"]):
        r = _cli("solve", MISSIONS / "windy_search.mdp", *flag)
        assert r.returncode != 0 and "E804" in r.stderr and f"{flag[0]} only applies with --bilevel" in r.stderr


def test_the_rollout_takes_the_wait_the_high_level_under_rates(tmp_path):
    # glider_vents in a strong current (an independent audit's mission): the optimum rides the current or waits
    # for a vent worth more at night, and the high level's values under-rate where that leads, so none of the
    # controller's candidates proposes it (worst of 300 audited states 0.85 of the optimum).  The rollout weighs
    # every move by one step on the controller's own exact values and takes it: worst 0.99, never lower; a second
    # round (the default) can only raise it again.
    mir = mdpdsl.check_file(MISSIONS / "glider_vents.mdp", {"CURRENT": 0.4})
    V, _pol = flat_optimum(mir)  # solved once for the three audits
    plain = derive(mir, rollout=0)
    plain.solve()
    a0 = plain.audit(300, seed=7, flat=V)
    assert a0.worst_ratio < 0.9 and a0.within_1pct < 0.99
    one = derive(mir, rollout=1)
    one.solve()
    a1 = one.audit(300, seed=7, flat=V)
    bl = derive(mir)
    assert bl.rollout == 2
    bl.solve()
    a2 = bl.audit(300, seed=7, flat=V)
    assert np.all(a2.controller >= a1.controller - 1e-9 * np.maximum(1.0, np.abs(a1.controller)))
    assert a1.worst_ratio >= 0.98 and a1.within_1pct >= 0.99 and a1.mean_ratio >= 0.999
    assert np.all(a1.controller >= a0.controller - 1e-9 * np.maximum(1.0, np.abs(a0.controller)))
    assert np.array_equal(a1.codes, a0.codes)
    i = int(np.argmin(a0.controller / a0.optimum))
    worst = int(a0.codes[i])
    assert plain.value(worst) < 0.9 * a0.optimum[i] and bl.value(worst) >= 0.98 * a0.optimum[i]
    back = derive(mir, rollout=0).load(bl.save(tmp_path / "m.npz"))
    assert back.rollout == 2  # the mission keeps the controller it was solved with, and its evaluated states
    assert [r.store.keys.size for r in back.exact.rollout.chain()] == [r.store.keys.size for r in bl.exact.rollout.chain()]
    plan = back.plan(worst)
    assert abs(plan.value - bl.value(worst)) <= 1e-9 * max(1.0, abs(bl.value(worst)))
    n = 2000
    res = simulate(bl.ir, back.controller(None), n=n, seed=5, start=np.full(n, worst, dtype=np.int64))
    assert abs(res.mean - plan.value) <= 4 * res.stderr + 1e-9


def test_a_second_round_of_rollout_keeps_a_fallback_open():
    # courier7 (an independent audit's mission): from x=0,y=2,t=4 with parcels 1 and 2 delivered the optimum drives
    # along row 2, which keeps parcel 4 open should traffic spoil the plan for parcel 3; the controller and its
    # first rollout go through row 3 (the two moves tie on the controller's values): 0.8385 of the optimum.  The
    # second round weighs the moves on the first round's values, which do take parcel 4 after a jam: the optimum.
    mir = mdpdsl.check_file(MISSIONS / "courier7.mdp")
    V, _ = flat_optimum(mir)
    state = "x=0,y=2,fuel=9,t=4,status[1]=2,status[2]=2,status[3]=1,status[4]=1"
    values = []
    for rounds in (0, 1, 2):
        bl = derive(mir, rollout=rounds)
        bl.solve()
        values.append(bl.value(state))
    opt = float(V[bl.state_code(state)])
    assert values[0] < 0.85 * opt and values[1] < 0.85 * opt
    assert values[2] >= opt * (1 - 1e-9)
    assert values[0] <= values[1] * (1 + 1e-12) <= values[2] * (1 + 1e-12)
    assert derive(mir).rollout == 2  # 1.65 M keys but 32 clock layers: rollout by default (docs/bilevel.md)
    long = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": 50})  # 2.0 M keys over 101 layers: none
    assert derive(long).rollout == 0 and derive(long, rollout=1).rollout == 1
    with pytest.raises(MdpdslError) as err:
        derive(mir, rollout=-1)
    assert err.value.diagnostics[0].code == "E703"


def test_alternatives_is_checked():
    mir = mdpdsl.check_file(MISSIONS / "sample_return.mdp", {"T": 30})
    for bad in (-1, 1.5, True):
        with pytest.raises(MdpdslError) as err:
            derive(mir, alternatives=bad)
        assert err.value.diagnostics[0].code == "E703"
    r = _cli("solve", MISSIONS / "sample_return.mdp", "--alternatives", "2")
    assert r.returncode != 0 and "E804" in r.stderr and "--alternatives only applies with --bilevel" in r.stderr
