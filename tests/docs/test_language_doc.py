"""docs/language.md: every ``mdp`` block compiles, and the claims the reference makes hold.

``tests/test_docs.py`` runs the code blocks of every page; this file checks the
language reference's own promises: blocks are ``mdp`` or ``text``, every
construct has an example, every error code and reserved word is listed, the
rendered diagnostic is a real golden, and the behaviour it describes for its
examples (override propagation, enumeration order, initial distributions,
reward timing, ...) is what the compiler does.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.errors import CODES
from mdpdsl.parse import KEYWORDS

EXAMPLES = ROOT / "examples"  # data files of the examples resolve here, as in test_docs.py
LANGUAGE = ROOT / "docs" / "language.md"
_FENCE = re.compile(r"^```(?P<lang>[A-Za-z0-9_-]*)\n(?P<body>.*?)^```$", re.M | re.S)


def blocks(path: Path):
    text = path.read_text(encoding="utf-8")
    for mo in _FENCE.finditer(text):
        yield mo.group("lang"), mo.group("body"), text[: mo.start()].count("\n") + 1


MDP_BLOCKS = [(line, body) for lang, body, line in blocks(LANGUAGE) if lang == "mdp"]


def model_named(name: str) -> str:
    for _line, body in MDP_BLOCKS:
        if re.match(rf"\s*mdp {name}\s", body):
            return body
    raise KeyError(name)


def compile_doc(name: str, **kw):
    return mdpdsl.compile(model_named(name), base_dir=EXAMPLES, path=f"{name}.mdp", **kw)


def test_every_code_block_is_marked():
    for lang, _body, line in blocks(LANGUAGE):
        assert lang in ("mdp", "text"), f"language.md:{line}: code block marked {lang!r}; use mdp or text"
    assert "docs-test: skip" not in LANGUAGE.read_text(encoding="utf-8")  # every model really runs


@pytest.mark.parametrize("line, body", MDP_BLOCKS, ids=[f"language.md:{line}" for line, _ in MDP_BLOCKS])
def test_mdp_block_compiles(line, body):
    m = mdpdsl.compile(body, base_dir=EXAMPLES, path=f"language.md:{line}", max_states=1_000_000)
    assert m.n_states > 0 and m.n_actions > 0


def test_there_is_an_example_for_every_construct():
    seen = " ".join(body for _l, body in MDP_BLOCKS)
    for construct in ["discount 1", "param", "set", "const", "load", "{N}", "column", "rows", ".npy", "formula",
                      "state", "clock", "init when", "init 1..N", "tracking", "telemetry", "action", "when",
                      "skip", "(for k in", "terminal when", "reward tgts", "reward obst", " on ", "action ==",
                      "goal[", "heuristic discount", "heuristic reward", "heuristic leg", "heuristic finish",
                      "heuristic arrive", "sum k", "exists k", "forall k", "count k", "max k", "min(", "abs(",
                      "sqrt(", "floor(", "ceil(", "round(", "real(", "^", "%", "if ", "(x, y) in", "//", "#",
                      # issue 14
                      "for r in cars:", "for a in 0..2, b in 0..2:", "else: 0", "label sampled_all", "label at[s in sites]",
                      "s' == GOAL", "(s - s')", 'param CASE = "', '{CASE}', 'CASE == "', "set sites = load", "column site",
                      "const value[science]", "const site_of[targets]", "exp(", "log(", "pow(", "poisson_pmf(",
                      "poisson_sf(", "binomial_pmf(", "binomial_sf(", "discount 1"]:
        assert construct in seen, construct


def test_all_error_codes_and_reserved_words_are_documented():
    text = LANGUAGE.read_text(encoding="utf-8")
    table = text[text.index("### Error codes"):]
    for code in CODES:
        assert f"| `{code}` |" in table, code
    reserved = text[text.index("**Reserved words**"):text.index("### Declaration order")]
    words = set(re.findall(r"[a-z_]+", reserved.split("The lexer")[0]))
    assert KEYWORDS <= words, sorted(KEYWORDS - words)


def test_golden_excerpt_is_real():
    text = LANGUAGE.read_text(encoding="utf-8")
    for mo in re.finditer(r"<!-- golden: (?P<name>\w+) -->\n```text\n(?P<body>.*?)```", text, re.S):
        golden = (ROOT / "tests" / "golden" / f"{mo.group('name')}.txt").read_text(encoding="utf-8")
        assert mo.group("body") == golden


# ---------------------------------------------------------------- claims about the examples


def test_coin():
    m = compile_doc("coin")
    assert (m.n_states, m.n_actions, m.n_transitions) == (2, 1, 4)


def test_parameter_overrides_propagate():
    m = compile_doc("params", params={"N": 50})
    assert m.params["T"] == 100
    m = compile_doc("params", params={"T": 7, "WRAP": "yes", "SLIP": "0.2"})
    assert (m.params["N"], m.params["T"], m.params["WRAP"], m.params["SLIP"]) == (10, 7, True, 0.2)


def test_sets_example():
    m = compile_doc("sets")
    assert [c.name for c in m.ir.components] == ["seen[alpha]", "seen[beta]", "row"]


def test_tables_example():
    m = compile_doc("tables")
    t = m.ir.tables
    assert t["value"].array.tolist() == [50, 30] and t["value"].ty.kind == "int"
    assert t["dist"].array.tolist() == [[0, 1, 2], [1, 0, 1], [2, 1, 0]]
    assert t["grid"].array.tolist() == [[0, 1, 0], [1, 0, 0]]
    assert m.ir.params == {"N": 3}


def test_loaded_tables():
    m = compile_doc("loaded")
    t = m.ir.tables
    assert t["tx"].array.tolist() == [9, 9] and t["ty"].array.tolist() == [2, 8]
    assert t["value"].array.tolist() == [50, 50] and t["value"].ty.kind == "int"
    assert t["height"].array.shape == (10, 10) and t["height"].ty.kind == "int"
    assert t["rock"].ty.kind == "bool" and np.argwhere(t["rock"].array).tolist() == [[4, 4], [4, 5], [5, 4], [5, 5]]
    with pytest.raises(mdpdsl.MdpdslError) as info:
        compile_doc("loaded", params={"N": 12})
    d502, d503 = info.value.diagnostics
    assert d502.code == "E502" and d502.message == "data file not found: data/height_12.csv"
    assert d503.code == "E503" and "rocks_10x10.npy" in d503.message


def test_components_example():
    m = compile_doc("components")
    comps = {c.name: c.domain_text() for c in m.ir.components}
    assert comps["charge[1]"] == "0..1" and comps["charge[3]"] == "0..3"
    assert comps["mode"] == "{idle, busy}"


def test_initial_distribution_example():
    m = compile_doc("initial")
    states = m.codec.states(m.init_index)
    assert len(states) == 6 and all(s["x"] != s["y"] and s["lamp"] is False for s in states)
    assert np.allclose(m.init_prob, 1 / 6)


def test_default_initial_state_is_the_first_value():
    m = compile_doc("order")
    assert m.init_index.tolist() == [0]


def test_enumeration_order_example():
    m = compile_doc("order")
    assert m.codec.state(0) == {"x": 1, "b": False, "t": 0}
    assert m.codec.state(1) == {"x": 2, "b": False, "t": 0}
    assert m.codec.state(3) == {"x": 1, "b": True, "t": 0}
    assert all(m.codec.state(s)["t"] == 1 for s in range(6, 12)) and m.n_states == 12
    assert m.codec.index({"x": 2, "b": True, "t": 0}) == 4


def test_actions_example():
    m = compile_doc("actions")
    assert m.action_names == ["left", "right", "jump", "scan[t1]", "scan[t2]", "reset"]


def test_rewards_example():
    m = compile_doc("rewards")
    s = m.codec.index({"x": 2, "got[t1]": False, "got[t2]": False})
    take_t1 = m.action_names.index("take[t1]")
    right = m.action_names.index("right")
    assert m.R[s, take_t1] == 50 and m.R[s, right] == -1
    assert m.mask[s, m.action_names.index("take[t2]")] == False  # noqa: E712


def test_terminal_states_have_no_actions_or_reward():
    m = compile_doc("terminal_states")
    for x in (0, 4):
        s = m.codec.index({"x": x})
        assert m.terminal[s] and not m.mask[s].any() and not m.R[s].any()
        assert m.P[[s * m.n_actions + a for a in range(m.n_actions)]].nnz == 0


def test_countdown_discount_one_accepted_but_not_with_a_cycle():
    compile_doc("countdown")
    text = model_named("countdown").replace("action step", "action back when n < 5 : n' = n + 1\naction step")
    with pytest.raises(mdpdsl.MdpdslError) as info:
        mdpdsl.compile(text)
    assert info.value.diagnostics[0].code == "E409"


def test_heuristics_are_accepted():
    m = compile_doc("with_heuristics")
    h = m.ir.heuristic
    assert h.discount_mode == "per_step" and set(h.legs) == set(h.arrive) == {0, 1}


@pytest.mark.parametrize("expr, value", [
    ("2^3^2", 512), ("-2^2", -4), ("2^-1", 0.5), ("-7 % 3", 2), ("7 / 2", 3.5), ("round(2.5)", 2),
    ("round(3.5)", 4), ("10 - 3 - 2", 5), ("if true then 1 else 2 + 3", 1),
    ("not 1 == 1 or 2 > 1 and false", False), ("(1, 2) in {(1, 2), (3, 4)}", True), ("count k in 1..10: k % 3 == 0", 3),
    ("sum k in 1..0 + 4: k", 10), ("min(1, 2.5)", 1.0),
])
def test_expression_claims(expr, value):
    ir = mdpdsl.check(f"mdp e\ndiscount 0.9\nparam X = {expr}\nstate s : 0..1\naction a : skip\n")
    got = ir.params["X"]
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text, code", [
    ("param X = 1 < 2 < 3", "E100"),
    ("param X = (1 < 2) < 3", "E301"),
    ("param X = 1 + true", "E300"),
    ("param X = 9223372036854775808", "E407"),
    ("param X = 1 / 0", "E405"),
    ("param X = sqrt(-1)", "E407"),
    ("param X = min k in 1..0 + 0 - 1: k", "E411"),
])
def test_expression_error_claims(text, code):
    with pytest.raises(mdpdsl.MdpdslError) as info:
        mdpdsl.check(f"mdp e\ndiscount 0.9\n{text}\nstate s : 0..1\naction a : skip\n")
    assert info.value.diagnostics[0].code == code


def test_integer_division_is_div_because_slashes_start_comments():
    ir = mdpdsl.check("mdp e\ndiscount 0.9\nparam X = 7 // 2\nparam Y = 7 div 2\nparam Z = -7 div 2\n"
                      "state s : 0..1\naction a : skip\n")
    assert (ir.params["X"], ir.params["Y"], ir.params["Z"]) == (7, 3, -4)
