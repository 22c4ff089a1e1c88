"""Unit tests of constant tables (mdpdsl.resolve.tables), driven through the context object directly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdpdsl import ast
from mdpdsl.ir import BOOL, INT, REAL
from mdpdsl.parse import parse
from mdpdsl.resolve.context import ResolveContext
from mdpdsl.resolve.declarations import Declarations
from mdpdsl.resolve.expressions import ExpressionResolver
from mdpdsl.resolve.tables import TableBuilder, dtype_for


def build(decls: str) -> ResolveContext:
    """Resolve the parameter, set and const items of ``decls`` (nothing else) with the tables job."""
    ctx = ResolveContext(parse("mdp m\ndiscount 0.9\n" + decls, "m.mdp"), None, Path("."))
    exprs = ExpressionResolver(ctx)
    declarations, tables = Declarations(ctx, exprs), TableBuilder(ctx, exprs)
    declarations.prescan()
    jobs = {ast.Param: declarations.param, ast.SetDecl: declarations.set_decl, ast.ConstDecl: tables.const_decl}
    for item in ctx.model.items[1:]:  # after the discount
        jobs[type(item)](item)
    return ctx


def messages(ctx: ResolveContext) -> list[tuple[str, str]]:
    return [(d.code, d.message) for d in ctx.diags]


def test_dtypes_follow_the_value_type():
    assert (dtype_for(BOOL), dtype_for(INT), dtype_for(REAL)) == (np.bool_, np.int64, np.float64)


def test_a_scalar_constant_is_a_name_not_a_table():
    ctx = build("param N = 3\nconst half = N / 2\n")
    assert ctx.names.get("half") == ("scalar", (1.5, REAL)) and ctx.tables == {}


def test_a_mapping_over_an_enumeration():
    ctx = build("set c = {red, green}\nconst w[c] = {red: 1, green: 2.5}\n")
    t = ctx.tables["w"]
    assert t.ty == REAL and t.array.tolist() == [1.0, 2.5] and [d.name for d in t.domains] == ["c"]


def test_a_mapping_over_two_ranges_with_tuple_keys():
    ctx = build("param K = 2\nconst m[1..K, 0..1] = {(1, 0): 1, (1, 1): 2, (2, 0): 3, (K, 1): 4}\n")
    assert ctx.tables["m"].array.tolist() == [[1, 2], [3, 4]] and ctx.tables["m"].ty == INT


def test_mapping_problems_are_e504():
    ctx = build("set c = {red, green, blue}\nconst w[c] = {red: 1, red: 2, pink: 3}\n")
    assert messages(ctx) == [("E504", "duplicate entry for red in 'w'"), ("E504", "'pink' is not an element of 'c'")]
    assert ctx.diags[1].hint is None
    ctx = build("set c = {red, green, blue}\nconst w[c] = {red: 1}\n")
    assert messages(ctx) == [("E504", "'w' has no entry for green; blue")]
    assert "w" not in ctx.tables and ctx.names.get("w") == ("table", None)


def test_an_array_literal_must_have_the_domains_shape():
    ctx = build("const g[1..2, 1..3] = [[1, 2, 3], [4, 5, 6]]\n")
    assert ctx.tables["g"].array.tolist() == [[1, 2, 3], [4, 5, 6]]
    ctx = build("const g[1..2, 1..3] = [[1, 2], [4, 5]]\n")
    assert messages(ctx) == [("E503", "array literal for 'g' has shape (2, 2), its index domains give (2, 3)")]
    ctx = build("const g[1..2, 1..2] = [[1, 2], [4]]\n")
    assert messages(ctx) == [("E503", "ragged array literal for 'g'")]


def test_an_expression_table_is_computed_over_the_whole_grid():
    ctx = build("param N = 3\nconst d[i in 1..N, j in 1..N] = abs(i - j) + (if i == j then 0.5 else 0)\n")
    i, j = np.meshgrid(np.arange(1, 4), np.arange(1, 4), indexing="ij")
    assert ctx.tables["d"].ty == REAL
    assert np.array_equal(ctx.tables["d"].array, np.abs(i - j) + 0.5 * (i == j))
    assert ctx.tables["d"].array.flags["C_CONTIGUOUS"]


def test_an_expression_table_may_read_earlier_tables_and_enumerations():
    ctx = build("set c = {lo, hi}\nconst base[c] = {lo: 1, hi: 10}\nconst twice[k in c] = 2 * base[k]\n"
                "const is_hi[k in c] = k == hi\n")
    assert ctx.tables["twice"].array.tolist() == [2, 20]
    assert ctx.tables["is_hi"].ty == BOOL and ctx.tables["is_hi"].array.tolist() == [False, True]


def test_a_fault_while_computing_a_table_names_it():
    ctx = build("const r[i in 0..2] = 1 / i\n")
    assert messages(ctx) == [("E405", "division by zero while computing table 'r'")]


@pytest.mark.parametrize("decl, expected", [
    ("const t = {1: 2}", ("E503", "constant 't' has a table value but no index domain")),
    ("const t[{1.5, 2.5}] = [1, 2]", ("E204", "'{1.5, 2.5}' cannot index a table: it holds real values")),
    ("const t[{true}] = [1]", ("E204", "'{true}' cannot index a table: it holds bool values")),
])
def test_bad_table_declarations(decl, expected):
    ctx = build(decl + "\n")
    assert messages(ctx) == [expected] and "t" in ctx.names.broken and "t" not in ctx.tables
