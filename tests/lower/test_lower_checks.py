"""mdpdsl.lower.checks: each model check on a tiny block, clean and flagged."""

from __future__ import annotations

import numpy as np
import pytest

import mdpdsl
from mdpdsl import MdpdslError, ir
from mdpdsl.lower import PROB_TOLERANCE, Lowering, checks, compile_ir

# code = 3*t + x: the clock t is the outer digit.
TINY = """mdp tiny
discount 0.9
state t : 0..2 clock
state x : 0..2
terminal when t == 2
action go : 0.5 : t' = t + 1 | 0.5 : t' = t + 1, x' = min(x + 1, 2)
action wait when x == 0 : t' = t + 1
"""


@pytest.fixture(scope="module")
def block():
    low = Lowering(mdpdsl.check(TINY, path="tiny.mdp"))
    return low.grid_block(0, 3)  # all 9 states: shape (3, 3) over (t, x)


def comp(block, name):
    return block.lowering.ir.component(name)


def raised(fn, *args) -> MdpdslError:
    with pytest.raises(MdpdslError) as exc:
        fn(*args)
    return exc.value.diagnostics[0]


def test_model_error_carries_the_source():
    mir = mdpdsl.check(TINY, path="tiny.mdp")
    err = checks.model_error(mir, "E400", "bad", None, {"x": 1}, hint="h", notes=["n"])
    d = err.diagnostics[0]
    assert (d.code, d.message, d.path, d.example_state, d.hint, d.notes) == ("E400", "bad", "tiny.mdp", {"x": 1}, "h", ("n",))
    assert err.sources == {"tiny.mdp": TINY}


def test_update_domain(block):
    x = comp(block, "x")
    value = block.comp_value(x.cid) + 1  # x' = x + 1, compact (1, 3)
    everywhere = np.asarray(True)
    checks.check_update_domain(block, x, "action 'go'", value, x.digits_of(value), block.comp_value(x.cid) < 2, None)
    d = raised(checks.check_update_domain, block, x, "action 'go'", value, x.digits_of(value), everywhere, None)
    assert d.code == "E400" and d.message == "action 'go' sets 'x' to 3, outside its domain 0..2"
    assert d.example_state == {"t": 0, "x": 2} and d.hint == "clip the update, e.g. x' = min(max(..., 0), 2)"


def test_update_domain_prints_enum_labels():
    mir = mdpdsl.check("mdp m\ndiscount 0.9\nstate m : {a, b}\naction go : skip\n")
    low = Lowering(mir)
    blk = low.grid_block(0, 2)
    m = mir.components[0]
    value = np.array([1, 2])  # ordinal 2 is outside {a, b}
    d = raised(checks.check_update_domain, blk, m, "action 'go'", value, m.digits_of(value), np.asarray(True), None)
    assert d.message == "action 'go' sets 'm' to 2, outside its domain {a, b}" and d.hint is None
    assert d.example_state == {"m": "b"}


def test_probability_range(block):
    go = block.lowering.ir.actions[0]
    outcome = go.outcomes[0]
    # The model's outcomes are constants (checked by the resolver): skipped even if "bad".
    checks.check_probability_range(block, outcome, "action 'go', outcome 1", np.asarray(1.5), np.asarray(True))
    state_dependent = ir.OutcomeIR(prob=ir.Comp(0, ir.INT), updates={}, span=None)
    prob = np.array([[0.0], [0.5], [1.5]])  # by t
    checks.check_probability_range(block, state_dependent, "w", prob, np.array([[True], [True], [False]]))
    d = raised(checks.check_probability_range, block, state_dependent, "w", prob, np.asarray(True))
    assert d.code == "E402" and d.message == "the probability of w is 1.5, outside [0, 1]"
    assert d.example_state == {"t": 2, "x": 0}
    nan = raised(checks.check_probability_range, block, state_dependent, "w", np.full((3, 1), np.nan), np.asarray(True))
    assert nan.message == "the probability of w is nan, outside [0, 1]"


def test_probability_sum(block):
    go = block.lowering.ir.actions[0]
    checks.check_probability_sum(block, go, np.asarray(1.0 + PROB_TOLERANCE / 2), np.asarray(True))
    total = np.array([[1.0, 1.0, 0.9]])  # by x
    d = raised(checks.check_probability_sum, block, go, total, np.asarray(True))
    assert d.code == "E401" and d.message == "the probabilities of action 'go' sum to 0.9, not 1"
    assert d.example_state == {"t": 0, "x": 2}
    # A single constant outcome is the resolver's business.
    wait = block.lowering.ir.actions[1]
    checks.check_probability_sum(block, wait, np.asarray(0.5), np.asarray(True))


def test_clock_increases(block):
    go = block.lowering.ir.actions[0]
    t = block.comp_value(comp(block, "t").cid)
    checks.check_clock_increases(block, "action 'go'", go.outcomes[0], t + 1, np.asarray(True))
    d = raised(checks.check_clock_increases, block, "action 'go'", go.outcomes[0], None, t < 2)
    assert d.code == "E404" and d.message == "'t' is declared clock, but action 'go' keeps it"
    assert d.example_state == {"t": 0, "x": 0}
    d = raised(checks.check_clock_increases, block, "action 'go'", go.outcomes[0], np.where(t == 1, 1, t + 1), t < 2)
    assert d.message == "'t' is declared clock, but action 'go' does not increase it" and d.example_state == {"t": 1, "x": 0}


def test_some_action(block):
    x = block.comp_value(comp(block, "x").cid)
    checks.check_some_action(block, np.asarray(True), np.asarray(True))
    d = raised(checks.check_some_action, block, np.asarray(True), x == 0)
    assert d.code == "E403" and d.example_state == {"t": 0, "x": 1}
    assert d.notes == ("the guard of every action is false here: 'go' (line 6), 'wait' (line 7)",)


def test_fault(block):
    mir = mdpdsl.check("mdp m\ndiscount 0.9\nstate t : 0..2 clock\nstate x : 0..2\nterminal when t == 2\n"
                       "action go : t' = t + 1\nreward r : 6 / (x - 1)\n", path="f.mdp")
    low = Lowering(mir)
    blk = low.grid_block(0, 3)
    node = mir.rewards[0].value
    checks.check_fault(blk, blk.ev, node, blk.comp_value(1) != 1, "reward 'r'")
    checks.check_fault(blk, blk.ev, None, True, "nothing")
    d = raised(checks.check_fault, blk, blk.ev, node, np.asarray(True), "reward 'r'")
    assert d.code == "E405" and d.message == "division by zero in reward 'r'" and d.example_state == {"t": 0, "x": 1}
    assert d.span.line == 7


def test_initial_support():
    mir = mdpdsl.check(TINY, path="tiny.mdp")
    checks.check_initial_support(mir, np.array([0]))
    d = raised(checks.check_initial_support, mir, np.zeros(0, dtype=np.int64))
    assert d.code == "E408" and d.hint == "check the components' init values against the init condition"


def test_discount_cycles():
    text = "mdp m\ndiscount {g}\nstate x : 0..2\nterminal when x == 2\naction go : x' = min(x + 1, 2)\n"
    ends = mdpdsl.check(text.format(g=1))
    checks.check_discount_cycles(ends, compile_ir(ends))
    back = "action back : x' = max(x - 1, 0)\n"
    cyclic = compile_ir(mdpdsl.check(text.format(g=0.9) + back))  # built without the check (discount < 1)
    checks.check_discount_cycles(mdpdsl.check(text.format(g=0.9) + back), cyclic)
    d = raised(checks.check_discount_cycles, mdpdsl.check(text.format(g=1) + back), cyclic)
    assert d.code == "E409" and d.example_state == {"x": 0}


def test_state_counts():
    mir = mdpdsl.check(TINY)
    checks.check_state_count(mir, 9, [("t", 3), ("x", 3)], None)
    checks.check_state_count(mir, 9, [("t", 3), ("x", 3)], 9)
    d = raised(checks.check_state_count, mir, 9, [("t", 3), ("x", 3)], 8)
    assert d.code == "E600" and d.message == "the model has 9 states, more than --max-states 8"
    assert d.notes == ("largest components: t (3), x (3)",)
    checks.check_reachable_count(mir, 9, None)
    d = raised(checks.check_reachable_count, mir, 9, 8)
    assert d.message == "more than 8 states are reachable (--max-states)"
