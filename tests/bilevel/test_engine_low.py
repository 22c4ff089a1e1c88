"""The numpy engine's low-level side (:mod:`mdpdsl.bilevel.nplow`) against the numba kernels, bit for bit:
the flat step, the low levels' solves and the option models, on their own and through the whole pipeline."""

import subprocess
import sys

import numpy as np
import pytest
import test_bilevel
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive, kernels, nplow
from mdpdsl.bilevel.exact import flat_step
from mdpdsl.errors import MdpdslError

EXAMPLES = ROOT / "examples"
MISSIONS = ROOT / "tests" / "missions"

#: Every example with a bi-level split (small sizes) and the test missions (models nobody tuned the port on).
CASES = [
    (EXAMPLES / "rover_visit.mdp", {}),
    (EXAMPLES / "rover_visit.mdp", {"N": 20}),
    (EXAMPLES / "rover_measure.mdp", {}),
    (EXAMPLES / "rover_measure_drill.mdp", {}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 3, "N": 12}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 5, "T": 8}),
    (EXAMPLES / "helicopter.mdp", {}),
    (EXAMPLES / "helicopter.mdp", {"TARGETS": 5, "T": 30}),
    (MISSIONS / "drill3.mdp", {}),
    (MISSIONS / "patrol.mdp", {}),
    (MISSIONS / "relay.mdp", {}),
]
IDS = [f"{p.stem}-{'-'.join(f'{k}{v}' for k, v in q.items()) or 'defaults'}" for p, q in CASES]


def assert_same(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    assert a.tobytes() == b.tobytes(), what


def solved(ir, engine):
    bl = derive(ir, engine=engine)
    bl.solve()
    assert bl.engine == engine
    return bl


def assert_same_split(a, b):
    for f in a.exact.flat._fields:
        assert_same(getattr(a.exact.flat, f), getattr(b.exact.flat, f), f"flat.{f}")
    for f in a.exact.opts._fields:
        assert_same(getattr(a.exact.opts, f), getattr(b.exact.opts, f), f"opts.{f}")
    assert [low.label for low in a.lows] == [low.label for low in b.lows]
    for x, y in zip(a.lows, b.lows, strict=True):
        for f in ("values", "actions", "reach", "stop"):
            u, v = getattr(x, f), getattr(y, f)
            assert (u is None) == (v is None), f"{x.label}.{f}"
            if u is not None:
                assert_same(u, v, f"{x.label}.{f}")


@pytest.mark.parametrize("path,params", CASES, ids=IDS)
def test_the_numpy_engine_gives_the_numba_engines_low_levels_and_options(path, params):
    ir = mdpdsl.check_file(path, params)
    assert_same_split(solved(ir, "numba"), solved(ir, "numpy"))


def test_the_independent_targets_and_every_exit_value():
    ir = mdpdsl.check(test_bilevel.INDEPENDENT)
    for exits in (("continue",), ("continue", "next", "pairs")):
        a, b = derive(ir, engine="numba", exits=exits), derive(ir, engine="numpy", exits=exits)
        a.solve()
        b.solve()
        assert_same_split(a, b)


# ---------------------------------------------------------------- E701: the same diagnostic from both engines

E701_BASE = test_bilevel.INDEPENDENT.replace("state t : 1..T + 1 telemetry clock init 1", (
    "state t : 1..T + 1 telemetry clock init 1\nstate pos : 0..2 telemetry init 0")).replace(
    "action wait : t' = t + 1", "action wait : t' = t + 1, pos' = (pos + 1) % 3")
#: collect[a] sets done[b] at pos 1: a target's own action changing another target's tracking (fill_step)
CHANGES = E701_BASE.replace(
    "action collect[k in targets] when not done[k] : done[k]' = true, t' = t + 1",
    "action collect[k in targets] when not done[k] : t' = t + 1, "
    "(for j in targets: done[j]' = if j == k then true else (done[j] or (k == a and j == b and pos == 1)))")
#: collect[a] pays b's reward at pos 2 (add_term)
PAYS = E701_BASE.replace(
    "reward tgts gain[k in targets] : value[k] on collect[k]",
    "reward tgts gain[k in targets] : (if k == b and pos == 2 then 1 else 0) "
    "+ value[k] * (if action == collect[k] then 1 else 0) on collect")


@pytest.mark.parametrize("text,what", [(CHANGES, "changes the tracking of target 'b'"),
                                       (PAYS, "pays a reward of target 'b'")], ids=["changes", "pays"])
def test_a_target_action_touching_another_target_is_E701_with_either_engine(text, what):
    got = []
    for engine in ("numba", "numpy"):
        with pytest.raises(MdpdslError) as e:
            derive(mdpdsl.check(text), engine=engine).solve()
        d = e.value.diagnostics[0]
        assert d.code == "E701" and "action 'collect[a]' belongs to target 'a'" in d.message and what in d.message
        got.append((d.message, d.example_state, d.span))
    assert got[0] == got[1]


def test_the_bilevel_error_tests_pass_with_the_numpy_engine(monkeypatch):
    monkeypatch.setenv("MDPDSL_BILEVEL_ENGINE", "numpy")
    assert derive(mdpdsl.check(test_bilevel.INDEPENDENT)).engine == "numpy"
    test_bilevel.test_clear_errors()


# ---------------------------------------------------------------- each function against its kernel

UNIT = [(EXAMPLES / "rover_measure_drill.mdp", {}), (EXAMPLES / "helicopter.mdp", {"T": 14, "B": 6}),
        (MISSIONS / "patrol.mdp", {}), (MISSIONS / "relay.mdp", {})]
_FLAT: dict = {}


def flat_of(path, params):
    key = (str(path), tuple(sorted(params.items())))
    if key not in _FLAT:
        bl = derive(mdpdsl.check_file(path, params), engine="numba")
        _FLAT.clear()
        _FLAT[key] = (bl, flat_step(bl)[0])
    return _FLAT[key]


def targets_of(bl):
    return [(k, int(bl.ysize[k])) for k in range(bl.n_targets)] + [(-1, 1)]


def random_allowed(rng, F):
    allowed = rng.random(int(F.n_actions)) < 0.7
    allowed[rng.integers(int(F.n_actions))] = True
    return allowed


@pytest.mark.parametrize("layout", ["auto", "dense", "sparse", "small-blocks"])
@pytest.mark.parametrize("path,params", UNIT, ids=[p.stem for p, _ in UNIT])
def test_low_solve_and_low_reach_match_their_kernels(path, params, layout, monkeypatch):
    # both layouts of the (state, action) pairs on every model, whatever its share of available pairs, and
    # blocks of a few clock layers (or one, where a layer alone is larger)
    monkeypatch.setattr(nplow, "_DENSE_SHARE", {"dense": 0.0, "sparse": 2.0}.get(layout, nplow._DENSE_SHARE))
    if layout == "small-blocks":
        monkeypatch.setattr(nplow, "_BLOCK_ELEMS", 3000)
    bl, F = flat_of(path, params)
    rng = np.random.default_rng(5)
    nZ = int(F.nZ)
    for t, Y in targets_of(bl):
        for trial in range(3):
            allowed = np.ones(int(F.n_actions), dtype=bool) if trial == 0 else random_allowed(rng, F)
            reach = rng.random(nZ * Y) < 0.5
            if t >= 0:
                got = [(np.zeros(nZ * Y, dtype=bool), np.ones(nZ * Y, dtype=bool)) for _ in range(2)]
                kernels.low_reach(F, t, Y, allowed, *got[0])
                nplow.low_reach(F, t, Y, allowed, *got[1])
                for x, y in zip(*got, strict=True):
                    assert_same(x, y, "low_reach")
                reach = got[0][1] if trial == 0 else reach
            exit_h = rng.normal(size=nZ) * 10
            for use_exit in (False, True):
                out = [(np.zeros(nZ * Y), np.full(nZ * Y, -1, dtype=np.int16)) for _ in range(2)]
                kernels.low_solve(F, t, Y, allowed, exit_h, use_exit, reach, 0.95, *out[0])
                nplow.low_solve(F, t, Y, allowed, exit_h, use_exit, reach, 0.95, *out[1])
                for x, y in zip(*out, strict=True):
                    assert_same(x, y, "low_solve")
            if t >= 0:
                H = np.ascontiguousarray(rng.normal(size=(nZ, 3)) * 10)
                H[:, 2] = np.where(rng.random(nZ) < 0.5, H[:, 0], H[:, 2])  # ties between exit values
                out = [(np.zeros((nZ * Y, 3)), np.full((nZ * Y, 3), -1, dtype=np.int16)) for _ in range(2)]
                kernels.low_solve_exits(F, t, Y, allowed, H, reach, 0.95, *out[0])
                nplow.low_solve_exits(F, t, Y, allowed, H, reach, 0.95, *out[1])
                for x, y in zip(*out, strict=True):
                    assert_same(x, y, "low_solve_exits")


@pytest.mark.parametrize("blocks", ["one", "several"])
@pytest.mark.parametrize("path,params", UNIT, ids=[p.stem for p, _ in UNIT])
def test_low_levels_solve_every_level_at_once_as_the_kernels_do_one_by_one(path, params, blocks, monkeypatch):
    # every level (random actions) in one sweep, then their exit values (a different number per level, shared
    # pairs or set up again, in one block or several), against the kernels level by level
    if blocks == "several":
        monkeypatch.setattr(nplow, "_BLOCK_ELEMS", 3000)
    bl, F = flat_of(path, params)
    rng = np.random.default_rng(7)
    nZ = int(F.nZ)
    levels = targets_of(bl)
    for trial in range(2):
        allowed = [np.ones(int(F.n_actions), dtype=bool) if trial == 0 else random_allowed(rng, F) for _ in levels]
        spec = [(t, Y, al) for (t, Y), al in zip(levels, allowed, strict=True)]
        V = [np.zeros(nZ * Y) for _t, Y in levels]
        pol = [np.full(nZ * Y, -1, dtype=np.int16) for _t, Y in levels]
        own = [np.zeros(nZ * Y, dtype=bool) if t >= 0 else None for t, Y in levels]
        reach = [np.ones(nZ * Y, dtype=bool) if t >= 0 else None for t, Y in levels]
        pairs = nplow.low_levels(F, spec, 0.95, V, pol, own, reach)
        assert pairs is None or blocks == "one"  # shared only when set up in one block
        for k, (t, Y) in enumerate(levels):
            want_v, want_p = np.zeros(nZ * Y), np.full(nZ * Y, -1, dtype=np.int16)
            if t >= 0:
                want_own, want_reach = np.zeros(nZ * Y, dtype=bool), np.ones(nZ * Y, dtype=bool)
                kernels.low_reach(F, t, Y, allowed[k], want_own, want_reach)
                assert_same(own[k], want_own, "low_levels own events")
                assert_same(reach[k], want_reach, "low_levels reach")
            kernels.low_solve(F, t, Y, allowed[k], np.zeros(nZ), False, np.ones(nZ * Y, dtype=bool), 0.95,
                              want_v, want_p)
            assert_same(V[k], want_v, "low_levels values")
            assert_same(pol[k], want_p, "low_levels policy")
        at = [k for k, (t, _Y) in enumerate(levels) if t >= 0][::-1]  # the targets, in another order
        H = [np.ascontiguousarray(rng.normal(size=(nZ, 1 + k % 3)) * 10) for k in range(len(at))]
        ends = [reach[i] if trial == 0 else rng.random(nZ * levels[i][1]) < 0.5 for i in at]
        for shared in (None, (pairs, at)) if pairs is not None else (None,):
            got = [np.full((nZ * levels[i][1], h.shape[1]), -1, dtype=np.int16) for i, h in zip(at, H, strict=True)]
            nplow.low_levels_exits(F, [spec[i] for i in at], H, ends, 0.95, got, shared)
            for i, h, e, g in zip(at, H, ends, got, strict=True):
                t, Y = levels[i]
                want = (np.zeros((nZ * Y, h.shape[1])), np.full((nZ * Y, h.shape[1]), -1, dtype=np.int16))
                kernels.low_solve_exits(F, t, Y, allowed[i], h, e, 0.95, *want)
                assert_same(g, want[1], "low_levels_exits")


def random_policy(rng, F, Y):
    """A flat action available at each low-level state (-1 where none is)."""
    av = F.avail[:, :, :Y].transpose(0, 2, 1).reshape(-1, int(F.n_actions))
    score = np.where(av, rng.random(av.shape), -1.0)
    pol = np.argmax(score, axis=1)
    return np.where(av.any(axis=1), pol, -1).astype(np.int16)


@pytest.mark.parametrize("path,params", UNIT, ids=[p.stem for p, _ in UNIT])
def test_option_stops_and_option_model_match_their_kernels(path, params, monkeypatch):
    monkeypatch.setattr(nplow, "_STATES_CHUNK", 1000)  # several chunks
    bl, F = flat_of(path, params)
    rng = np.random.default_rng(11)
    nZ = int(F.nZ)
    ev_count = F.ev.sum(axis=0).astype(np.int32)
    for t, Y in targets_of(bl):
        S = nZ * Y
        for trial in range(3):
            pol = random_policy(rng, F, Y)
            reach = rng.random(S) < 0.9
            stops = [np.zeros(S, dtype=bool) for _ in range(2)]
            kernels.option_stops(F, t, Y, pol, reach, ev_count, stops[0])
            nplow.option_stops(F, t, Y, pol, reach, ev_count, stops[1])
            assert_same(stops[0], stops[1], "option_stops")
            # the options' own stops, then sparser random ones (long runs, many merging paths)
            stop = stops[0] if trial == 0 else (rng.random(S) < 0.3 / trial) | (pol < 0) | F.term_z[np.arange(S) // Y]
            got = []
            for mod in (kernels, nplow):
                rows = int(np.count_nonzero(~stop))  # one row per state that runs
                reward, row_end = np.full(rows, np.nan), np.zeros(rows, dtype=np.int64)
                eidx, ew = mod.option_model(F, t, Y, pol, stop, 0.95, reward, row_end)
                got.append((reward, row_end, eidx, ew))
            for x, y in zip(*got, strict=True):
                assert_same(x, y, "option_model")


@pytest.mark.parametrize("chunk", [None, 1000])
@pytest.mark.parametrize("path,params", UNIT, ids=[p.stem for p, _ in UNIT])
def test_option_stops_of_several_options_match_the_kernel_option_by_option(path, params, chunk):
    """nplow.option_stops_of (several options at once, in chunks that cut across options; their reach as one
    array or a list) against kernels.option_stops per option."""
    bl, F = flat_of(path, params)
    rng = np.random.default_rng(13)
    nZ = int(F.nZ)
    ev_count = F.ev.sum(axis=0).astype(np.int32)
    ts, Ys, pols, reaches = [], [], [], []
    for t, Y in targets_of(bl) * 2:  # each target twice: options of the same level side by side
        ts.append(t), Ys.append(Y), pols.append(random_policy(rng, F, Y))
        reaches.append(rng.random(nZ * Y) < 0.9)
    loff = np.cumsum([0] + [p.size for p in pols])
    got = np.zeros(int(loff[-1]), dtype=bool)
    reach = reaches if chunk else np.concatenate(reaches)  # each option's own, or one array
    nplow.option_stops_of(F, ts, Ys, loff, np.concatenate(pols), reach, ev_count, got, chunk)
    for q, (t, Y) in enumerate(zip(ts, Ys, strict=True)):
        want = np.zeros(nZ * Y, dtype=bool)
        kernels.option_stops(F, t, Y, pols[q], reaches[q], ev_count, want)
        assert_same(got[loff[q]:loff[q + 1]], want, f"option_stops_of, option {q}")


@pytest.mark.parametrize("path,params", UNIT, ids=[p.stem for p, _ in UNIT])
def test_option_models_in_one_sweep_match_the_kernel_option_by_option(path, params):
    """nplow.option_models (every option in one sweep over the layers) against kernels.option_model per option:
    the options' rewards, row ends (counted over all options) and ends."""
    bl, F = flat_of(path, params)
    rng = np.random.default_rng(5)
    nZ = int(F.nZ)
    ts, Ys, pols, stops = [], [], [], []
    for t, Y in targets_of(bl) * 2:  # each target twice: options of the same level side by side
        S = nZ * Y
        pol = random_policy(rng, F, Y)
        ts.append(t), Ys.append(Y), pols.append(pol)
        stops.append((rng.random(S) < 0.2) | (pol < 0) | F.term_z[np.arange(S) // Y])
    loff = np.cumsum([0] + [p.size for p in pols])
    pol, stop = np.concatenate(pols), np.concatenate(stops)
    rows = [int(np.count_nonzero(~st)) for st in stops]
    reward, row_end = np.full(sum(rows), np.nan), np.zeros(sum(rows), dtype=np.int64)
    got = nplow.option_models(F, ts, Ys, loff, pol, stop, 0.95, reward, row_end)
    at = 0
    for q, (t, Y) in enumerate(zip(ts, Ys, strict=True)):
        r, e = np.full(rows[q], np.nan), np.zeros(rows[q], dtype=np.int64)
        eidx, ew = kernels.option_model(F, t, Y, pols[q], stops[q], 0.95, r, e)
        assert_same(reward[at:at + rows[q]], r, "rewards")
        base = row_end[at - 1] if at else 0
        assert_same(row_end[at:at + rows[q]] - base, e, "row ends")
        assert_same(got[q][0], eidx, "ends")
        assert_same(got[q][1], ew, "weights")
        at += rows[q]


@pytest.mark.parametrize("path,params", UNIT[:2], ids=[p.stem for p, _ in UNIT[:2]])
def test_step_events_matches_its_kernel(path, params):
    _bl, F = flat_of(path, params)
    K = max(int(F.K), 1)
    got = []
    for mod in (kernels, nplow):
        ev = np.zeros((K, int(F.nZ), int(F.n_actions)), dtype=bool)
        touch = np.zeros((int(F.nZ), int(F.n_actions)), dtype=bool)
        mod.step_events(F.pp, F.avail, F.pg, F.ysize, F.owner, F.rrow, F.rrv, ev, touch)
        got.append((ev, touch))
    for x, y in zip(*got, strict=True):
        assert_same(x, y, "step_events")


def synthetic_chunk(rng, n, V, A, O, K):
    """Successor codes over a made-up codec: telemetry digits (sizes 3, 4) then each target's two digits."""
    sizes = [3, 4] + [2, 3] * K
    strides = np.cumprod([1] + sizes[:-1])
    digits = np.stack([rng.integers(0, s, size=(n * V, A, O)) for s in sizes])
    cols = np.einsum("d,d...->...", strides, digits).astype(np.int64)
    prob = np.where(rng.random(cols.shape) < 0.3, 0.0, rng.random(cols.shape))
    prob[rng.random(cols.shape) < 0.05] = np.nan
    prob[rng.random(cols.shape) < 0.05] = -0.5
    tel_fs, tel_sz, tel_zs = strides[:2].astype(np.int64), np.array([3, 4]), np.array([4, 1])
    trk_ptr = np.arange(0, 2 * K + 1, 2, dtype=np.int64)
    trk_fs = strides[2:].astype(np.int64)
    trk_sz = np.array([2, 3] * K, dtype=np.int64)
    trk_mul = np.array([1, 2] * K, dtype=np.int64)
    return cols, prob, (tel_fs, tel_sz, tel_zs, trk_ptr, trk_fs, trk_sz, trk_mul)


@pytest.mark.parametrize("pieces", ["one", "many", "cleared"])
@pytest.mark.parametrize("seed", range(6))
def test_fill_step_and_add_term_match_their_kernels(seed, pieces, monkeypatch):
    # the live slots decoded in one piece or many (the first error found across pieces), or onto arrays of zeros
    # the numpy side need not clear
    if pieces == "many":
        monkeypatch.setattr(nplow, "_FILL_PIECE", 7)
    rng = np.random.default_rng(seed)
    n, V, A, O, K = 7, 6, 5, 3, 3
    cols, prob, codec = synthetic_chunk(rng, n, V, A, O, K)
    owner = np.array([-1, 0, 1, 2, -1], dtype=np.int64)
    ysize = np.array([6, 4, 2], dtype=np.int64)
    if seed % 2:  # own actions that leave the others alone, but for a few codes
        keep = (owner[None, :, None] >= 0) & (rng.random(cols.shape) < 0.995)
        strides = np.cumprod([1, 3, 4] + [2, 3] * K)[:2 + 2 * K]
        tel = cols % strides[2]
        y = np.arange(n * V)[:, None, None] % V
        same = tel + sum(((y // [1, 2][q]) % [2, 3][q]) * strides[2 + 2 * j + q] for j in range(K) for q in range(2))
        cols = np.where(keep, same, cols)
    z0, nZ = 2, 12
    got = []
    for mod in (kernels, nplow):
        fill = 0 if pieces == "cleared" else 99
        pz = np.full((nZ, A, O, V), fill, dtype=np.int32)
        pg = np.full((nZ, A, O, K, V), 99, dtype=np.int8)
        pp = np.full((nZ, A, O, V), float(fill))
        more = {"cleared": True} if pieces == "cleared" and mod is nplow else {}
        bad = mod.fill_step(cols, prob, V, z0, *codec, owner, ysize, pz, pg, pp, **more)
        got.append((tuple(int(b) for b in bad), pz, pg, pp))
    assert got[0][0] == got[1][0]
    for x, y in zip(got[0][1:], got[1][1:], strict=True):
        assert_same(x, y, "fill_step")
    avail = rng.random((n * V, A)) < 0.6
    r0s, rrs = [np.zeros((nZ, A)) for _ in range(2)], [np.zeros((n, A, K, V)) for _ in range(2)]
    for a in range(A):
        for j, is_obst in [(-1, True), (0, False), (1, False), (2, False), (-1, True)]:
            val = np.where(rng.random(n * V) < 0.4, 0.0, rng.normal(size=n * V))
            val[rng.random(n * V) < 0.05] = np.nan
            if seed % 2 and not is_obst and owner[a] >= 0 and owner[a] != j:
                val[:] = np.where(rng.random(n * V) < 0.98, 0.0, 1.0)
            bads = [mod.add_term(val, avail, V, a, j, is_obst, owner, ysize, r0, z0, rr)
                    for mod, r0, rr in zip((kernels, nplow), r0s, rrs, strict=True)]
            assert int(bads[0]) == int(bads[1])
    assert_same(r0s[0], r0s[1], "add_term r0")
    assert_same(rrs[0], rrs[1], "add_term rr")


def test_the_module_imports_no_numba():
    code = "import sys, mdpdsl.bilevel.nplow; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
