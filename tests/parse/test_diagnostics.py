"""Wording of syntax errors, and regressions for crashes and bad messages found while fuzzing.

The full rendered text of many diagnostics is pinned by the golden tests
(``test_golden.py``); these tests pin individual properties cheaply, in-process.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from support.paths import GOLDEN

import mdpdsl
from mdpdsl import MdpdslError
from mdpdsl.parse import parse

HEAD = "mdp m\ndiscount 0.9\n"


def error_of(text: str, **kw) -> MdpdslError:
    with pytest.raises(MdpdslError) as info:
        mdpdsl.compile(text, **kw)
    return info.value


def only(text: str, **kw):
    exc = error_of(text, **kw)
    assert len(exc.diagnostics) == 1, str(exc)
    return exc.diagnostics[0]


# ---------------------------------------------------------------- syntax errors


def test_end_of_file_inside_an_expression_asks_for_an_expression():
    d = only(HEAD + "state x : 0..3\naction a : x' = x +\n")
    assert d.code == "E101"
    assert d.message == "unexpected end of file; expected an expression"
    assert d.hint == "the file ended in the middle of an expression"
    assert "declaration" not in d.message


def test_end_of_file_with_an_open_bracket_points_at_it():
    d = only(HEAD + "state x : 0..3\naction a : x' = min(x + 1, 3\n")
    assert d.code == "E101"
    assert d.message == "unexpected end of file; expected ')' or ','"
    assert d.hint == "the '(' on line 4, column 20 is never closed"


def test_expected_lists_are_exact_not_lalr_lookaheads():
    # lark's own list here also names '}', '|', ']' and a name, none of which could follow.
    d = only(HEAD + "state x : 0..3\naction a when x = 1 : x' = 0\n")
    assert d.message == "unexpected '='; expected '(', ':', '[' or an operator"
    assert "==" in d.hint


def test_misspelled_declaration_keyword():
    d = only(HEAD + "state x : 0..3\nactoin a : x' = 0\n")
    assert d.hint == "'actoin' is not a keyword; did you mean 'action'?"
    d = only("mdp m\ndiscont 0.9\n")
    assert d.hint == "'discont' is not a keyword; did you mean 'discount'?"


@pytest.mark.parametrize("text, hint", [
    ("state x 0..3\n", "write ':' after the component name, as in 'state x : 1..10'"),
    ("state x : 0..3\naction a x' = 1\n", "write ':' between the action's name (or guard) and its outcomes"),
    ("state x : 0..3\nreward r 1\n", "write ':' between the reward's name and its value"),
    ("state x : 0..3\naction a : x' = 1 x' = 2\n", "separate the updates of an outcome with ','"),
    ("state x : 0..3\naction a : 0.5 : x' = 1 | 0.5 x' = 2\n", "write ':' between an outcome's probability and its updates"),
    ("state x : 0..3\naction a : x = 1\n", "updates name the next value with a prime"),
    ("state x : 0..3\naction a when x > 1 && x < 3 : x' = 0\n", "use 'and' instead of '&&'"),
    ("state x : 0..3;\n", "declarations need no ';'"),
])
def test_syntax_hints(text, hint):
    d = only(HEAD + text)
    assert d.code in ("E100", "E101", "E102")
    assert d.hint is not None and d.hint.startswith(hint), d.hint


def test_missing_header():
    d = only("discount 0.9\n")
    assert d.message == "unexpected keyword 'discount'; expected 'mdp'"
    assert d.hint == "a model starts with its header, e.g. 'mdp rover'"


def test_internal_terminal_names_never_leak():
    d = only(HEAD + "param X = 1 < 2 == true\nstate s : 0..1\naction a : skip\n")
    assert d.message == ("unexpected '=='; expected an operator, a declaration (param, set, const, formula, state, "
                         "action, reward, terminal, ...) or the end of the file")
    assert "_init_when" not in d.message.lower() and "__anon" not in d.message.lower()


def test_state_modifiers_list_tags_by_name():
    d = only(HEAD + "state x : 0..3 )\n")
    assert "'clock', 'init', a tag (telemetry or tracking)" in d.message


# ---------------------------------------------------------------- grammar regressions


def test_init_when_may_follow_a_state_declaration():
    # 'init' used to be taken as a second init modifier of the state (value 'when').
    m = mdpdsl.compile(HEAD + "state x : 1..3 init 1..3\nstate y : 1..3\ninit when x != y\naction a : skip\n")
    states = [m.codec.state(int(i)) for i in m.init_index]
    assert len(states) == 6 and all(s["x"] != s["y"] for s in states)


# ---------------------------------------------------------------- resolve regressions


def test_failed_family_member_does_not_crash_its_uses():
    # Used to raise IndexError when the family was indexed in an update.
    exc = error_of(HEAD + "set K = 1..2\nstate v[k in K] : 13 tracking\n"
                   "action a : (for k in K: v[k]' = true)\nreward r : 1 when v[1]\n")
    codes = [d.code for d in exc.diagnostics]
    assert codes == ["E204"], str(exc)  # reported once, not once per member, and no follow-on errors


def test_failed_declaration_causes_no_follow_on_errors():
    d = only(HEAD + "param N = 3\nstate x : 1..N\naction a : x' = 1\n", params={"N": 0})
    assert d.code == "E411" and d.message == "empty range 1..0"
    d = only(HEAD + "set S = 1..0\nstate v[k in S] : bool\naction a : skip\nreward r : sum k in S: 1\n")
    assert d.code == "E411"


@pytest.mark.parametrize("text, params", [
    (HEAD + "param N = 99999999999999999999999\nstate x : 0..1\naction a : skip\n", {}),
    (HEAD + "param N = 3\nstate x : 0..1\naction a : skip\n", {"N": "99999999999999999999999"}),
    (HEAD + "param N = 3\nstate x : 0..1\naction a : skip\n", {"N": 10 ** 30}),
])
def test_integers_beyond_64_bits_are_errors(text, params):
    d = only(text, params=params)  # used to raise OverflowError
    assert d.code in ("E407", "E501")


def test_huge_ranges_are_refused_before_they_are_built():
    d = only(HEAD + "state x : 1..999999999999\naction a : skip\n")
    assert d.code == "E600" and "too large" in d.message
    d = only(HEAD + "state x : 0..1\naction a : skip\nreward r : sum k in 1..9000000: k\n")
    assert d.code == "E600" and "9,000,000" in d.message


def test_inline_enum_domain_init_and_element_sets():
    m = mdpdsl.compile(HEAD + "set targets = {a, b, c}\nset inner = {a, c}\n"
                       "state mode : {idle, busy} init busy\nstate seen[k in inner] : bool\n"
                       "action go : (for k in inner: seen[k]' = true)\n")
    assert [c.name for c in m.ir.components] == ["mode", "seen[a]", "seen[c]"]
    assert {m.codec.state(int(i))["mode"] for i in m.init_index} == {"busy"}


def test_bad_npy_files_are_errors(tmp_path):
    (tmp_path / "empty.npy").write_bytes(b"")
    (tmp_path / "text.npy").write_text("not numpy\n")
    np.save(tmp_path / "three.npy", np.array([1.0, 2.0, 3.0]))
    for name in ("empty.npy", "text.npy"):
        d = only(HEAD + f'const v[1..3] = load "{name}"\nstate x : 0..1\naction a : skip\n', base_dir=tmp_path)
        assert d.code == "E503" and name in d.message  # the empty file used to raise EOFError
    d = only(HEAD + 'const v[1..2] = load "three.npy"\nstate x : 0..1\naction a : skip\n', base_dir=tmp_path)
    assert d.code == "E503"
    assert d.message == "three.npy gives 3 value(s), but 'v' needs 2, one per element of its index set"
    assert d.hint == "take the first 2 rows with 'rows 1..2'"


def test_missing_data_file_names_the_interpolated_path(tmp_path):
    d = only(HEAD + 'param K = 4\nconst v[1..2] = load "case{K}.csv"\nstate x : 0..1\naction a : skip\n', base_dir=tmp_path)
    assert d.code == "E502" and d.message == "data file not found: case4.csv"
    assert "the path is 'case{K}.csv' with its parameters filled in" in d.notes


def test_no_available_action_names_the_guards():
    d = only(HEAD + "state x : 0..3\naction up when x < 3 : x' = x + 1\naction down when x > 3 : x' = x - 1\n")
    assert d.code == "E403" and d.example_state == {"x": 3}
    assert d.notes == ("the guard of every action is false here: 'up' (line 4), 'down' (line 5)",)


def test_updating_a_parameter_says_parameter():
    exc = error_of(HEAD + "param N = 3\nstate x : 0..3\naction a : N' = 1\n")
    assert "'N' is a parameter, not a state component" in str(exc)


# ---------------------------------------------------------------- the CLI end to end


def test_cli_reports_fuzz_regressions_without_traceback(tmp_path):
    bad = tmp_path / "bad.mdp"
    bad.write_text(HEAD + "param N = 99999999999999999999999\nset K = 1..2\nstate v[k in K] : 13 tracking\n"
                   "action a : (for k in K: v[k]' = true)\n")
    proc = subprocess.run([sys.executable, "-m", "mdpdsl", "check", bad.name], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert proc.stderr.startswith("bad.mdp:3:11: error[E407]: integer 99999999999999999999999 is too large")
    assert "bad.mdp:5:19: error[E204]" in proc.stderr


def test_comment_markers_inside_paths_are_not_comments():
    m = parse(HEAD + 'const v[1..2] = load "data/#1//x.csv"  // real comment\n', "m.mdp")
    assert m.items[1].value.path == "data/#1//x.csv"


def test_probability_sum_message_shows_enough_digits():
    d = only(HEAD + "state x : 0..3\naction a : 0.5 + 1e-8 : skip | 0.5 : x' = 0\n")
    assert d.code == "E401"
    assert d.message == "the probabilities of action 'a' sum to 1.00000001, not 1"  # was "sum to 1, not 1"
    # within the tolerance (1e-9) it is accepted
    mdpdsl.compile(HEAD + "state x : 0..3\naction a : 0.5 + 1e-10 : skip | 0.5 : x' = 0\n")


def test_family_with_an_inline_enumeration():
    # The second member used to be rejected: its elements were already declared by the first.
    m = mdpdsl.compile(HEAD + "state m[k in 1..2] : {on, off}\naction flip : (for k in 1..2: m[k]' = if m[k] == on then off else on)\n")
    assert [c.domain_text() for c in m.ir.components] == ["{on, off}", "{on, off}"] and m.n_states == 4


def test_reusing_inline_enumeration_elements_explains_why():
    d = only(HEAD + "state a : {idle, busy}\nstate b : {idle, busy}\naction x : skip\n")
    assert d.code == "E201"
    assert d.message == "'idle' is already an element of 'a'; an inline {...} domain declares new elements"
    assert d.hint == "declare the set once, e.g. 'set modes = {idle, busy}', and write 'state a : modes' and 'state b : modes'"
    d = only(HEAD + "set modes = {idle, busy}\nstate b : {idle, busy}\naction x : skip\n")
    assert d.hint == "use the set: 'state b : modes'"


def test_check_json_carries_location_and_example_state(capsys):
    from mdpdsl.cli import main as cli_main
    golden = GOLDEN
    assert cli_main(["check", "--json", str(golden / "update_out_of_domain.mdp")]) == 1
    out, err = capsys.readouterr()
    assert err == ""
    import json
    report = json.loads(out)
    assert report["ok"] is False
    (d,) = report["diagnostics"]
    assert (d["code"], d["line"], d["column"], d["end_column"]) == ("E400", 6, 21, 26)
    assert d["example_state"] == {"x": 10, "charged": False}
    assert d["hint"].startswith("clip the update")


def test_byte_order_mark_and_non_ascii_names():
    mdpdsl.compile("\ufeff" + HEAD + "state x : 0..1\naction a : skip\n")  # was E102 at 1:1
    d = only(HEAD + "state café : 0..1\naction a : skip\n")
    assert d.code == "E102" and d.hint == "names use ASCII letters, digits and '_' only"


@pytest.mark.parametrize("text, after, where", [
    ("state done : bool init\nstate x : 0..3\naction a : x' = 0\n", "init", (3, 23)),
    ("state x : 0..3 init 0\nformula f =\naction a : x' = 0\n", "=", (4, 12)),
    ("state x : 0..3 init 0\nreward r : 1 when  // no guard\n\naction a : x' = 0\n", "when", (4, 18)),
    ("state x : 0..3 init 0\naction a : x' = 1 +\naction b : x' = 0\n", "+", (4, 20)),
    ("state x : 0..3 init 0\naction a : x' = 1 |\nreward r : 1\n", "|", (4, 20)),
])
def test_missing_value_is_reported_where_it_is_missing(text, after, where):
    d = only(HEAD + text)
    assert d.code == "E103" and d.message == f"expected a value after '{after}'"
    assert (d.span.line, d.span.column) == where
    assert "starts the next declaration" in d.hint


def test_other_errors_after_a_new_declaration_are_not_missing_values():
    d = only(HEAD + "state x : 0..3 init 0\nstate y 0..2\n")
    assert d.code == "E100" and d.span.line == 4  # the second declaration's own mistake


def test_a_diagnostic_on_a_two_megabyte_line_shows_a_clipped_excerpt():
    from mdpdsl.errors import LINE_LIMIT, Diagnostic, Span, render

    line = "reward r : " + " " * 1_000_000 + "x + nope + x" + " " * 500_000 + "// " + "#" * 500_000
    text = "mdp m\ndiscount 0.9\nstate x : 0..3\naction a : skip\n" + line + "\n"
    with pytest.raises(MdpdslError) as info:
        mdpdsl.check(text)
    rendered = str(info.value)
    head, _bar, src, caret, *_ = rendered.splitlines()
    assert head.startswith("<string>:5:") and "unknown name 'nope'" in head
    assert len(rendered) < 1000 and len(src) < LINE_LIMIT + 20
    assert src.startswith(" 5 | ...") and src.endswith("...")
    assert src[caret.index("^"):caret.index("^") + 4] == "nope"
    # Short lines are shown whole, as before; the start and the end of a long line are clipped on one side only.
    short = render([Diagnostic("E200", "m", Span(1, 3, 1, 4), "f")], {"f": "ab c de"})
    assert short.splitlines()[2] == " 1 | ab c de"
    start = render([Diagnostic("E200", "m", Span(1, 1, 1, 2), "f")], {"f": "y" + "x" * 5000})
    assert start.splitlines()[2].startswith(" 1 | yxx") and start.splitlines()[2].endswith("...")
    end = render([Diagnostic("E200", "m", Span(1, 5001, 1, 5002), "f")], {"f": "x" * 5000 + "y"})
    assert end.splitlines()[2].endswith("xy") and end.splitlines()[2].startswith(" 1 | ...")
    assert end.splitlines()[3].endswith("^")
