"""Outcome families (``for r in S: PROB : UPDATES``) in the generated kernels: the same matrices, solutions and
diagnostics as the numpy evaluator, bit for bit.

The models here are small and each combines several of the cases a family brings: probabilities with nested
conditions on the state and the family's variables, families over sets of different sizes and kinds (ranges,
integer sets, enumerations), members that collide on a successor (merged, as the numpy evaluator merges them),
families mixed with plain outcomes and with each other, one-member families, probability helpers and tables
of a family variable (evaluated once per member when generating), and the model errors a member can make.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.paths import ROOT
from test_kernels import assert_same_model, assert_same_outcome, build

import mdpdsl
from mdpdsl.errors import MdpdslError
from mdpdsl.lower import Lowering, codegen, compile_ir, jit
from mdpdsl.solvers import solve

HEAD = """mdp families
discount 0.9
param N = 5
set E = {p, q, r}
set S = {1, 4}
const tab[0..3] = [1, 0, 2, 3]
const pmf[0..3] = [0.1, 0.2, 0.3, 0.4]
const sf[0..3] = [1.0, 0.9, 0.7, 0.4]
const w[E] = {p: 0.5, q: 0.25, r: 0.25}
state x : 0..N init 0
state y : 0..3 init 0
state e : E init p
state b : bool init false
"""

#: Valid models: each builds, and must build the same with the kernels.
MODELS = {
    # A family after a plain outcome; members collide at the wall (x' = N); a table of the family variable.
    "mixed": """
action slide : 0.5 : skip | for r in 0..3: tab[r] / 12 : x' = min(x + r, N)
action back when x > 0 : for r in S: 0.5 : x' = max(x - r, 0), b' = r > 1
action rest : y' = 0
reward pay : x - y
""",
    # Nested conditions on the state and the member (a truncated distribution: the last value takes the tail);
    # a family over a range and an enumeration (3 x 3 members), then a plain outcome after it.
    "nested": """
action draw : for r in 0..3: (if r < y then pmf[r] else if r == y then sf[y] else 0) : y' = y - r, x' = min(x + 1, N)
action mix : for a in 0..2, s in E: binomial_pmf(a, 2, 0.3) * w[s] * 0.8 : e' = s, x' = max(x - a, 0)
           | 0.2 : y' = min(y + 1, 3)
action up when y < 3 : y' = y + 1
reward r1 : (if e == q then 2 else 1) * x on mix
reward r2 : -0.5 on up
terminal when x == N and y == 0
""",
    # Two families in one action, a one-member family, a constant probability every member shares.
    "several": """
action two : for r in 0..1: 0.25 : x' = r | for s in E: 1 / 6 : e' = s
action one : for r in {2}: 1 : x' = r, y' = min(y + 1, 3)
action thirds : for r in 1..3: 1 / 3 : y' = r - 1, b' = not b
reward r1 : real(y) / 3 - (if b then 0.5 else 0) on thirds
""",
}

#: A clocked model (the matrix-free backup reads successor layers): a family that moves the clock by its
#: member, and updates every outcome makes (t' is shared by all but one family).
CLOCKED = """mdp clocked_families
discount 1
param N = 4
param H = 6
const pmf[0..2] = [0.5, 0.3, 0.2]
state t : 0..H + 2 clock init 0
state x : 0..N init 0
action walk : for r in 0..2: pmf[r] : x' = min(x + r, N), t' = t + 1
action jump : for r in 0..1: 0.5 : t' = t + 1 + r, x' = max(x - 1, 0)
action stay when x == N : 0.5 : t' = t + 1 | for r in {1, 2}: 0.25 : x' = N - r, t' = t + 1
reward gain : real(x) on stay
reward cost : -0.25 on jump
terminal when t >= H
"""

#: Models whose family members break a rule at some state: (model, error code).
ERRORS = {
    "sum": ("action go : for r in 0..1: (if x == 3 then 0.4 else 0.5) : x' = r\n", "E401"),
    "range": ("action go : for r in 0..1: (if x == 2 and r == 1 then 1.5 else 0.5) : x' = r\n", "E402"),
    "domain": ("action go : for r in 0..1: 0.5 : y' = y + r\n", "E400"),
    "divides": ("action go : for r in 0..1: 0.5 : x' = min(N, x + 10 div (x - r))\n", "E405"),
    "divides member": ("action go : for r in 0..2: (if r == 2 then 0 else 0.5) : y' = 2 div (1 - r)\n", "E405"),
    "table": ("action go : for r in 0..2: 1 / 3 : y' = tab[x + r]\n", "E406"),
    "sqrt": ("action go : for r in 0..1: 0.5 : y' = min(3, floor(sqrt(real(x - 2 * r))))\n", "E407"),
}


def check(text: str):
    mir = mdpdsl.check(text)
    assert jit.declined(Lowering(mir)) is None  # the kernels really run
    return mir


@pytest.mark.parametrize("name", sorted(MODELS))
def test_family_models_build_identically(name):
    mir = check(HEAD + MODELS[name])
    assert not isinstance(assert_same_outcome(mir), MdpdslError)


def test_members_colliding_on_a_successor_are_merged_as_numpy_merges_them():
    model = compile_ir(check(HEAD + MODELS["mixed"]), kernels="always", max_states=None)
    # At x = N the slide's members r = 0..3 all stay at x = N, with skip: one entry of probability 1.
    row = model.transition("slide")[[model.state_index("x=5,y=0,e=p,b=false")]]
    assert row.nnz == 1 and row.data[0] == pytest.approx(1.0)


def test_a_member_whose_update_would_fault_is_not_checked_where_it_cannot_happen():
    # r = 1 divides by zero, but has probability 0: neither build reports it.
    text = HEAD + "action go : for r in 0..1: (if r == 1 then 0 else 1) : y' = 2 div (1 - r)\n"
    assert not isinstance(assert_same_outcome(check(text)), MdpdslError)


@pytest.mark.parametrize("name", sorted(ERRORS))
def test_family_model_errors_are_the_numpy_evaluators(name):
    action, code = ERRORS[name]
    ref = assert_same_outcome(check(HEAD + action))
    assert isinstance(ref, MdpdslError) and ref.diagnostics[0].code == code
    assert ref.diagnostics[0].example_state is not None


def test_a_helper_outside_its_domain_is_left_to_numpy():
    # binomial_pmf with p = 1.5 faults (E407) at every member: the generator leaves it to the numpy evaluator.
    mir = mdpdsl.check(HEAD + "action go : for r in 0..1: binomial_pmf(r, 1, 1.5) : x' = r\n")
    assert jit.declined(Lowering(mir)) is not None
    ref = assert_same_outcome(mir)
    assert isinstance(ref, MdpdslError) and ref.diagnostics[0].code == "E407"


def test_an_empty_family_set_is_refused_before_lowering():
    with pytest.raises(MdpdslError, match="E411"):
        mdpdsl.check(HEAD + "set EMPTY = {}\naction go : for r in EMPTY: 1 : x' = r\n")


@pytest.mark.parametrize("text", [HEAD + MODELS["nested"], CLOCKED], ids=["discounted", "clocked"])
def test_matrixfree_on_families_is_bitwise_backward_or_vi(text, monkeypatch):
    mir = check(text)
    model = compile_ir(mir, kernels="never")
    clocked = model.layers is not None
    ref = solve(model, "backward") if clocked else solve(model, "vi", tol=1e-13)
    for kernels in ("never", "always"):
        monkeypatch.setenv("MDPDSL_KERNELS", kernels)
        pol = solve(mir, "matrixfree", tol=1e-13)
        if clocked:
            assert pol.info["kernels"] == (kernels == "always")
        elif kernels == "always":
            assert pol.info["matrices"]  # a family's outcomes: the matrix, built by the kernels, not sweeps
        assert np.array_equal(np.asarray(pol.values), ref.values), kernels
        assert np.array_equal(pol.actions, ref.actions), kernels


def test_a_family_model_over_the_matrix_cap_stays_matrix_free(monkeypatch):
    """Above ``FAMILY_MATRIX_MAX_BYTES`` a family model is swept without building P (the backend's memory
    estimate counts only its values), with the same values and actions as below it."""
    from mdpdsl.solvers import matrixfree

    mir = check(HEAD + MODELS["nested"])
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    on_matrix = solve(mir, "matrixfree", tol=1e-13)
    monkeypatch.setattr(matrixfree, "FAMILY_MATRIX_MAX_BYTES", 0)
    swept = solve(mir, "matrixfree", tol=1e-13)
    assert on_matrix.info.get("matrices") and swept.info.get("matrix_free") and swept.info["kernels"]
    ref = solve(compile_ir(mir, kernels="never"), "vi", tol=1e-13)
    for pol in (on_matrix, swept):
        assert np.array_equal(np.asarray(pol.values), ref.values)
        assert np.array_equal(pol.actions, ref.actions)


def test_the_clocked_family_model_builds_identically():
    assert not isinstance(assert_same_outcome(check(CLOCKED)), MdpdslError)


def test_dust_rover_builds_and_solves_identically(monkeypatch):
    mir = mdpdsl.check_file(ROOT / "tests" / "missions" / "dust_rover.mdp")
    assert jit.declined(Lowering(mir)) is None
    ref, got = build(mir, "never"), build(mir, "always")
    assert_same_model(ref, got)
    backward = solve(ref, "backward")
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    pol = solve(mir, "matrixfree")
    assert pol.info["kernels"]
    assert np.array_equal(np.asarray(pol.values), backward.values)
    assert np.array_equal(pol.actions, backward.actions)


def test_family_constants_are_numpys_values():
    """The probability helpers and tables of a family variable are evaluated by numpy when generating: the
    kernel reads them, it does not compute them."""
    mir = check(HEAD + MODELS["nested"])
    src = codegen.generate(Lowering(mir))
    assert "binomial" not in src.source
    pmf = [d for d in src.data if d.dtype == np.float64 and d.size == 9]
    assert pmf, "the 3 x 3 members' probabilities are one constant array"
