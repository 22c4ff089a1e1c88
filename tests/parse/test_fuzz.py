"""Property tests: whatever text it is given, the compiler fails only with MdpdslError.

Inputs are the shipped examples mutated at the token level (delete, duplicate,
swap, insert a token, replace one by a number, cut a stretch out), random
text, random streams of the language's tokens, and generated expressions
with long chains and deep nesting (sometimes past the nesting limit).  Every rejection must render to ``file:line:col: error[CODE]`` text and
to JSON.  The CLI is driven in-process on mutated files and must exit 0 or 1
without an internal error.  Deterministic (``derandomize``) and bounded: a few
seconds.
"""

from __future__ import annotations

import json
import re
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.paths import ROOT

import mdpdsl
import mdpdsl.fmt
import mdpdsl.parse
from mdpdsl import MdpdslError
from mdpdsl.cli import main as cli_main
from mdpdsl.errors import CODES

EXAMPLES = ROOT / "examples"
SOURCES = {p.name: p.read_text(encoding="utf-8") for p in sorted(EXAMPLES.glob("*.mdp"))}
MAX_STATES = 20_000

_TOKEN = re.compile(r'\s+|//[^\n]*|#[^\n]*|"[^"\n]*"|[A-Za-z_][A-Za-z0-9_]*|\d+\.\d+|\d+|\.\.|==|!=|<=|>=|.', re.S)
_INSERTS = list("()[]{}:,'=+-*/%^<>|.\"#;&!@\\") + [
    "..", "in", "for", "when", "if", "then", "else", "sum", "min", "max", "not", "and", "or", "true",
    "false", "skip", "action", "init when", "state", "clock", "0.0", "1e999", "-0", "999999999999999999999",
    "\n", " ", "x'", "load", '"data/case010.csv"', "{N}", "bool", "goal", "heuristic",
]
_HEAD = re.compile(r"^(<string>|\S+\.mdp|mdpdsl)(:\d+:\d+)?: error\[(?P<code>E\d{3})\]: .+")


def tokens(text: str) -> list[str]:
    return _TOKEN.findall(text)


@st.composite
def mutated_examples(draw):
    name = draw(st.sampled_from(sorted(SOURCES)))
    toks = tokens(SOURCES[name])
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "insert", "number", "cut"]))
        i = draw(st.integers(0, len(toks) - 1))
        if op == "delete":
            del toks[i]
        elif op == "duplicate":
            toks.insert(i, toks[draw(st.integers(0, len(toks) - 1))])
        elif op == "swap":
            j = draw(st.integers(0, len(toks) - 1))
            toks[i], toks[j] = toks[j], toks[i]
        elif op == "insert":
            toks.insert(i, draw(st.sampled_from(_INSERTS)))
        elif op == "number":
            toks[i] = str(draw(st.integers(-3, 40)))
        else:
            del toks[i:i + draw(st.integers(1, 30))]
        if not toks:
            toks = ["mdp", " ", "m"]
    return "".join(toks)


random_text = st.one_of(
    st.text(alphabet=st.sampled_from(sorted(set("mdp discount state action reward x y 0123456789.:'=+-*/()[]{}|,\n#\""))),
            max_size=120),
    st.text(max_size=60).map(lambda s: "mdp m\ndiscount 0.9\n" + s),
)


def assert_clean_rejection(exc: MdpdslError) -> None:
    assert exc.diagnostics, "an MdpdslError without diagnostics"
    for d in exc.diagnostics:
        assert d.code in CODES, d.code
        assert d.message and "\n" not in d.message, d.message
    rendered = str(exc)
    first = rendered.splitlines()[0]
    assert _HEAD.match(first), first
    json.dumps([d.to_json() for d in exc.diagnostics])


def compile_or_reject(text: str) -> None:
    try:
        mdpdsl.compile(text, max_states=MAX_STATES, base_dir=EXAMPLES)
    except MdpdslError as exc:
        assert_clean_rejection(exc)


FUZZ = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@FUZZ
@given(mutated_examples())
def test_mutated_examples_raise_only_mdpdsl_errors(text):
    compile_or_reject(text)


@settings(FUZZ, max_examples=150)
@given(random_text)
def test_random_text_raises_only_mdpdsl_errors(text):
    compile_or_reject(text)


@settings(FUZZ, max_examples=60)
@given(st.sampled_from(sorted(SOURCES)),
       st.dictionaries(st.sampled_from(["N", "T", "K", "EX", "S", "P", "GAMMA", "nope"]),
                       st.one_of(st.integers(-5, 60).map(str), st.sampled_from(["", "x", "1.5", "true", "1e3", "-0", "9" * 30])),
                       max_size=2))
def test_parameter_overrides_raise_only_mdpdsl_errors(name, params):
    try:
        mdpdsl.compile(SOURCES[name], params=params, max_states=MAX_STATES, base_dir=EXAMPLES)
    except MdpdslError as exc:
        assert_clean_rejection(exc)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A copy of the examples' data files, for mutated models written to disk."""
    d = tmp_path_factory.mktemp("fuzz_cli")
    shutil.copytree(EXAMPLES / "data", d / "data")
    return d


@settings(FUZZ, max_examples=40, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(text=mutated_examples(), command=st.sampled_from(["check", "compile", "fmt"]))
def test_cli_never_fails_internally(workdir, capsys, text, command):
    path = workdir / "case.mdp"
    path.write_text(text, encoding="utf-8")
    args = [command, str(path)] + (["--max-states", str(MAX_STATES)] if command != "fmt" else [])
    rc = cli_main(args)
    out, err = capsys.readouterr()
    assert rc in (0, 1), (rc, err)
    assert "internal error" not in err and "Traceback" not in err
    if rc == 1:
        assert _HEAD.match(err.splitlines()[0]), err


# ---------------------------------------------------------------- random token streams

_TOKENS = sorted(mdpdsl.parse.KEYWORDS) + list("()[]{}:,'=+-*/%^<>|") + [
    "..", "==", "!=", "<=", ">=", "init when", "x", "y", "N", "S", "k", "f", "0", "1", "3", "0.5", "1e3",
    "1e999", "9223372036854775808", "\n", '"data/case010.csv"',
]


@settings(FUZZ, max_examples=150)
@given(st.lists(st.sampled_from(_TOKENS), max_size=60), st.booleans())
def test_random_token_streams_raise_only_mdpdsl_errors(toks, with_header):
    text = ("mdp m\ndiscount 0.9\nstate x : 0..3\n" if with_header else "") + " ".join(toks)
    compile_or_reject(text)


# ---------------------------------------------------------------- long and deep expressions

_EXPR_HEAD = "mdp m\ndiscount 0.9\nparam N = 3\nstate x : 0..3\nstate b : bool\naction a : x' = min(x + 1, 3)\n"
_NUM = ["x", "1", "2.5", "N", "(x - 1)", "9223372036854775807", "1e300"]
_BOOL = ["b", "x > 1", "true", "not b"]


@st.composite
def numeric_expressions(draw, depth=0):
    """A number-valued expression: long chains, deep nesting (sometimes past the limit), aggregates."""
    kind = draw(st.sampled_from(["leaf", "chain", "nest", "if", "ifchain", "neg", "agg", "call"] if depth < 160 else ["leaf"]))
    if kind == "leaf":
        return draw(st.sampled_from(_NUM))
    if kind == "chain":
        n = draw(st.sampled_from([3, 50, 2000]))
        op = draw(st.sampled_from([" + ", " - ", " * ", " / ", " div ", " % "]))
        return op.join(draw(st.sampled_from(_NUM)) for _ in range(n))
    if kind == "nest":  # one more level of parentheses that nest, repeated many times
        n = draw(st.sampled_from([1, 40, 120]))
        inner = draw(numeric_expressions(depth=depth + n))
        return "x + (" * n + inner + ")" * n
    if kind == "if":
        return f"if {draw(st.sampled_from(_BOOL))} then ({draw(numeric_expressions(depth=depth + 1))}) else 0"
    if kind == "ifchain":
        n = draw(st.sampled_from([2, 300]))
        return "".join(f"if x == {i % 4} then {i} else " for i in range(n)) + "0"
    if kind == "neg":
        return "-" * draw(st.sampled_from([1, 2, 501])) + f"({draw(numeric_expressions(depth=depth + 1))})"
    if kind == "agg":
        n = draw(st.sampled_from([1, 100, 3000]))
        return f"(sum k in 1..{n}: k * {draw(st.sampled_from(_NUM))})"
    return f"max({draw(numeric_expressions(depth=depth + 1))}, {draw(st.sampled_from(_NUM))})"


@settings(FUZZ, max_examples=40)
@given(numeric_expressions(), st.sampled_from(["reward r : {}", "reward r : 1 when {} > 0", "action c : x' = min(max(floor({}), 0), 3)",
                                                "formula f = {}\nreward r : f + f"]))
def test_long_and_deep_expressions_raise_only_mdpdsl_errors(expr, where):
    text = _EXPR_HEAD + where.format(expr) + "\n"
    compile_or_reject(text)
    try:
        tree = mdpdsl.parse.parse(text)
    except MdpdslError as exc:
        assert_clean_rejection(exc)
        return
    out = mdpdsl.fmt.format_model(tree)
    assert mdpdsl.fmt.format_model(mdpdsl.parse.parse(out)) == out
