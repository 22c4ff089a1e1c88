"""Unit tests of declarations (mdpdsl.resolve.declarations): parameters and overrides, sets, the discount, the prescan."""

from __future__ import annotations

from pathlib import Path

import pytest

from mdpdsl import ast
from mdpdsl.ir import BOOL, INT, REAL, Ty
from mdpdsl.parse import parse
from mdpdsl.resolve import parse_param_value
from mdpdsl.resolve.context import ResolveContext
from mdpdsl.resolve.declarations import Declarations
from mdpdsl.resolve.expressions import ExpressionResolver


def declare(text: str, overrides=None):
    """Run the declarations job alone over the param, set and discount items of ``text``."""
    ctx = ResolveContext(parse("mdp m\n" + text, "m.mdp"), overrides, Path("."))
    job = Declarations(ctx, ExpressionResolver(ctx))
    job.prescan()
    discount = None
    for item in ctx.model.items:
        if isinstance(item, ast.Param):
            job.param(item)
        elif isinstance(item, ast.SetDecl):
            job.set_decl(item)
        elif isinstance(item, ast.Discount):
            discount = job.discount(item)
    job.check_unknown_overrides()
    return ctx, discount


def messages(ctx):
    return [(d.code, d.message) for d in ctx.diags]


@pytest.mark.parametrize("raw, ty, value", [
    ("12", INT, 12), ("+3", INT, 3), (" -4 ", INT, -4), (7, INT, 7), (7.0, INT, 7),
    ("0.5", REAL, 0.5), ("1e3", REAL, 1000.0), (2, REAL, 2.0),
    ("yes", BOOL, True), ("FALSE", BOOL, False), ("1", BOOL, True), (True, BOOL, True),
])
def test_parse_param_value_converts_by_the_declared_type(raw, ty, value):
    got = parse_param_value(raw, ty)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("raw, ty", [
    ("ten", INT), ("1.5", INT), (1.5, INT), (2**63, INT), ("9" * 30, INT), (True, INT),
    ("maybe", BOOL), (1, BOOL), ("x", REAL), ("1", Ty("enum", "c")),
])
def test_parse_param_value_rejects_what_does_not_fit(raw, ty):
    with pytest.raises(ValueError):
        parse_param_value(raw, ty)


def test_overrides_replace_defaults_and_unknown_ones_are_e500():
    ctx, _ = declare("param N = 3\nparam fast = false\ndiscount 0.9\n", {"N": "5", "fats": "true"})
    assert ctx.params == {"N": 5, "fast": False} and ctx.param_types == {"N": INT, "fast": BOOL}
    assert messages(ctx) == [("E500", "unknown parameter 'fats' (params['fats']='true')")]
    assert ctx.diags[0].hint == "did you mean 'fast'?"
    assert ctx.diags[0].notes == ("parameters of this model: N, fast",)
    assert ctx.overrides == {}


def test_a_bad_override_keeps_the_default_and_is_e501():
    ctx, _ = declare("param N = 3\n", {"N": "three"})
    assert ctx.params == {"N": 3}
    assert messages(ctx) == [("E501", "params['N']='three': 'three' is not a valid int value for parameter 'N'")]
    assert ctx.diags[0].hint == "the default is 3 (int)"


def test_overrides_are_spelled_the_way_they_were_given():
    # The command line's overrides spell themselves as -p NAME=VALUE; the API's as params[...].
    from mdpdsl.cli.common import parse_params

    ctx, _ = declare("param N = 3\n", parse_params(["N=three", "M=1"]))
    assert messages(ctx) == [("E501", "-p N=three: 'three' is not a valid int value for parameter 'N'"),
                             ("E500", "unknown parameter 'M' (-p M=1)")]


def test_parameters_are_constants_of_a_plain_type():
    ctx, _ = declare("set c = {a, b}\nparam N = 2\nparam M = N * 3 + 1\nparam P = b\n")
    assert ctx.params == {"N": 2, "M": 7}
    assert messages(ctx) == [("E300", "parameter 'P' must be an int, real, bool or string, not element of c")]
    assert "P" in ctx.names.broken and ctx.names.get("P") is None


def test_an_enumeration_declares_its_elements():
    ctx, _ = declare("set colors = {red, green, red}\n")
    assert ctx.sets["colors"].kind == "enum" and ctx.sets["colors"].elements == ["red", "green"]
    assert ctx.names.get("green") == ("element", ("colors", 1))
    assert messages(ctx) == [("E201", "element 'red' appears twice in set 'colors'")]


def test_a_set_of_values_keeps_its_element_type():
    ctx, _ = declare("param K = 2\nset ks = 1..K\nset odd = {1, 3, 5}\nset halves = {0.5, 1.5}\n")
    assert ctx.sets["ks"].kind == "range" and ctx.sets["ks"].elements == [1, 2]
    assert ctx.sets["odd"].kind == "values" and ctx.sets["odd"].elem_ty == INT
    assert ctx.sets["halves"].elem_ty == REAL


@pytest.mark.parametrize("text, value, expected", [
    ("discount 0.95\n", 0.95, []),
    ("discount 1\n", 1.0, []),
    ("discount 1.5\n", 1.5, [("E409", "discount 1.5 is outside (0, 1]")]),
    ("discount 0\n", 0.0, [("E409", "discount 0 is outside (0, 1]")]),
    ("discount true\n", 1.0, [("E409", "the discount must be a number, not bool")]),
])
def test_the_discount_is_in_the_unit_interval(text, value, expected):
    ctx, discount = declare(text)
    assert discount == value and messages(ctx) == expected


def test_the_prescan_reports_duplicates_and_notes_names_declared_later():
    ctx, _ = declare("param M = N\nparam N = 2\nparam N = 3\n")
    assert messages(ctx) == [("E201", "'N' is declared twice"), ("E200", "'N' is used before its declaration (line 3)")]
    assert ctx.diags[0].notes == ("first declared on line 3",)


def test_formulas_are_registered_by_the_prescan():
    ctx, _ = declare("formula twice(a) = 2 * a\nparam N = twice(4)\n")
    assert ctx.names.kind("twice") == "formula" and ctx.params == {"N": 8}
