"""The numpy engine's high-level side (:mod:`mdpdsl.bilevel.nphigh`) against the numba kernels, bit for bit.

Each model is split twice, ``engine="numba"`` and ``engine="numpy"``, and asked the same questions; the
dense tables are indexed by key, so after the questions the whole of both tables (values, decisions, which
states are known) and of both controller memos must be the same bytes.
"""

import subprocess
import sys

import numpy as np
import pytest
from support.paths import MISSIONS, ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.lower import Lowering

EXAMPLES = ROOT / "examples"

MODELS = [
    ("rover_visit.mdp", {"N": 10}),
    ("rover_visit.mdp", {"N": 20}),
    ("rover_visit.mdp", {"N": 7, "T": 11}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {}),
    ("rover_targets.mdp", {"TARGETS": 3, "N": 12, "T": 24}),
    ("rover_targets.mdp", {"TARGETS": 5, "N": 8, "T": 14}),
    ("helicopter.mdp", {}),
    ("helicopter.mdp", {"TARGETS": 5, "T": 30}),
    ("helicopter.mdp", {"T": 14, "B": 6}),
    # missions the engine was not written against
    (MISSIONS / "drill3.mdp", {}),
    (MISSIONS / "patrol.mdp", {}),
    (MISSIONS / "relay.mdp", {}),
]


def same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def pair(example, params):
    ir = mdpdsl.check_file(EXAMPLES / example if isinstance(example, str) else example, params)
    out = []
    for engine in ("numba", "numpy"):
        bl = derive(ir, fidelity="exact", engine=engine)
        assert bl.engine == engine
        bl.solve()
        out.append(bl)
    return ir, out


def off_nominal(ir, n, seed):
    """Codes drawn uniformly from the flat product (as the audit does), without repeats."""
    total = Lowering(ir).n_codes
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(total, size=min(n, total), replace=False)).astype(np.int64)


def assert_same_tables(a, b):
    ta, tb = a.exact.table, b.exact.table
    assert same(ta[3], tb[3]) and same(ta[4], tb[4])  # V and best by key: the same states, values and decisions
    assert ta[5] == tb[5]
    ka, kb = ta[2][:ta[5]], tb[2][:tb[5]]
    assert np.array_equal(np.sort(ka), np.sort(kb))
    assert np.unique(kb).size == kb.size
    ma, mb = a.exact.memo, b.exact.memo
    assert same(ma[2], mb[2]) and same(ma[3], mb[3]) and ma[4] == mb[4]
    ra, rb = a.exact.rollout, b.exact.rollout  # sorted by key: the same states, values and decisions, every round
    assert (ra is None) == (rb is None)
    for x, y in zip(ra.chain() if ra else [], rb.chain() if rb else [], strict=True):
        assert all(same(u, v) for u, v in zip(x.items(), y.items(), strict=True))


@pytest.mark.parametrize("example,params", MODELS, ids=[f"{getattr(e, 'name', e)}-{p}" for e, p in MODELS])
def test_numpy_engine_high_level_is_the_numba_engine_bit_for_bit(example, params):
    ir, (a, b) = pair(example, params)
    assert same(a.value_at_init(), b.value_at_init())
    assert same(a.hl_value_at_init(), b.hl_value_at_init())
    codes = off_nominal(ir, 300, 1)
    assert same(a.values(codes), b.values(codes))
    keys = a.keys_of_codes(codes)
    assert same(keys, b.keys_of_codes(codes))
    assert same(a.exact.values(keys), b.exact.values(keys))
    assert same(a.exact.best(keys), b.exact.best(keys))
    for x, y in zip(a.exact.decide(keys), b.exact.decide(keys), strict=True):
        assert same(x, y)
    for k in keys[:: max(1, keys.size // 12)]:
        assert same(a.exact.q_values(int(k)), b.exact.q_values(int(k)))
        for d in np.flatnonzero(~np.isnan(a.exact.q_values(int(k)))):
            sa, sb = a.exact.step(int(k), int(d)), b.exact.step(int(k), int(d))
            assert all(same(x, y) for x, y in zip(sa, sb, strict=True))
    for x, y in zip(a.exact.edges(keys[:80]), b.exact.edges(keys[:80]), strict=True):
        assert same(x, y)
    for c in list(codes[::60]) + [int(a.roots()[0])]:
        assert a.plan(int(c)).to_json() == b.plan(int(c)).to_json()
    assert_same_tables(a, b)
    ka, kb = a.exact.memo_items(), b.exact.memo_items()
    oa, ob = np.argsort(ka[0]), np.argsort(kb[0])
    assert all(same(x[oa], y[ob]) for x, y in zip(ka, kb, strict=True))


@pytest.mark.parametrize("example,params", [("rover_visit.mdp", {"N": 10}), ("rover_measure_drill.mdp", {}),
                                            ("helicopter.mdp", {})])
def test_numpy_engine_audit_and_graph_match(example, params):
    _ir, (a, b) = pair(example, params)
    ra, rb = a.audit(50, 3), b.audit(50, 3)
    for name in ("codes", "optimum", "controller", "high_level"):
        assert same(getattr(ra, name), getattr(rb, name))
    ja, jb = ra.to_json(), rb.to_json()
    for j in (ja, jb):
        for k in [k for k in j if k.endswith("seconds")]:
            del j[k]
    assert ja == jb
    ga, gb = a.graph, b.graph  # the same graph, built in the same order (the engines discover in other orders)
    assert list(ga.nodes(data=True)) == list(gb.nodes(data=True))
    assert list(ga.edges(keys=True, data=True)) == list(gb.edges(keys=True, data=True))
    assert list(ga.pred[int(a.roots()[0])]) == list(gb.pred[int(a.roots()[0])])
    assert_same_tables(a, b)


def test_missions_load_and_plan_across_engines(tmp_path):
    ir, (a, b) = pair("rover_measure_drill.mdp", {})
    states = ["x=2,y=2,t=9,measured[b]=true", "x=1,y=3,t=4", int(a.roots()[0])]
    plans = [a.plan(s).to_json() for s in states]
    assert plans == [b.plan(s).to_json() for s in states]
    for src, name in ((a, "numba"), (b, "numpy")):
        path = src.save(tmp_path / f"{name}.npz")
        for engine in ("numba", "numpy"):
            again = derive(ir, fidelity="exact", engine=engine).load(path)
            assert again.engine == engine
            assert [again.plan(s).to_json() for s in states] == plans
            codes = off_nominal(ir, 60, 5)
            assert same(again.values(codes), a.values(codes))


def test_nphigh_imports_no_numba():
    code = "import sys, mdpdsl.bilevel.nphigh; print('numba' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["False", "False"]


def test_unique_ints_is_np_unique():
    from mdpdsl.bilevel.layout import unique_ints

    rng = np.random.default_rng(3)
    for n, hi, dtype in [(0, 5, np.int64), (1, 5, np.int64), (50, 7, np.int64), (1000, 10 ** 9, np.int64),
                         (300, 40, np.int32), (64, 3, np.int8)]:
        x = rng.integers(-hi, hi, size=n).astype(dtype)
        got, want = unique_ints(x), np.unique(x)
        assert got.dtype == want.dtype and np.array_equal(got, want)
    assert np.array_equal(unique_ints(np.array([[3, 1], [3, 2]])), [1, 2, 3])


def test_the_numpy_engine_solve_imports_no_numpy_ma():
    """numpy 2's np.unique imports numpy.ma on its first plain call (tens of ms of a fresh process): the numpy
    engine's solve does without it."""
    code = ("import sys, mdpdsl; from mdpdsl.bilevel import derive; "
            "bl = derive(mdpdsl.check_file('examples/helicopter.mdp'), engine='numpy'); "
            "had = 'numpy.ma' in sys.modules; bl.solve(); print(had, 'numpy.ma' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("alternatives,ties,lookahead,rollout", [
    (0, False, False, 0), (1, False, False, 0), (2, False, True, 0), (3, False, False, 1),
    (1, True, False, 0), (2, True, True, 2), (0, False, True, 0), (0, True, True, 0),
    (0, False, False, 2)])
def test_the_engines_agree_with_any_number_of_alternatives(alternatives, ties, lookahead, rollout):
    ir = mdpdsl.check_file(MISSIONS / "sample_return.mdp", {"T": 24, "E": 14})
    got = []
    for engine in ("numba", "numpy"):
        bl = derive(ir, engine=engine, alternatives=alternatives, weigh_ties=ties, lookahead=lookahead,
                    rollout=rollout)
        bl.solve()
        got.append(bl)
    a, b = got
    codes = off_nominal(ir, 300, 2)
    assert same(a.values(codes), b.values(codes))
    assert same(a.value_at_init(), b.value_at_init())
    assert_same_tables(a, b)
