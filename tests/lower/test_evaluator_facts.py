"""What the block evaluator works out once per model: which nodes can fault, which table indexes need checking.

The checks it spares are the ones that cannot fail (a table index whose
static range lies inside the table's domain); the others find the same
faults as before (tests/golden/table_index_out_of_range.txt and friends pin
the diagnostics).
"""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from support import kernel_models
from support.paths import GOLDEN, ROOT

import mdpdsl
from mdpdsl import evaluate, ir
from mdpdsl.errors import MdpdslError
from mdpdsl.lower import Lowering, evaluation
from mdpdsl.numeric import Bounds

MODEL = """mdp facts
discount 0.9
set colours = {red, green, blue}
const cost[0..3] = [5, 6, 7, 8]
const hue[colours] = {red: 1, green: 2, blue: 3}
state x : 0..3
state y : 0..5
state c : colours
action a when cost[x] > 5 and hue[c] > 1 : x' = min(x + 1, 3)
action b : y' = max(y - 1, 0)
reward r : cost[x] + hue[c]
"""


def _lookups(node):
    return [n for n in ir.walk(node) if isinstance(n, ir.Lookup)]


@pytest.fixture(scope="module")
def low():
    return Lowering(mdpdsl.check(MODEL, path="facts.mdp"))


def test_indexes_inside_the_domain_are_not_checked(low):
    block = low.grid_block(0, low.shape[0])
    guard = low.ir.actions[0].guard
    looks = _lookups(guard)
    assert {n.table for n in looks} == {"cost", "hue"}
    for n in looks:
        assert not block.ev.can_fault(n)
    assert not block.ev.can_fault(guard)
    assert block.ev.find_fault(guard) is None


def test_indexes_that_can_leave_the_domain_are_checked(low):
    block = low.grid_block(0, low.shape[0])
    y = ir.Comp(low.ir.component("y").cid, ir.INT)
    x = ir.Comp(low.ir.component("x").cid, ir.INT)
    beyond = ir.Lookup("cost", (y,), ir.INT)  # y reaches 5, cost has 0..3
    below = ir.Lookup("cost", (ir.Bin("-", x, ir.Lit(1, ir.INT), ir.INT),), ir.INT)
    inside = ir.Lookup("cost", (ir.Bin("-", x, ir.Lit(0, ir.INT), ir.INT),), ir.INT)
    assert block.ev.can_fault(beyond) and block.ev.can_fault(below) and not block.ev.can_fault(inside)
    fault = block.ev.find_fault(beyond)
    assert fault.code == "E406"
    ys = np.broadcast_to(block.comp_value(y.cid), block.shape)
    np.testing.assert_array_equal(np.broadcast_to(fault.mask, block.shape), ys > 3)
    # Clipped where out of range, as before.
    np.testing.assert_array_equal(np.broadcast_to(block.ev.value(beyond), block.shape), np.array([5, 6, 7, 8])[np.minimum(ys, 3)])
    assert block.ev.find_fault(beyond, ys <= 3) is None


def test_an_out_of_range_index_is_still_an_error():
    bad = MODEL.replace("reward r : cost[x] + hue[c]", "reward r : cost[y]")
    with pytest.raises(MdpdslError) as got:
        mdpdsl.compile(bad, path="facts.mdp")
    assert got.value.diagnostics[0].code == "E406"
    assert got.value.diagnostics[0].example_state["y"] == 4


def test_the_blocks_of_a_lowering_share_what_they_know(low):
    one, two = low.grid_block(0, 1), low.batch_block(np.array([0, 5, 7]))
    assert one.ev._facts is two.ev._facts
    assert one.ev.with_action(0)._facts is one.ev._facts
    other = Lowering(mdpdsl.check(MODEL, path="facts.mdp"))
    assert other.grid_block(0, 1).ev._facts is not one.ev._facts


def test_what_they_know_goes_with_the_lowering():
    gc.collect()
    before = len(evaluate._SHARED_FACTS)
    lowering = Lowering(mdpdsl.check(MODEL, path="facts.mdp"))
    lowering.evaluate(lowering.grid_block(0, lowering.shape[0]))
    assert len(evaluate._SHARED_FACTS) == before + 1
    gone = weakref.ref(lowering.bounds)
    del lowering
    gc.collect()
    assert gone() is None and len(evaluate._SHARED_FACTS) == before


def test_assume_fault_free_stays_with_its_evaluator(low):
    y = ir.Comp(low.ir.component("y").cid, ir.INT)
    node = ir.Bin("+", ir.Lookup("cost", (y,), ir.INT), ir.Lit(2, ir.INT), ir.INT)
    a, b = low.grid_block(0, 1), low.grid_block(1, 2)
    a.ev.assume_fault_free(node)
    assert not a.ev.can_fault(node)
    assert b.ev.can_fault(node)
    assert low.grid_block(0, 1).ev.can_fault(node)


# ---------------------------------------------------------------- the checks spared change nothing

def _block_outcome(low: Lowering, spare: bool):
    """Every grid block of ``low`` (and a batch of some of its states) evaluated, or the first model error's text.

    ``spare=False``: with every check (no table index or update taken for one that stays in its domain) and the
    outcomes written in place.
    """
    with pytest.MonkeyPatch.context() as mp:
        if not spare:
            mp.setattr(evaluation, "STAGED_ENTRIES", -1)
            mp.setattr(evaluate, "_index_within", lambda *_args: False)
            mp.setattr(Lowering, "update_within_domain", lambda *_args: False)
        return _blocks(low)


def _blocks(low: Lowering):
    out = []
    try:
        for lo, hi in low.block_ranges():
            res = low.evaluate(low.grid_block(lo, hi))
            out.append((res.terminal, res.mask, res.cols, res.probs, res.entries, res.R,
                        {k: [None if a is None else np.asarray(a) for a in v] for k, v in res.parts.items()}))
            codes = np.arange(low.grid_block(lo, hi).n)[::3] + lo * low.layer_size
            res = low.evaluate(low.batch_block(codes))
            out.append((res.terminal, res.mask, res.cols, res.probs, res.entries, res.R, {}))
    except MdpdslError as exc:
        return str(exc)
    return out


def _bitwise(u, v) -> bool:
    if u is None or v is None:
        return u is None and v is None
    return (u.dtype == v.dtype and u.shape == v.shape and u.flags.c_contiguous == v.flags.c_contiguous
            and np.ascontiguousarray(u).tobytes() == np.ascontiguousarray(v).tobytes())


def _assert_same(a, b):
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x[:6], y[:6], strict=True):
            assert _bitwise(u, v)
        assert x[6].keys() == y[6].keys()
        for k in x[6]:
            for u, v in zip(x[6][k], y[6][k], strict=True):
                assert _bitwise(u, v), k


def assert_spared_checks_change_nothing(mir):
    """The lowering's evaluation against one with every check, that knows no component ranges (so checks every
    result for overflow) and writes its outcomes in place: the same arrays, or the same first error."""
    fast = _block_outcome(Lowering(mir), True)
    blind = Lowering(mir)
    blind.bounds = Bounds(mir.tables)
    _assert_same(fast, _block_outcome(blind, False))
    return fast


FEW = settings(max_examples=40, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@FEW
@given(kernel_models.models())
def test_generated_models_evaluate_as_with_every_check(text):
    try:
        mir = mdpdsl.check(text)
    except MdpdslError:
        return
    assert_spared_checks_change_nothing(mir)


@pytest.mark.parametrize("name", sorted(p.name for p in GOLDEN.glob("*.mdp")))
def test_golden_models_evaluate_as_with_every_check(name):
    try:
        mir = mdpdsl.check_file(GOLDEN / name)
        size = Lowering(mir).n_codes
    except MdpdslError:
        pytest.skip("rejected before lowering")
    if size > 1 << 20:
        pytest.skip("too large to evaluate here")
    assert_spared_checks_change_nothing(mir)


@pytest.mark.parametrize("name,params", [("helicopter.mdp", {"TARGETS": 2, "T": 8}), ("rover_targets.mdp", {"N": 12, "T": 12, "TARGETS": 3}),
                                         ("rover_measure_drill.mdp", {}), ("jack_car_rental.mdp", {"MAXC": 6, "MAXM": 2}),
                                         ("site_survey.mdp", {}), ("gambler.mdp", {"GOAL": 30})])
def test_examples_evaluate_as_with_every_check(name, params):
    mir = mdpdsl.check_file(ROOT / "examples" / name, params)
    assert not isinstance(assert_spared_checks_change_nothing(mir), str)


def test_components_read_is_kept_on_the_node_but_not_shipped(low):
    import pickle

    guard = low.ir.actions[0].guard
    reads = ir.components_read(guard)
    assert reads == {low.ir.component("x").cid, low.ir.component("c").cid}
    assert ir.components_read(guard) is reads  # computed once
    copy = pickle.loads(pickle.dumps(guard))
    assert copy == guard and hash(copy) == hash(guard) and "_reads" not in vars(copy)
    assert ir.components_read(copy) == reads
