"""mdpdsl.values: component domains, digit <-> value conversion, value formatting."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mdpdsl
from mdpdsl.model import ComponentSpec
from mdpdsl.values import Domain, format_state, format_value

BOOL = Domain.boolean()
RANGE = Domain.integers(-2, 3)
ENUM = Domain.enum(["north", "east", "south"])


def test_domain_constructors_and_text():
    assert (BOOL.kind, BOOL.lo, BOOL.size) == ("bool", 0, 2)
    assert (RANGE.kind, RANGE.lo, RANGE.size) == ("range", -2, 6)
    assert ENUM.labels == ("north", "east", "south")
    assert [d.domain_text() for d in (BOOL, RANGE, ENUM)] == ["bool", "-2..3", "{north, east, south}"]


def test_scalar_conversions():
    assert [BOOL.value_of(d) for d in (0, 1)] == [False, True]
    assert [RANGE.value_of(d) for d in (0, 5)] == [-2, 3]
    assert ENUM.value_of(np.int64(2)) == "south"
    assert [ENUM.ir_value_of(d) for d in (0, 2)] == [0, 2]
    assert RANGE.ir_value_of(1) == -1 and BOOL.ir_value_of(1) is True
    assert BOOL.digit_of(" True ") == 1 and BOOL.digit_of("0") == 0 and BOOL.digit_of(np.bool_(True)) == 1
    assert RANGE.digit_of("3") == 5 and RANGE.digit_of(-2.0) == 0
    assert ENUM.digit_of("east") == 1


@pytest.mark.parametrize("domain, value", [
    (BOOL, "yes"), (BOOL, 2), (RANGE, 4), (RANGE, -3), (RANGE, 1.5), (RANGE, True), (RANGE, "x"),
    (ENUM, "west"), (ENUM, 1),
])
def test_values_outside_the_domain_are_refused(domain, value):
    with pytest.raises(ValueError):
        domain.digit_of(value)


def test_array_conversions_keep_ir_types():
    digits = np.arange(6, dtype=np.int64).reshape(2, 3)
    values = RANGE.values_of(digits)
    assert values.dtype == np.int64 and values[1, 2] == 3
    np.testing.assert_array_equal(RANGE.digits_of(values), digits)
    flags = BOOL.values_of(np.array([0, 1, 1]))
    assert flags.dtype == np.bool_ and flags.tolist() == [False, True, True]
    assert BOOL.digits_of(flags).dtype == np.int64
    ordinals = np.array([2, 0])
    assert ENUM.values_of(ordinals) is ordinals  # enum IR values are the ordinals
    # Values outside the domain give digits outside 0..size-1 (the E400 check looks for them).
    assert RANGE.digits_of(np.array([4, -3])).tolist() == [6, -1]


def test_formatting():
    assert [format_value(v) for v in (True, np.bool_(False), np.array(True), 3, np.int64(-4), 0.5, "a")] == \
        ["true", "false", "true", "3", "-4", "0.5", "a"]
    assert format_value(np.float64(0.30000000000000004), "g") == "0.3"
    assert format_value(2, "g") == "2"  # the real spec applies to reals only
    assert [BOOL.format(np.bool_(True)), BOOL.format(0)] == ["true", "false"]
    assert [ENUM.format(np.int64(1)), ENUM.format(7)] == ["east", "7"]  # an ordinal outside prints as the number
    assert RANGE.format(np.int64(4)) == "4"
    assert [BOOL.format_digit(1), ENUM.format_digit(0), RANGE.format_digit(5)] == ["true", "north", "3"]
    state = {"x": 1, "done": np.bool_(True), "mode": "east"}
    assert format_state(state) == "x=1, done=true, mode=east"
    assert format_state(state, sep=",") == "x=1,done=true,mode=east"


def test_components_share_the_domain_behaviour():
    mir = mdpdsl.check("mdp m\ndiscount 0.9\nstate x : 2..4\nstate m : {a, b}\nstate f : bool\naction go : x' = x\n")
    x, m, f = mir.components
    spec = ComponentSpec("m", "enum", 0, 2, ("a", "b"))
    for comp in (m, spec):
        assert comp.value_of(1) == "b" and comp.digit_of("a") == 0 and comp.domain_text() == "{a, b}"
    assert spec.value(1) == "b" and spec.digit("b") == 1  # the codec's names
    assert x.domain_text() == "2..4" and x.values_of(np.array([0, 2])).tolist() == [2, 4]
    assert f.format(np.bool_(True)) == "true"


@st.composite
def domains(draw):
    kind = draw(st.sampled_from(["bool", "range", "enum"]))
    if kind == "bool":
        return Domain.boolean()
    if kind == "range":
        lo = draw(st.integers(-10**6, 10**6))
        return Domain.integers(lo, lo + draw(st.integers(0, 50)))
    names = draw(st.lists(st.from_regex(r"[a-z][a-z0-9_]{0,6}", fullmatch=True), min_size=1, max_size=8, unique=True))
    return Domain.enum(names)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(domains(), st.data())
def test_round_trips(domain, data):
    digits = np.asarray(data.draw(st.lists(st.integers(0, domain.size - 1), min_size=1, max_size=20)), dtype=np.int64)
    # digit -> IR value -> digit, vectorised and one by one
    np.testing.assert_array_equal(domain.digits_of(domain.values_of(digits)), digits)
    for d in digits.tolist():
        assert int(domain.digits_of(domain.ir_value_of(d))) == d
        # digit -> user value -> digit, and digit -> printed text -> parsed digit
        assert domain.digit_of(domain.value_of(d)) == d
        assert domain.digit_of(domain.format_digit(d)) == d
        # the IR value prints as the user value does
        assert domain.format(domain.values_of(np.array([d]))[0]) == domain.format_digit(d)
