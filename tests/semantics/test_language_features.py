"""The constructs of issue 14, each with its values checked by hand and its errors with their codes.

Functions (exp, log, pow, Poisson and binomial helpers), string parameters,
subset-indexed and element-valued tables, ``else`` in mappings, CSV headers
and sets loaded from CSV, labels, outcome families, successor rewards and
``discount 1`` without a clock.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mdpdsl
from mdpdsl import ir
from mdpdsl.fmt import format_model
from mdpdsl.lower import Lowering, compile_ir, iter_layers
from mdpdsl.parse import parse

HEAD = "mdp t\ndiscount 0.9\n"


def compile_text(body: str, **kw):
    return mdpdsl.compile(HEAD + body, **kw)


def error(body: str, **kw) -> mdpdsl.MdpdslError:
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile(HEAD + body, **kw)
    return exc.value


def only(body: str, **kw):
    diags = error(body, **kw).diagnostics
    assert len(diags) == 1, [str(d) for d in diags]
    return diags[0]


def const(expr: str):
    return mdpdsl.check(HEAD + f"const c = {expr}\nstate x : 0..1\naction a : skip\n").tables, \
        mdpdsl.check(HEAD + f"param c = {expr}\nstate x : 0..1\naction a : skip\n").params["c"]


# ---------------------------------------------------------------- functions


@pytest.mark.parametrize("expr, want", [
    ("exp(1)", math.e), ("log(10)", math.log(10)), ("pow(2, 10)", 1024), ("pow(2, -1)", 0.5), ("pow(9, 0.5)", 3.0),
    ("floor(2.7) + ceil(2.1)", 5), ("sqrt(16)", 4.0),
    ("poisson_pmf(2, 3)", math.exp(-3) * 9 / 2), ("poisson_pmf(-1, 3)", 0.0), ("poisson_pmf(0, 0)", 1.0),
    ("poisson_sf(0, 3)", 1.0), ("poisson_sf(-2, 3)", 1.0),
    ("poisson_sf(2, 3)", 1 - math.exp(-3) * (1 + 3)),
    ("binomial_pmf(2, 4, 0.5)", 6 / 16), ("binomial_pmf(5, 4, 0.5)", 0.0), ("binomial_pmf(0, 0, 0.3)", 1.0),
    ("binomial_sf(2, 4, 0.5)", 11 / 16), ("binomial_sf(0, 4, 0.5)", 1.0), ("binomial_sf(5, 4, 0.5)", 0.0),
    ("binomial_sf(4, 4, 1.0)", 1.0), ("binomial_pmf(0, 3, 0.0)", 1.0),
])
def test_builtin_values(expr, want):
    _tables, value = const(expr)
    assert value == pytest.approx(want, rel=1e-14, abs=1e-15)


def test_pmf_and_sf_are_consistent_over_a_range():
    # sum_{j<k} pmf(j) + sf(k) = 1 for every k: the tail puts the rest of the mass on the last value.
    m = compile_text("state k : 0..30\naction a : skip\n"
                     "reward p : (sum j in 0..30: if j < k then poisson_pmf(j, 4.5) else 0) + poisson_sf(k, 4.5)\n"
                     "reward b : (sum j in 0..30: if j < k then binomial_pmf(j, 12, 0.3) else 0) + binomial_sf(k, 12, 0.3)\n")
    np.testing.assert_allclose(m.reward_parts["p"][:, 0], 1.0, atol=1e-14)
    np.testing.assert_allclose(m.reward_parts["b"][:, 0], 1.0, atol=1e-14)


@pytest.mark.parametrize("expr, code, message", [
    ("log(0)", "E407", "logarithm of a number that is not positive"),
    ("exp(1000)", "E407", "exp overflows (its argument is above 709.783)"),
    ("poisson_pmf(1, -2)", "E407", "poisson_pmf: the Poisson rate must be >= 0"),
    ("binomial_sf(1, -1, 0.5)", "E407", "binomial_sf: the number of trials must be >= 0"),
    ("binomial_pmf(1, 3, 1.5)", "E407", "binomial_pmf: the success probability must be in [0, 1]"),
    ("poisson_pmf(1.5, 2)", "E300", "poisson_pmf(): 'k' must be an integer, not real"),
    ("binomial_pmf(1, 2.0, 0.5)", "E300", "binomial_pmf(): 'n' must be an integer, not real"),
    ("poisson_sf(1)", "E202", "poisson_sf() takes 2 arguments (k, lambda), got 1"),
    ("pow(2, true)", "E300", "pow(): 'b' must be a number, not bool"),
])
def test_builtin_errors_at_compile_time(expr, code, message):
    d = only(f"const c = {expr}\nstate x : 0..1\naction a : skip\n")
    assert (d.code, d.message) == (code, message)


def test_builtin_domain_error_in_a_state_names_the_state():
    d = only("state x : 0..4\naction a : x' = min(x + 1, 4)\nreward r : log(3 - x)\n")
    assert d.code == "E407" and d.message == "logarithm of a number that is not positive in reward 'r'"
    assert d.example_state == {"x": 3}
    d = only("state x : 0..4\naction a : x' = min(x + 1, 4)\nreward r : poisson_pmf(1, 2 - x)\n")
    assert d.example_state == {"x": 3} and "Poisson rate" in d.message
    # Guarded uses are fine, as for division.
    compile_text("state x : 0..4\naction a : x' = min(x + 1, 4)\nreward r : if x < 3 then log(3 - x) else 0\n")


def test_pow_is_the_power_operator():
    m = compile_text("state x : 0..3\naction a : x' = pow(x, 2) div 3\nreward r : pow(x, 2) + x ^ 2\n")
    assert m.R[:, 0].tolist() == [0, 2, 8, 18]
    assert [m.codec.state(int(j))["x"] for j in m.P.indices] == [0, 0, 1, 3]


# ---------------------------------------------------------------- strings


def test_string_parameters_compare_and_fill_paths(tmp_path):
    (tmp_path / "a_data.csv").write_text("v\n1\n2\n")
    (tmp_path / "b_data.csv").write_text("v\n10\n20\n")
    text = HEAD + ('param CASE = "a"\nconst v[1..2] = load "{CASE}_data.csv" column v\n'
                   "state x : 1..2\naction a : skip\nreward r : v[x] + (if CASE == \"b\" then 1000 else 0)\n"
                   "reward s : 1 when CASE != \"a\" and CASE in {\"b\", \"c\"}\n")
    a = mdpdsl.compile(text, base_dir=tmp_path)
    b = mdpdsl.compile(text, base_dir=tmp_path, params={"CASE": "b"})
    assert a.R[:, 0].tolist() == [1, 2] and b.R[:, 0].tolist() == [1011, 1021]
    assert a.params["CASE"] == "a" and b.params["CASE"] == "b"


@pytest.mark.parametrize("body, code, message", [
    ('param C = "x"\nstate s : 0..1\naction a : skip\nreward r : 1 when C < "y"\n', "E300", "cannot compare string < string"),
    ('param C = "x"\nstate s : 0..1\naction a : skip\nreward r : C + 1\n', "E300", "'+' needs numbers, not string"),
    ('const t[1..2] = ["a", "b"]\nstate s : 0..1\naction a : skip\n', "E300",
     "table 't' must hold numbers, bools or elements of an enumeration, not string"),
    ('state s : 0..1\naction a : skip\nreward r : 1 when (if s == 0 then "a" else "b") == "a"\n', "E300",
     "a string must be known when compiling (its 'if' may not depend on the state)"),
])
def test_string_errors(body, code, message):
    d = only(body)
    assert (d.code, d.message) == (code, message)


def test_string_override_must_be_text_in_the_api():
    d = only('param C = "x"\nstate s : 0..1\naction a : skip\n', params={"C": 3})
    assert d.code == "E501" and "not a valid string value" in d.message
    m = compile_text('param C = "x"\nstate s : 0..1\naction a : skip\n', params={"C": "3"})
    assert m.params["C"] == "3"


# ---------------------------------------------------------------- tables


SITES = "set sites = {base, crater, delta, ridge}\nset science = {crater, delta}\n"


def test_subset_indexed_tables():
    m = compile_text(SITES + "const value[science] = {crater: 30, delta: 50}\nconst odd[{1, 3, 5}] = [10, 30, 50]\n"
                     "state pos : sites\nstate n : 1..5\naction a : skip\n"
                     "reward v : value[pos] when pos in science\nreward o : odd[n] when n % 2 == 1\n"
                     "reward c : value[delta] - value[crater]\n")
    v = m.reward_parts["v"][:, 0].reshape(5, 4)  # pos fastest
    assert v[0].tolist() == [0, 30, 50, 0] and (v == v[0]).all()
    assert m.reward_parts["o"][:, 0].reshape(5, 4)[:, 0].tolist() == [10, 0, 30, 0, 50]
    assert (m.reward_parts["c"][:, 0] == 20).all()


def test_subset_index_errors():
    d = only(SITES + "const value[science] = {crater: 30, delta: 50}\nstate pos : sites\naction a : skip\nreward r : value[ridge]\n")
    assert d.code == "E406" and d.message == "index ridge is out of range for table 'value' (the elements of 'science')"
    d = only(SITES + "const value[science] = {crater: 30, delta: 50}\nstate pos : sites\naction a : skip\nreward r : value[pos]\n")
    assert d.code == "E406" and d.example_state == {"pos": "base"}
    d = only(SITES + "const value[science] = {crater: 30, base: 50}\nstate pos : sites\naction a : skip\n")
    assert d.code == "E504" and d.message == "'base' is not an element of 'science'"
    d = only(SITES + "const value[science] = {crater: 30}\nstate pos : sites\naction a : skip\n")
    assert d.code == "E504" and d.message == "'value' has no entry for delta"
    d = only("set S = {a, b}\nconst t[S] = [1, 2]\nstate x : 0..1\naction go : skip\nreward r : t[1]\n")
    assert d.code == "E300" and d.message == "table 't' is indexed by elements of 'S', not int"


def test_element_valued_tables_are_usable_wherever_an_element_is():
    m = compile_text(SITES + "set targets = {rock, fan}\n"
                     "const site_of[targets] = {rock: crater, fan: delta}\n"
                     "const next[s in sites] = if s == ridge then base else ridge\n"
                     "const order[1..2] = [delta, crater]\n"
                     "const dist[sites, sites] = [[0, 5, 6, 5], [5, 0, 5, 3], [6, 5, 0, 8], [5, 3, 8, 0]]\n"
                     "const bonus[science] = {crater: 1, delta: 2}\n"
                     "state pos : sites\nstate seen[s in sites] : bool\n"
                     "action go[k in targets] : pos' = site_of[k], seen[site_of[k]]' = true\n"
                     "action hop : pos' = next[pos]\naction first : pos' = order[1]\n"
                     "reward near[k in targets] : -dist[pos, site_of[k]] on go[k]\n"
                     "reward at[k in targets] : 1 when pos == site_of[k] and seen[site_of[k]]\n"
                     "reward b : bonus[site_of[fan]]\n")
    mir = m.ir
    assert mir.tables["site_of"].ty == ir.enum_ty("sites") and mir.tables["site_of"].array.tolist() == [1, 2]
    assert mir.tables["next"].array.tolist() == [3, 3, 3, 0] and mir.tables["order"].array.tolist() == [2, 1]
    start = m.state_index({"pos": "base", **{f"seen[{s}]": False for s in ("base", "crater", "delta", "ridge")}})
    def successor(action):
        return m.codec.state(int(np.flatnonzero(m.transition(action).toarray()[start])[0]))

    succ = successor("go[fan]")
    assert succ["pos"] == "delta" and succ["seen[delta]"] and not succ["seen[crater]"]
    assert m.R[start, m.action_index("go[rock]")] == -5 + 2
    assert successor("hop")["pos"] == "ridge" and successor("first")["pos"] == "delta"


def test_mapping_default_entry():
    m = compile_text(SITES + "const hazard[sites] = {ridge: 0.2, else: 0}\nconst grid[1..2, 1..3] = {(1, 2): 5, else: -1}\n"
                     "state pos : sites\naction a : skip\nreward h : hazard[pos]\nreward g : grid[2, 3] + grid[1, 2]\n")
    assert m.ir.tables["hazard"].array.tolist() == [0, 0, 0, 0.2]
    assert m.ir.tables["grid"].array.tolist() == [[-1, 5, -1], [-1, -1, -1]]
    d = only(SITES + "const h[sites] = {else: 1, ridge: 2, else: 3}\nstate pos : sites\naction a : skip\n")
    assert d.code == "E504" and d.message == "'h' has two 'else' entries"
    # A full mapping may still have a default; the entries win.
    m = compile_text("set S = {a, b}\nconst t[S] = {a: 1, b: 2, else: 9}\nstate x : S\naction go : skip\nreward r : t[x]\n")
    assert m.R[:, 0].tolist() == [1, 2]


def test_two_dimensional_csv_header_names_the_columns(tmp_path):
    (tmp_path / "d.csv").write_text("base,crater,delta,ridge\n0,1,2,3\n1,0,4,5\n2,4,0,6\n3,5,6,0\n")
    (tmp_path / "swapped.csv").write_text("base,delta,crater,ridge\n0,1,2,3\n1,0,4,5\n2,4,0,6\n3,5,6,0\n")
    (tmp_path / "numbers.csv").write_text("c1,c2,c3,c4\n0,1,2,3\n1,0,4,5\n2,4,0,6\n3,5,6,0\n")
    ok = mdpdsl.check(HEAD + SITES + 'const d[sites, sites] = load "d.csv"\nconst n[1..4, 1..4] = load "numbers.csv"\n'
                      "state p : sites\naction a : skip\n", base_dir=tmp_path)
    assert ok.tables["d"].array[1, 2] == 4 and ok.tables["n"].array[3, 3] == 0
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.check(HEAD + SITES + 'const d[sites, sites] = load "swapped.csv"\nstate p : sites\naction a : skip\n',
                     base_dir=tmp_path)
    d = exc.value.diagnostics[0]
    assert d.code == "E503" and d.message == ("the header of swapped.csv does not match the elements of 'sites': "
                                              "column 2 is 'delta', expected 'crater'")
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.check(HEAD + SITES + 'const d[sites, sites] = load "numbers.csv"\nstate p : sites\naction a : skip\n',
                     base_dir=tmp_path)
    assert "column 1 is 'c1', expected 'base'" in exc.value.diagnostics[0].message


def test_csv_columns_of_element_names(tmp_path):
    (tmp_path / "t.csv").write_text("target,site,other\nrock,crater,x\nfan,delta,ridge\n")
    mir = mdpdsl.check(HEAD + SITES + "set targets = {rock, fan}\n"
                       'const site_of[targets] = load "t.csv" column site\nstate p : sites\naction a : skip\n', base_dir=tmp_path)
    assert mir.tables["site_of"].ty == ir.enum_ty("sites") and mir.tables["site_of"].array.tolist() == [1, 2]
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.check(HEAD + SITES + "set targets = {rock, fan}\n"
                     'const o[targets] = load "t.csv" column other\nstate p : sites\naction a : skip\n', base_dir=tmp_path)
    d = exc.value.diagnostics[0]
    assert d.code == "E503" and d.message == "t.csv, row 2: 'x' is neither a number nor an element of an enumeration"


def test_sets_loaded_from_a_csv_column(tmp_path):
    (tmp_path / "s.csv").write_text("name,id,sci\nbase,3,\ncrater,1,crater\ndelta,7,delta\n")
    (tmp_path / "sci.csv").write_text("site\ncrater\ndelta\n")
    mir = mdpdsl.check(HEAD + 'set sites = load "s.csv" column name\nset ids = load "s.csv" column id\n'
                       'set sci = load "sci.csv" column site\nset two = load "s.csv" column name rows 1..2\n'
                       "state p : sites\naction a : skip\nreward r : 1 when 7 in ids\n", base_dir=tmp_path)
    sites, ids, sci, two = (mir.sets[n] for n in ("sites", "ids", "sci", "two"))
    assert sites.kind == "enum" and sites.elements == ["base", "crater", "delta"]
    assert ids.kind == "values" and ids.elements == [3, 1, 7]
    assert sci.kind == "values" and sci.elem_ty == ir.enum_ty("sites") and sci.elements == [1, 2]  # a subset
    assert two.kind == "values" and two.elements == [0, 1]
    assert set(mir.data_files) == {"s.csv", "sci.csv"}


@pytest.mark.parametrize("csv, decl, code, message", [
    ("name\nbase\n1x\n", 'set s = load "f.csv" column name', "E503",
     "f.csv, column 'name': '1x' cannot be an element of 's': it is not a name (letters, digits and '_', not starting with a digit)"),
    ("name\nbase\nwhen\n", 'set s = load "f.csv" column name', "E503",
     "f.csv, column 'name': 'when' cannot be an element of 's': it is a reserved word"),
    ("name\na\nb\na\n", 'set s = load "f.csv" column name', "E503", "f.csv: 'a' appears twice in column 'name'"),
    ("name\na\n", 'set s = load "f.csv"', "E503",
     "set 's' needs the column that holds its elements, e.g. load \"f.csv\" column name"),
    ("name\na\n", 'set s = load "f.csv" column nme', "E503", "f.csv has no column 'nme'"),
    ("name\nN\n", 'param N = 2\nset s = load "f.csv" column name', "E201", "'N' is declared twice"),
    ("name\n", 'set s = load "f.csv" column name', "E411", "set 's' is empty: f.csv has no rows in column 'name'"),
])
def test_loaded_set_errors(tmp_path, csv, decl, code, message):
    (tmp_path / "f.csv").write_text(csv)
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.check(HEAD + decl + "\nstate x : 0..1\naction a : skip\n", base_dir=tmp_path)
    d = exc.value.diagnostics[0]
    assert (d.code, d.message) == (code, message)


# ---------------------------------------------------------------- labels


def test_labels_and_label_families():
    m = compile_text("set S = {a, b}\nstate x : 0..3\nstate v[k in S] : bool\naction go : x' = min(x + 1, 3)\n"
                     "label high = x >= 2\nlabel seen[k in S] = v[k] and x > 0\n")
    assert list(m.labels) == ["high", "seen[a]", "seen[b]"]
    assert np.flatnonzero(m.labels["high"]).tolist() == [2, 3, 6, 7, 10, 11, 14, 15]
    assert np.flatnonzero(m.labels["seen[b]"]).tolist() == [9, 10, 11, 13, 14, 15]
    r = compile_text("set S = {a, b}\nstate x : 0..3 init 0\nstate v[k in S] : bool\naction go : x' = min(x + 1, 3)\n"
                     "label high = x >= 2\nlabel seen[k in S] = v[k] and x > 0\n", reachable=True)
    assert r.n_states == 4 and r.labels["high"].tolist() == [False, False, True, True]


@pytest.mark.parametrize("decl, code, message", [
    ("label terminal = x > 1", "E201", "a label cannot be named 'terminal': 'terminal' is a label every export writes itself"),
    ("label goal_a = x > 1", "E201",
     "a label cannot be named 'goal_a': 'goal_a' is reserved: the exports label the goal of each target goal_<target>"),
    ("label h = x > 1\nlabel h = x > 2", "E201", "label 'h' is declared twice"),
    ("label h = x + 1", "E300", "label 'h' must be a bool, not int"),
    ("label h = x' > 1", "E206", "x' (a value after the step) can only be read in a reward"),
])
def test_label_errors(decl, code, message):
    d = only(f"state x : 0..3\naction go : x' = min(x + 1, 3)\n{decl}\n")
    assert (d.code, d.message) == (code, message)


def test_a_label_may_share_a_name_with_a_state_component():
    m = compile_text("state x : 0..3\naction go : x' = min(x + 1, 3)\nlabel x = x == 3\n")
    assert m.labels["x"].tolist() == [False, False, False, True]


def test_a_fault_in_a_label_names_the_state():
    d = only("state x : 0..3\naction go : x' = min(x + 1, 3)\nlabel h = 6 / (x - 2) > 1\n")
    assert d.code == "E405" and d.message == "division by zero in label 'h'" and d.example_state == {"x": 2}


# ---------------------------------------------------------------- outcome families


def test_outcome_family_probabilities_and_merged_successors():
    m = compile_text("param M = 3\nconst pr[r in 0..M] = [0.1, 0.2, 0.3, 0.4]\nstate n : 0..M init M\n"
                     "action rent : for r in 0..M: pr[r] : n' = max(n - r, 0)\n")
    P = m.transition("rent").toarray()
    # From n = 1: r = 0 keeps it (0.1), r = 1..3 all empty it (0.9, merged into one entry).
    np.testing.assert_allclose(P[1], [0.9, 0.1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(P[3], [0.4, 0.3, 0.2, 0.1], atol=1e-15)
    assert m.P.nnz == 1 + 2 + 3 + 4


def test_outcome_family_with_several_variables_and_ordinary_outcomes():
    m = compile_text("state x : 0..4\n"
                     "action a : 0.5 : x' = 0 | for r in 0..1, q in {1, 2}: 0.125 : x' = min(x + r + q, 4)\n")
    P = m.transition("a").toarray()
    np.testing.assert_allclose(P[0], [0.5, 0.125, 0.25, 0.125, 0], atol=1e-15)
    np.testing.assert_allclose(P[3], [0.5, 0, 0, 0, 0.5], atol=1e-15)
    mir = m.ir
    (fam,) = [o for o in mir.actions[0].outcomes if o.family is not None]
    assert fam.family.shape == (2, 2) and fam.count == 4 and ir.outcome_slots(mir.actions[0]) == 5


def test_outcome_family_over_an_enumeration_with_a_member_update():
    # The member to update depends on the family variable: the family is resolved member by member.
    m = compile_text("set S = {a, b, c}\nstate v[k in S] : bool\naction mark : for k in S: 1 / 3 : v[k]' = true\n")
    outcomes = m.ir.actions[0].outcomes
    assert len(outcomes) == 3 and all(o.family is None for o in outcomes)
    row = m.transition("mark")[0]
    assert row.nnz == 3 and abs(row.data - 1 / 3).max() < 1e-15


def test_outcome_family_errors_name_the_state_and_the_member():
    d = only("state x : 0..3\naction a : for r in 0..3: 0.25 : x' = x + r\n")
    assert d.code == "E400" and d.message == "action 'a' sets 'x' to 4, outside its domain 0..3"
    assert d.example_state == {"x": 1}
    d = only("state x : 0..3\naction a : for r in 0..2: 0.3 + 0.01 * x : x' = min(x + r, 3)\n")
    assert d.code == "E401" and d.example_state == {"x": 0} and "sum to 0.9" in d.message
    d = only("state x : 0..3\naction a : for r in 0..1: 0.5 + 0.2 * (r - x) : x' = r\n")
    assert d.code == "E402" and d.example_state == {"x": 3} and "is -0.1" in d.message
    d = only("state x : 0..3\naction a : for r in 0..3: 0.2 : x' = r\n")
    assert d.code == "E401" and "sum to 0.8" in d.message and d.example_state is None  # constant: found by the resolver
    d = only("state x : 0..3\naction a : for r in 0..3: 0.25 : x' = 3 div (r - x + 3)\n")
    assert d.code == "E405" and d.example_state == {"x": 3}


@pytest.mark.parametrize("body, code, message", [
    ("action a : for r in 0..1, r in 0..1: 0.25 : x' = r\n", "E201", "'r' is bound twice in one outcome family"),
    ("action a : for r in {}: 1 : x' = 0\n", "E411", "the outcome family ranges over an empty set ('r')"),
    ("action a : for r in 0..1: 0.5 : x' = r + 0.5\n", "E300", "cannot assign real to 'x' (domain 0..3)"),
    ("action a : for r in 0..1: true : x' = r\n", "E300", "a probability must be a number, not bool"),
])
def test_outcome_family_resolve_errors(body, code, message):
    d = only("state x : 0..3\n" + body)
    assert (d.code, d.message) == (code, message)


def test_outcome_families_in_every_build():
    text = (HEAD + "state t : 0..3 clock init 0\nstate x : 0..4 init 0\n"
            "action a when t < 3 : for r in 0..2: 1 / 3 : x' = min(x + r, 4), t' = t + 1\n"
            "reward got : x' when true\nterminal when t == 3\n")
    full = mdpdsl.compile(text)
    reach = mdpdsl.compile(text, reachable=True)
    layers = list(iter_layers(mdpdsl.check(text)))
    import scipy.sparse as sp

    assert (sp.vstack([lay.P for lay in layers]) != full.P).nnz == 0
    for i, code in enumerate(reach.codec.codes):
        np.testing.assert_allclose(reach.R[i], full.R[code], atol=1e-15)
    # Expected successor x after one step from x = 0: (0 + 1 + 2) / 3 = 1.
    assert full.R[full.state_index({"t": 0, "x": 0}), 0] == pytest.approx(1.0, abs=1e-15)


def test_a_large_family_is_evaluated_at_once_and_counted_in_the_block_size():
    mir = mdpdsl.check(HEAD + "state x : 0..440\nconst p[k in 0..440] = 1 / 441\n"
                       "action a : for k in 0..440: p[k] : x' = k\n")
    low = Lowering(mir)
    assert low.max_outcomes == 441
    m = compile_ir(mir)
    assert m.n_transitions == 441 * 441 and abs(m.P.sum(axis=1) - 1).max() < 1e-12


# ---------------------------------------------------------------- successor rewards


def test_successor_reward_is_the_expectation_over_outcomes():
    m = compile_text("state x : 0..3\nstate done : bool\n"
                     "action a : 0.25 : x' = min(x + 1, 3) | 0.75 : x' = max(x - 1, 0), done' = true\n"
                     "reward r : 10 * x' - x\nreward d : 1 when done' and not done\n")
    for i in range(m.n_states):
        s = m.codec.state(i)
        up, down = min(s["x"] + 1, 3), max(s["x"] - 1, 0)
        assert m.reward_parts["r"][i, 0] == pytest.approx(0.25 * (10 * up - s["x"]) + 0.75 * (10 * down - s["x"]), abs=1e-12)
        assert m.reward_parts["d"][i, 0] == pytest.approx(0.0 if s["done"] else 0.75, abs=1e-15)


def test_successor_reads_of_family_members():
    m = compile_text("set S = {a, b}\nstate pos : S\nstate v[k in S] : bool\n"
                     "action mark : (for k in S: v[k]' = v[k] or pos == k)\n"
                     "action both : for k in S: 0.5 : pos' = k\n"
                     "reward new[k in S] : 1 when v[k]' and not v[k] on mark\n"
                     "reward here : 2 when v[pos]' on mark\n"
                     "reward moved : 1 when pos' != pos on both\n")
    s = m.state_index({"pos": "b", "v[a]": False, "v[b]": False})
    a_mark, a_both = m.action_index("mark"), m.action_index("both")
    assert m.reward_parts["new[b]"][s, a_mark] == 1 and m.reward_parts["new[a]"][s, a_mark] == 0
    assert m.reward_parts["here"][s, a_mark] == 2
    assert m.reward_parts["moved"][s, a_both] == 0.5


def test_successor_reward_faults_only_where_the_outcome_happens():
    m = compile_text("state x : 0..3\naction a : 0.5 : x' = 0 | 0.5 : x' = 1\n"
                     "reward r : if x' == 0 then 0 else 1 / x'\n")
    assert (m.R[:, 0] == 0.5).all()
    d = only("state x : 0..3\naction a when x > 0 : 0.5 : x' = 0 | 0.5 : x' = x\nreward r : 1 / x'\nterminal when x == 0\n")
    assert d.code == "E405" and d.message == "division by zero in reward 'r'" and d.example_state == {"x": 1}


@pytest.mark.parametrize("body, message", [
    ("action a when x' > 0 : skip\n", "x' (a value after the step) can only be read in a reward"),
    ("action a : x' = x'\n", "x' (a value after the step) can only be read in a reward"),
    ("action a : skip\nterminal when x' == 1\n", "x' (a value after the step) can only be read in a reward"),
    ("param N = 1\naction a : skip\nreward r : N'\n", "'N' is a parameter; only state components have a value after the step"),
])
def test_successor_reads_outside_rewards(body, message):
    d = only("state x : 0..3\n" + body)
    assert (d.code, d.message) == ("E206", message)


# ---------------------------------------------------------------- discount 1 without a clock


def test_discount_one_is_accepted_when_every_policy_ends():
    m = mdpdsl.compile("mdp walk\ndiscount 1\nstate x : 0..4 init 2\n"
                       "action step when x > 0 and x < 4 : 0.5 : x' = x - 1 | 0.5 : x' = x + 1\n"
                       "reward r : 1\nterminal when x == 0 or x == 4\n")
    from mdpdsl.solvers import solve

    V = solve(m, backend="pi").values
    assert V[2] == pytest.approx(4.0, abs=1e-12) and V[1] == pytest.approx(3.0, abs=1e-12)  # expected steps to exit


def test_discount_one_names_an_end_component_and_its_actions():
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile("mdp walk\ndiscount 1\nstate x : 0..4 init 2\n"
                       "action step when x > 0 and x < 4 : 0.5 : x' = x - 1 | 0.5 : x' = x + 1\n"
                       "action wait when x == 3 : 0.5 : x' = 3 | 0.5 : x' = 2\n"
                       "action hold when x == 2 or x == 3 : x' = 3\n"
                       "terminal when x == 0 or x == 4\n")
    d = exc.value.diagnostics[0]
    assert d.code == "E409" and d.example_state == {"x": 2}
    assert d.notes == ("action 'hold' of this state never leaves a set of 2 non-terminal states; "
                       "a policy that keeps choosing such actions never ends the run",)
    # 'step' from 3 can reach the terminal 4: it is not in the component.
    from mdpdsl.lower.checks import end_component_actions

    m = mdpdsl.compile("mdp walk\ndiscount 0.9\nstate x : 0..4 init 2\n"
                       "action step when x > 0 and x < 4 : 0.5 : x' = x - 1 | 0.5 : x' = x + 1\n"
                       "action wait when x == 3 : 0.5 : x' = 3 | 0.5 : x' = 2\n"
                       "action hold when x == 2 or x == 3 : x' = 3\n"
                       "terminal when x == 0 or x == 4\n")
    staying = end_component_actions(m)
    assert {(int(s), m.action_names[a]) for s, a in zip(*np.nonzero(staying), strict=True)} == {(2, "hold"), (3, "hold"), (3, "wait")}


# ---------------------------------------------------------------- fmt keeps the meaning


FMT_CASES = [
    "param CASE = \"a\"\nset S = {a, b}\nconst t[S] = {a: 1, else: 2}\nstate x : 0..3\nstate v[k in S] : bool\n"
    "action go : for r in 0..1, q in S: 0.25 : x' = min(x + r, 3), v[a]' = true\n"
    "action f : for k in S: v[k]' = true, x' = 0\n"
    "action g : 0.5 : x' = 1 | for r in 0..1: 0.25 : x' = r\n"
    "reward r : t[a] * x' + (if v[b]' then 1 else 0) when CASE == \"a\" and exp(1) > log(2)\n"
    "label hi[k in S] = v[k] and x > pow(1, 2)\n",
]


@pytest.mark.parametrize("text", FMT_CASES)
def test_fmt_round_trip_keeps_the_meaning(text):
    once = format_model(parse(HEAD + text))
    assert format_model(parse(once)) == once
    a, b = mdpdsl.compile(HEAD + text), mdpdsl.compile(once)
    assert (a.P != b.P).nnz == 0 and np.array_equal(a.R, b.R) and list(a.labels) == list(b.labels)
    for name in a.labels:
        assert np.array_equal(a.labels[name], b.labels[name])


def test_the_family_benchmark_model_compiles():
    """bench/family_441.mdp (bench/family_bench.py times it): a 441-outcome family on 441 states x 6 actions."""
    from support.paths import ROOT

    m = mdpdsl.compile_file(f"{ROOT}/bench/family_441.mdp")
    assert (m.n_states, m.n_actions, m.n_transitions) == (441, 6, 441 * 441 * 6)
    assert abs(m.P.sum(axis=1) - 1).max() < 1e-12

    def step(d, i):
        return math.comb(20, i) * (d / 7) ** i * (1 - d / 7) ** (20 - i)

    s = m.state_index({"x": 3, "y": 17})
    row = m.transition("push[2]").toarray()[s]
    to = m.state_index({"x": (3 + 5) % 21, "y": (17 + 9) % 21})
    assert row[to] == pytest.approx(step(2, 5) * step(5, 9), rel=1e-12)
    # The successor reward pays where the push wraps to (0, 0): i = 18, j = 4.
    assert m.R[s, m.action_index("push[2]")] == pytest.approx(step(2, 18) * step(5, 4), rel=1e-12)


def test_a_csv_with_a_header_and_no_rows_is_an_error(tmp_path):
    # Used to end in an internal error (an IndexError) when a column was picked.
    (tmp_path / "h.csv").write_text("x,y\n")
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.check(HEAD + 'const a[1..2] = load "h.csv" column x\nstate s : 0..1\naction go : skip\n', base_dir=tmp_path)
    d = exc.value.diagnostics[0]
    assert d.code == "E503" and d.message == "h.csv has a header row but no data rows"
