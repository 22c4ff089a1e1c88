"""Unit tests of the resolver's context (mdpdsl.resolve.context) and its namespace (mdpdsl.resolve.names)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mdpdsl import ir
from mdpdsl.errors import Span
from mdpdsl.parse import parse
from mdpdsl.resolve.context import (
    UNROLL_LIMIT,
    Abort,
    ResolveContext,
    Scope,
    error_node,
)
from mdpdsl.resolve.names import NameRegistry, kind_name
from mdpdsl.values import format_value

TEXT = "mdp m\ndiscount 0.9\nstate x : 0..3\naction a : x' = x\n"


def context(text: str = TEXT, overrides=None) -> ResolveContext:
    return ResolveContext(parse(text, "m.mdp"), overrides, Path("."))


def span(line: int, col: int = 1, width: int = 1) -> Span:
    return Span(line, col, line, col + width)


def test_a_new_context_starts_empty_with_default_flags():
    ctx = context(overrides={"N": "3"})
    assert ctx.path == "m.mdp" and ctx.diags == [] and ctx.components == [] and ctx.data_files == {}
    assert ctx.allow_state is True and ctx.in_reward is False
    assert ctx.overrides == {"N": "3"} and ctx.unrolled == 0 and ctx.formula_stack == []


def test_overrides_are_copied():
    given = {"N": "3"}
    ctx = context(overrides=given)
    ctx.overrides.pop("N")
    assert given == {"N": "3"}


def test_the_same_error_at_the_same_span_is_reported_once():
    ctx = context()
    ctx.error("E300", "first", span(3))
    ctx.error("E300", "again, e.g. for the next member of a family", span(3))
    ctx.error("E300", "elsewhere", span(4))
    ctx.error("E201", "another code", span(3))
    ctx.error("E500", "no span", None)
    ctx.error("E500", "no span", None)
    assert [(d.code, d.message) for d in ctx.diags] == [
        ("E300", "first"), ("E300", "elsewhere"), ("E201", "another code"), ("E500", "no span"), ("E500", "no span")]
    assert all(d.path == "m.mdp" for d in ctx.diags)
    assert ctx.has_errors()


def test_notes_become_a_tuple_and_hints_are_kept():
    ctx = context()
    ctx.error("E201", "twice", span(2), hint="rename one", notes=["first declared on line 1"])
    d = ctx.diags[0]
    assert d.notes == ("first declared on line 1",) and d.hint == "rename one"


def test_count_node_aborts_past_the_unroll_limit():
    ctx = context()
    ctx.unrolled = UNROLL_LIMIT - 1
    ctx.count_node(span(3))
    assert ctx.diags == []
    with pytest.raises(Abort):
        ctx.count_node(span(3))
    assert ctx.diags[0].code == "E600" and f"more than {UNROLL_LIMIT:,} nodes" in ctx.diags[0].message


def test_inside_reward_sets_the_flag_and_restores_it_even_on_errors():
    ctx = context()
    with ctx.inside_reward():
        assert ctx.in_reward
    assert not ctx.in_reward
    with pytest.raises(RuntimeError), ctx.inside_reward():
        raise RuntimeError
    assert not ctx.in_reward


def test_snippet_is_the_source_of_a_one_line_span():
    ctx = context()
    assert ctx.snippet(Span(3, 7, 3, 10)) == "x :"
    assert ctx.snippet(Span(3, 1, 4, 2)) == "this"


def test_scopes_look_names_up_outwards():
    one, two = ir.Lit(1, ir.INT), ir.Lit(2, ir.INT)
    outer = Scope({"k": one})
    inner = outer.child({"j": two})
    assert inner.get("j") is two and inner.get("k") is one and inner.get("z") is None
    shadow = inner.child({"k": two})
    assert shadow.get("k") is two and outer.get("k") is one


def test_error_nodes_and_values_as_shown():
    node = error_node(span(1))
    assert node.ty is ir.ERROR and node.span == span(1)
    assert [format_value(v) for v in (True, False, 3, 0.5)] == ["true", "false", "3", "0.5"]


# ---------------------------------------------------------------- the namespace


def registry():
    reports = []
    return NameRegistry(lambda *a, **kw: reports.append((a, kw))), reports


def test_declare_registers_a_name_once():
    names, reports = registry()
    assert names.declare("N", "param", (3, ir.INT), span(1))
    assert not names.declare("N", "scalar", (4, ir.INT), span(2))  # a clash between declarations: the prescan reports it
    assert names.get("N") == ("param", (3, ir.INT)) and names.kind("N") == "param" and names.kind("M") == ""
    assert reports == []


def test_a_set_element_clashing_with_a_name_is_reported():
    names, reports = registry()
    names.declare("a", "param", (1, ir.INT), span(1))
    assert not names.declare("a", "element", ("S", 0), span(2))
    (args, kw), = reports
    assert args[0] == "E201" and args[1] == "'a' is declared twice"
    assert kw["notes"] == ["first declared on line 1"]


def test_unknown_names_get_suggestions_or_the_declared_later_hint():
    names, reports = registry()
    names.declare("speed", "param", (1, ir.INT), span(1))
    names.later["slow"] = span(9)
    names.broken.add("bad")
    names.unknown("sped", span(2))
    names.unknown("slow", span(3))
    names.unknown("bad", span(4))
    names.unknown("mn", span(5), kinds=("formula",))
    assert [r[0][1] for r in reports] == ["unknown name 'sped'", "'slow' is used before its declaration (line 9)",
                                          "unknown name 'mn'"]
    assert reports[0][1]["hint"] == "did you mean 'speed'?"
    assert reports[2][1]["hint"] == "did you mean 'min'?"  # builtins are offered where a formula may stand


def test_named_filters_by_kind_in_declaration_order():
    names, _ = registry()
    names.declare("x", "state", 0, span(1))
    names.declare("N", "param", (1, ir.INT), span(2))
    names.declare("v", "family", ([1, 2], None, ir.INT), span(3))
    assert names.named(("state", "family")) == ["x", "v"] and names.named() == ["x", "N", "v"]
    assert kind_name("family") == "state family" and kind_name("scalar") == "constant"
