"""``mdpdsl fmt``: idempotent, structure-preserving, comment-preserving, atomic ``-w``, ``--check``."""

from __future__ import annotations

import dataclasses
import os
import stat
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.paths import ROOT

from mdpdsl.cli import main as cli_main
from mdpdsl.errors import Span
from mdpdsl.fmt import find_comments, format_model
from mdpdsl.parse import parse

MODELS = sorted((ROOT / "examples").glob("*.mdp")) + sorted((ROOT / "tests" / "fixtures").glob("*.mdp"))
# Golden cases that parse (the others are syntax errors on purpose); the over-long and over-deep
# expressions have their own round trips in tests/test_fuzz.py (this test's helpers recurse).
_NOT_ROUND_TRIPPED = {"long_line.mdp", "nesting_too_deep.mdp"}
MODELS += [p for p in sorted((ROOT / "tests" / "golden").glob("*.mdp"))
           if not p.name.startswith("syntax_") and p.name not in _NOT_ROUND_TRIPPED]
COMMENTS_FIXTURE = ROOT / "tests" / "fixtures" / "fmt_comments.mdp"


def structure(node):
    """An AST as nested tuples, without source positions."""
    if isinstance(node, Span):
        return "<span>"
    if dataclasses.is_dataclass(node):
        return (type(node).__name__,) + tuple(
            (f.name, structure(getattr(node, f.name))) for f in dataclasses.fields(node)
            if not (f.name == "span" or f.name.endswith("_span") or f.name in ("text", "path")))
    if isinstance(node, (list, tuple)):
        return tuple(structure(x) for x in node)
    return node


def fmt(text: str) -> str:
    return format_model(parse(text, "m.mdp"))


@pytest.mark.parametrize("path", MODELS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_fmt_keeps_the_structure_and_is_idempotent(path):
    text = path.read_text(encoding="utf-8")
    once = fmt(text)
    assert structure(parse(once, "m.mdp")) == structure(parse(text, "m.mdp"))
    assert fmt(once) == once


@pytest.mark.parametrize("path", MODELS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_fmt_never_loses_a_comment(path):
    text = path.read_text(encoding="utf-8")
    out = fmt(text)
    before = [c for _line, _own, c in find_comments(text)]
    after = "\n".join(c for _line, _own, c in find_comments(out))
    pos = 0
    for c in before:  # every comment, in order
        found = after.find(c, pos)
        assert found >= 0, f"lost or reordered comment {c!r}"
        pos = found + len(c)


def test_comments_inside_declarations_stay_with_their_part():
    out = fmt(COMMENTS_FIXTURE.read_text(encoding="utf-8"))
    lines = out.splitlines()
    first = next(i for i, l in enumerate(lines) if l.startswith("action go when"))
    assert lines[first:first + 5] == [
        "action go when x < N :",
        "    // own-line comment inside the head",
        "      P : x' = x + 1, t' = min(t + 1, 4)  // first outcome",
        "    // between the outcomes",
        "    | 1 - P : t' = min(t + 1, 4)  # second outcome",
    ]
    reward = next(i for i, l in enumerate(lines) if l.startswith("reward tgts bonus"))
    assert lines[reward - 1] == "// inside a reward"
    assert lines[0] == "# A model exercising the formatter: comments everywhere, awkward layout."
    assert lines[2] == "mdp fmt_comments  // on the header line"
    assert lines[-1] == "// trailing comment at the end"


def test_comment_markers_inside_strings_are_kept():
    text = 'mdp m\ndiscount 0.9\nconst v[1..2] = load "data/#1//x.csv" column x  // real\n'
    out = fmt(text)
    assert 'load "data/#1//x.csv" column x  // real' in out
    assert [c for _l, _o, c in find_comments(out)] == ["// real"]


# ---------------------------------------------------------------- expressions


_ATOMS = st.sampled_from(["x", "y", "1", "0", "2.5", "1e3", "true", "false", "v[x]", "f(x, 1)", "min(x, y)", "action"])


def _expr(children):
    unary = st.builds(lambda op, a: f"({op}{a})", st.sampled_from(["-", "not ", "- -"]), children)
    binary = st.builds(lambda a, op, b: f"({a} {op} {b})", children,
                       st.sampled_from(["+", "-", "*", "/", "%", "^", "and", "or", "==", "!=", "<", ">=", "<="]), children)
    cond = st.builds(lambda a, b, c: f"(if {a} then {b} else {c})", children, children, children)
    agg = st.builds(lambda k, s, b: f"({k} i in {s}: {b})", st.sampled_from(["sum", "exists", "forall", "count", "min", "max"]),
                    st.sampled_from(["S", "1..3", "{1, 2}", "x..(y + 1)"]), children)
    member = st.builds(lambda a, s: f"({a} in {s})", children, st.sampled_from(["S", "1..x", "{1, (2 + x)}"]))
    tup = st.builds(lambda a, b: f"(({a}, {b}) in {{(1, 2), (x, 3)}})", children, children)
    return st.one_of(unary, binary, cond, agg, member, tup)


EXPRS = st.recursive(_ATOMS, _expr, max_leaves=12)


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(EXPRS, EXPRS)
def test_fmt_parenthesises_exactly_enough(e1, e2):
    # Fully parenthesised input; fmt drops what precedence makes redundant and the AST must not change.
    text = f"mdp m\ndiscount 0.9\nformula f1 = {e1}\nreward r : {e2} when {e1} on a\naction a when {e1} : {e2} : x' = {e1} | 1 : skip\n"
    tree = parse(text, "m.mdp")  # valid by construction
    out = format_model(tree)
    assert structure(parse(out, "m.mdp")) == structure(tree), out
    assert format_model(parse(out, "m.mdp")) == out


# ---------------------------------------------------------------- the command


UNFORMATTED = "mdp m\ndiscount 0.9\nstate x : 0..3   // x\naction   a : x' = 3-x\n"


def test_check_exits_1_on_unformatted_input_and_leaves_it_alone(tmp_path, capsys):
    p = tmp_path / "m.mdp"
    p.write_text(UNFORMATTED)
    assert cli_main(["fmt", "--check", str(p)]) == 1
    assert "would be reformatted" in capsys.readouterr().err
    assert p.read_text() == UNFORMATTED
    p.write_text(fmt(UNFORMATTED))
    assert cli_main(["fmt", "--check", str(p)]) == 0


def test_write_rewrites_in_place_keeping_mode(tmp_path):
    p = tmp_path / "m.mdp"
    p.write_text(UNFORMATTED)
    os.chmod(p, 0o644)
    assert cli_main(["fmt", "-w", str(p)]) == 0
    assert p.read_text() == fmt(UNFORMATTED)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.mdp"]  # no temporary file left behind
    assert cli_main(["fmt", "--check", str(p)]) == 0


def test_write_leaves_formatted_files_untouched(tmp_path):
    p = tmp_path / "m.mdp"
    p.write_text(fmt(UNFORMATTED))
    before = p.stat()
    assert cli_main(["fmt", "-w", str(p)]) == 0
    after = p.stat()
    assert (before.st_ino, before.st_mtime_ns) == (after.st_ino, after.st_mtime_ns)


def test_write_goes_through_symlinks(tmp_path):
    real = tmp_path / "real.mdp"
    real.write_text(UNFORMATTED)
    link = tmp_path / "link.mdp"
    link.symlink_to(real.name)
    assert cli_main(["fmt", "-w", str(link)]) == 0
    assert link.is_symlink() and real.read_text() == fmt(UNFORMATTED)


def test_write_is_atomic(tmp_path, monkeypatch, capsys):
    # If the final rename fails, the original file is intact and no temporary file remains.
    p = tmp_path / "m.mdp"
    p.write_text(UNFORMATTED)

    def broken_replace(src, dst):
        assert Path(src).read_text() == fmt(UNFORMATTED)  # the new text was complete before the rename
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", broken_replace)
    assert cli_main(["fmt", "-w", str(p)]) == 1
    assert capsys.readouterr().err == f"mdpdsl: error[E803]: cannot write {p}: disk on fire\n"
    assert p.read_text() == UNFORMATTED
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.mdp"]


def test_fmt_of_a_file_with_a_syntax_error_fails_cleanly(tmp_path, capsys):
    p = tmp_path / "m.mdp"
    p.write_text("mdp m\ndiscount 0.9\nstate x 0..3\n")
    assert cli_main(["fmt", "-w", str(p)]) == 1
    err = capsys.readouterr().err
    assert f"{p}:3:9: error[E100]" in err
    assert p.read_text() == "mdp m\ndiscount 0.9\nstate x 0..3\n"


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("*.mdp")), ids=lambda p: p.name)
def test_shipped_examples_are_formatted(path):
    """CI keeps examples/ in canonical form: ``mdpdsl fmt --check`` passes on every one."""
    assert cli_main(["fmt", "--check", str(path)]) == 0, f"run: mdpdsl fmt -w {path.relative_to(ROOT)}"


def run_fmt_stdin(*args, stdin: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "mdpdsl", "fmt", *args], input=stdin.encode("utf-8"),
                          capture_output=True, timeout=120)


def test_fmt_dash_reads_stdin_and_writes_stdout():
    r = run_fmt_stdin("-", stdin=UNFORMATTED)
    assert r.returncode == 0, r.stderr
    assert r.stdout.decode() == fmt(UNFORMATTED)
    again = run_fmt_stdin("-", stdin=r.stdout.decode())  # round trip: formatting formatted text changes nothing
    assert again.returncode == 0 and again.stdout == r.stdout
    assert run_fmt_stdin("--check", "-", stdin=r.stdout.decode()).returncode == 0
    check = run_fmt_stdin("--check", "-", stdin=UNFORMATTED)
    assert check.returncode == 1 and b"<stdin>: would be reformatted" in check.stderr and check.stdout == b""


def test_fmt_dash_errors():
    bad = run_fmt_stdin("-", stdin="mdp m\nstate x 0..3\n")
    assert bad.returncode == 1 and bad.stdout == b""
    assert b"<stdin>:2:9: error[E100]" in bad.stderr
    w = run_fmt_stdin("-w", "-", stdin=UNFORMATTED)
    assert w.returncode == 1 and b"E804" in w.stderr
    empty = run_fmt_stdin("-", stdin="")
    assert empty.returncode == 1  # an empty model is a syntax error, reported, no traceback
    assert b"Traceback" not in empty.stderr
