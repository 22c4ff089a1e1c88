"""Build modes and API contracts of the compiler, checked on the examples."""

from __future__ import annotations

import os

import numpy as np
import pytest
import scipy.sparse as sp
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.lower import Lowering, iter_layers

# Small but non-trivial instances (stochastic, clocked, unreachable parts).
CASES = [
    ("rover_visit.mdp", {"N": 5, "K": 2}),
    ("rover_measure.mdp", {"N": 4, "T": 6, "EX": 4, "EY": 4, "RX": 1, "RY": 2}),
    ("rover_measure_drill.mdp", {"N": 5, "T": 8, "EX": 5, "EY": 5}),
    ("rover_measure_drill.mdp", {}),
    ("slippery_grid.mdp", {}),
    ("forest.mdp", {"S": 6}),
    ("puterman.mdp", {}),
]
CLOCKED = [c for c in CASES if c[0].startswith("rover")]


def path(name):
    return os.path.join(EXAMPLES, name)


def reachable_by_bfs(m):
    """States reachable from the initial support, by breadth-first search over the full P."""
    A = m.n_actions
    # State-to-state adjacency: (S*A, S) rows folded onto their states.
    coo = m.P.tocoo()
    keep = coo.data > 0
    adj = sp.csr_array((np.ones(int(keep.sum())), (coo.row[keep] // A, coo.col[keep])), shape=(m.n_states, m.n_states))
    seen = np.zeros(m.n_states, dtype=bool)
    seen[m.init_index] = True
    frontier = np.unique(m.init_index)
    while frontier.size:
        sub = adj[frontier]
        nxt = np.unique(sub.indices)
        nxt = nxt[~seen[nxt]]
        seen[nxt] = True
        frontier = nxt
    return np.flatnonzero(seen)


def same_sparse(a, b):
    return a.shape == b.shape and (sp.csr_array(a) != sp.csr_array(b)).nnz == 0


@pytest.mark.parametrize("name, params", CASES)
def test_reachable_build_is_full_build_restricted(name, params):
    full = mdpdsl.compile_file(path(name), params=params)
    reach = mdpdsl.compile_file(path(name), params=params, reachable=True)
    assert reach.reachable_only and not full.reachable_only
    keep = reachable_by_bfs(full)
    assert reach.n_states == keep.size
    # The reachable model's states, as indices of the full model (codes of a
    # full build are its indices); spot-check through the named valuations.
    as_full = np.asarray(reach.codec.codes)
    np.testing.assert_array_equal(as_full, keep)
    for i in range(0, reach.n_states, max(1, reach.n_states // 300)):
        assert full.state_index(reach.state(i)) == as_full[i]
    for a in range(full.n_actions):
        Pf = full.transition(a)[keep][:, keep]
        assert same_sparse(reach.transition(a), Pf), full.action_names[a]
        # Reachable states lead only to reachable states.
        assert full.transition(a)[keep].sum() == pytest.approx(Pf.sum())
    np.testing.assert_array_equal(reach.R, full.R[keep])
    np.testing.assert_array_equal(reach.mask, full.mask[keep])
    np.testing.assert_array_equal(reach.terminal, full.terminal[keep])
    np.testing.assert_array_equal(as_full[reach.init_index], full.init_index)
    np.testing.assert_array_equal(reach.init_prob, full.init_prob)
    assert reach.action_names == full.action_names and reach.discount == full.discount
    for term in full.reward_parts.names:
        np.testing.assert_array_equal(reach.reward_parts[term], full.reward_parts[term][keep], err_msg=term)
    if full.layers is not None:
        # Layer boundaries of the subset model count the reachable states per clock value.
        t_of = full.codec.values(keep, full.clock)
        counts = np.diff(reach.layers)
        lo = full.codec.component(full.clock).lo
        np.testing.assert_array_equal(counts, np.bincount(t_of - lo, minlength=counts.size))


@pytest.mark.parametrize("name, params", CASES)
def test_reward_parts_sum_to_R(name, params):
    for reachable in (False, True):
        m = mdpdsl.compile_file(path(name), params=params, reachable=reachable)
        total = np.zeros_like(m.R)
        for term in m.reward_parts.names:
            part = m.reward_parts[term]
            assert not part[~m.mask].any(), f"{term} is nonzero where no action is available"
            total += part
        np.testing.assert_allclose(total, m.R, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name, params", CLOCKED)
def test_layers_concatenate_to_the_full_build(name, params):
    full = mdpdsl.compile_file(path(name), params=params)
    model_ir = mdpdsl.check_file(path(name), params)
    layers = list(iter_layers(model_ir))
    assert len(layers) == full.layers.size - 1
    assert [(l.start, l.stop) for l in layers] == list(zip(full.layers[:-1], full.layers[1:], strict=True))
    P = sp.vstack([l.P for l in layers], format="csr")
    assert P.shape == full.P.shape
    assert (P != full.P).nnz == 0
    np.testing.assert_array_equal(np.vstack([l.R for l in layers]), full.R)
    np.testing.assert_array_equal(np.vstack([l.mask for l in layers]), full.mask)
    np.testing.assert_array_equal(np.concatenate([l.terminal for l in layers]), full.terminal)
    # Clock layers only lead forward in time.
    A = full.n_actions
    for l in layers:
        coo = l.P.tocoo()
        if coo.nnz:
            assert coo.col.min() >= l.stop
    # Reverse order and single-layer builds give the same blocks.
    back = list(iter_layers(model_ir, reverse=True))
    assert [(l.start, l.stop) for l in back] == [(l.start, l.stop) for l in reversed(layers)]
    low = Lowering(model_ir)
    for t in (0, len(layers) // 2, len(layers) - 1):
        one = low.layer(t)
        assert (one.P != layers[t].P).nnz == 0
        np.testing.assert_array_equal(one.R, layers[t].R)
    del A


def test_iter_layers_needs_a_clock():
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        list(iter_layers(mdpdsl.check_file(path("forest.mdp"))))
    assert exc.value.diagnostics[0].code == "E801"


@pytest.mark.parametrize("reachable", [False, True])
@pytest.mark.parametrize("name, params", [CASES[1], CASES[2], CASES[4]])
def test_codec_round_trip(name, params, reachable):
    m = mdpdsl.compile_file(path(name), params=params, reachable=reachable)
    seen = set()
    for i in range(m.n_states):
        st = m.state(i)
        assert m.state_index(st) == i
        assert m.codec.index(m.codec.format(i)) == i  # the "x=1,y=2,..." text form too
        seen.add(tuple(sorted(st.items())))
    assert len(seen) == m.n_states
    assert m.codec.states(range(m.n_states)) == [m.state(i) for i in range(m.n_states)]


def test_state_index_errors():
    m = mdpdsl.compile_file(path("rover_visit.mdp"), params={"N": 4, "T": 8, "K": 1})
    for bad in ({"x": 5, "y": 1, "t": 1, "visited[1]": False}, {"x": 1, "y": 1, "t": 1, "visted[1]": False}):
        with pytest.raises(mdpdsl.MdpdslError) as exc:
            m.state_index(bad)
        assert exc.value.diagnostics[0].code == "E802"
    # Components with a single initial value may be left out.
    assert m.state_index({"x": 2, "y": 3}) == m.state_index({"x": 2, "y": 3, "t": 1, "visited[1]": False})
    r = mdpdsl.compile_file(path("slippery_grid.mdp"), reachable=True)
    with pytest.raises(mdpdsl.MdpdslError):
        r.state_index({"x": 2, "y": 2, "done": False})  # the wall cell is unreachable


@pytest.mark.parametrize("reachable", [False, True])
@pytest.mark.parametrize("name, params", [CASES[2], CASES[5]])
def test_save_load_round_trip(tmp_path, name, params, reachable):
    m = mdpdsl.compile_file(path(name), params=params, reachable=reachable)
    out = m.save(tmp_path / "model.npz")
    back = mdpdsl.load(out)
    assert back.name == m.name and back.discount == m.discount
    assert back.action_names == m.action_names
    assert back.clock == m.clock and back.reachable_only == m.reachable_only
    assert back.params == m.params
    assert back.P.shape == m.P.shape
    for attr in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(back.P, attr), getattr(m.P, attr))
    for attr in ("R", "mask", "terminal", "init_index", "init_prob"):
        np.testing.assert_array_equal(getattr(back, attr), getattr(m, attr), err_msg=attr)
    if m.layers is None:
        assert back.layers is None
    else:
        np.testing.assert_array_equal(back.layers, m.layers)
    assert back.reward_parts.names == m.reward_parts.names
    assert back.reward_parts.tags == m.reward_parts.tags
    for term in m.reward_parts.names:
        np.testing.assert_array_equal(back.reward_parts[term], m.reward_parts[term], err_msg=term)
    for i in range(0, m.n_states, max(1, m.n_states // 200)):
        assert back.state(i) == m.state(i)
        assert back.state_index(m.state(i)) == i


def test_load_rejects_other_files(tmp_path):
    bogus = tmp_path / "x.npz"
    np.savez(bogus, a=np.arange(3))
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.load(bogus)
    assert exc.value.diagnostics[0].code == "E803"
    with pytest.raises(mdpdsl.MdpdslError):
        mdpdsl.load(tmp_path / "missing.npz")


def test_size_guard():
    # rover_visit at N = 20: 20*20*41*8 = 131,200 states.
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(path("rover_visit.mdp"), params={"N": 20}, max_states=131_199)
    d = exc.value.diagnostics[0]
    assert d.code == "E600" and "131,200" in d.message
    assert mdpdsl.compile_file(path("rover_visit.mdp"), params={"N": 20}, max_states=131_200).n_states == 131_200
    # The reachable build has its own guard, on the states found.
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(path("rover_visit.mdp"), reachable=True, max_states=500)
    assert exc.value.diagnostics[0].code == "E600"
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile(open(path("slippery_grid.mdp")).read(), max_states=23)
    assert exc.value.diagnostics[0].code == "E600"


def test_compile_text_with_data_files_via_base_dir(tmp_path, monkeypatch):
    text = open(path("rover_visit.mdp")).read()
    monkeypatch.chdir(tmp_path)  # data/case010.csv is not here
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile(text, params={"N": 5})
    assert {d.code for d in exc.value.diagnostics} == {"E502"}
    from_text = mdpdsl.compile(text, params={"N": 5}, base_dir=EXAMPLES)
    from_file = mdpdsl.compile_file(path("rover_visit.mdp"), params={"N": 5})
    assert (from_text.P != from_file.P).nnz == 0
    np.testing.assert_array_equal(from_text.R, from_file.R)
    # A different data directory gives a different model: the targets come from the file.
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "case010.csv").write_text("x,y,value\n1,1,7\n2,2,8\n3,3,9\n")
    other = mdpdsl.compile(text, params={"N": 5}, base_dir=tmp_path)
    s = other.state_index({"x": 1, "y": 1, "t": 1})
    assert other.R[s, 0] == 7
    assert from_file.R[from_file.state_index({"x": 1, "y": 1, "t": 1}), 0] == 0


def test_discount_one_needs_finite_runs():
    # Accepted with a clock (every run ends by t = T + 1) ...
    text = open(os.path.join(EXAMPLES, "rover_measure_drill.mdp")).read().replace("discount 0.95", "discount 1")
    assert "discount 1\n" in text
    m = mdpdsl.compile(text, params={"N": 4, "T": 5, "EX": 4, "EY": 4})
    assert m.discount == 1.0
    # ... but without a clock only if no policy can stay forever among non-terminal states:
    # Puterman's a21 keeps s2 forever.
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(path("puterman.mdp"), params={"GAMMA": 1})
    d = exc.value.diagnostics[0]
    assert d.code == "E409" and d.example_state == {"s": "s2"} and "'a21'" in d.notes[0]
    acyclic = open(path("puterman.mdp")).read().replace("action a21 when s == s2 : s' = s2", "terminal when s == s2")
    assert "terminal when s == s2" in acyclic
    # With s2 terminal, a11 (s1 -> s1 w.p. 1/2) cycles, but leaves s1 with probability 1: every run ends.
    m = mdpdsl.compile(acyclic.replace("reward r21 : -1 on a21", ""), params={"GAMMA": 1})
    assert m.discount == 1.0 and m.action_names == ["a11", "a12"]
    # A sure self-loop is an end component of its own.
    looping = acyclic.replace("reward r21 : -1 on a21", "").replace("0.5 : s' = s1 | 0.5 : s' = s2", "s' = s1")
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile(looping, params={"GAMMA": 1})
    d = exc.value.diagnostics[0]
    assert d.code == "E409" and d.example_state == {"s": "s1"} and "action 'a11' of this state" in d.notes[0]
