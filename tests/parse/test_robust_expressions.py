"""Long and deep expressions: chains of any length work and give the right numbers, deep nesting is E602.

The reproducers of issue 15 (a sum of 490 terms, an if/else chain 328 deep, 486 unary minus, ...)
crashed with RecursionError in the parser, the resolver, hashing, the evaluator and ``fmt``.
Chains are now walked with loops and held as n-ary IR nodes (:mod:`mdpdsl.nesting`), which must
evaluate exactly like the nested binary nodes they replace.
"""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.paths import ROOT

import mdpdsl
from mdpdsl import MdpdslError, ir
from mdpdsl.evaluate import Evaluator
from mdpdsl.fingerprint import ir_fingerprint
from mdpdsl.fmt import format_model
from mdpdsl.lower import compile_ir
from mdpdsl.nesting import MAX_NESTING
from mdpdsl.parse import parse
from mdpdsl.resolve.folding import FoldFault, fold

HEAD = "mdp m\ndiscount 0.9\nstate x : 0..3\nstate b : bool\naction a : x' = min(x + 1, 3)\n"


def reward_of(body: str) -> dict:
    """The reward of action ``a`` for x = 0..3 (b = false)."""
    m = mdpdsl.compile(HEAD + body + "\n")
    return {x: float(m.R[m.state_index({"x": x, "b": False}), 0]) for x in range(4)}


def ir_depth(node: ir.Node) -> int:
    """The depth of an IR expression (a loop: it must work on anything)."""
    best, stack = 0, [(node, 1)]
    while stack:
        n, d = stack.pop()
        best = max(best, d)
        stack.extend((c, d + 1) for c in n.children())
    return best


CHAINS = {
    "490 ones": ("reward r : " + " + ".join(["1"] * 490), lambda x: 490),
    "330 x": ("reward r : " + "+".join(["x"] * 330), lambda x: 330 * x),
    "sum aggregate": ("reward r : sum k in 1..330: k * x", lambda x: 330 * 331 // 2 * x),
    "count aggregate": ("reward r : count k in 1..1000: x > k", lambda x: max(x - 1, 0)),
    "if chain 328": ("reward r : " + "".join(f"if x == {i} then {10 * i} else " for i in range(328)) + "-1",
                     lambda x: 10 * x),
    "if chain 1000": ("reward r : " + "".join(f"if x == {i % 7} then {i} else " for i in range(1000)) + "-1",
                      lambda x: x),
    "490 and": ("reward r : 1 when " + " and ".join(["x > 0"] * 490), lambda x: float(x > 0)),
    "490 or": ("reward r : 1 when " + " or ".join(["x > 2"] * 490), lambda x: float(x > 2)),
    "486 unary minus": ("reward r : " + "-" * 486 + "x", lambda x: x),
    "487 unary minus": ("reward r : " + "-" * 487 + "x", lambda x: -x),
    "400 not": ("reward r : 1 when " + "not " * 400 + "(x > 1)", lambda x: float(x > 1)),
    "mixed sum": ("reward r : " + " - ".join(["x + 2"] * 300), lambda x: x + 2 - 299 * x + 2 * 299),
    "product": ("reward r : real(x) * " + " * ".join(["1.5"] * 300) + " / " + " / ".join(["1.5"] * 300),
                lambda x: x * 1.5**300 / 1.5**300),
    "formula chain": ("formula f0 = x\n" + "".join(f"formula f{i} = f{i - 1} + 1\n" for i in range(1, 40)) + "reward r : f39",
                      lambda x: x + 39),
}


@pytest.mark.parametrize("name", sorted(CHAINS))
def test_the_reproducers_compile_to_the_right_numbers(name):
    text, want = CHAINS[name]
    got = reward_of(text)
    for x in range(4):
        assert got[x] == pytest.approx(want(x), rel=1e-12), (name, x)


@pytest.mark.parametrize("name", ["490 ones", "330 x", "if chain 1000", "490 and", "sum aggregate", "mixed sum"])
def test_a_chain_is_one_shallow_node(name):
    mir = mdpdsl.check(HEAD + CHAINS[name][0] + "\n")
    assert ir_depth(mir.rewards[0].value) <= 4


def test_chains_of_three_or_more_are_n_ary_and_two_stay_binary():
    def value(body):
        return mdpdsl.check(HEAD + f"reward r : {body}\n").rewards[0].value
    assert isinstance(value("x + 1"), ir.Bin)
    assert isinstance(value("x + x - 1"), ir.Sum) and value("x + x - 1").ops == ("+", "-")
    assert isinstance(value("x * x * 2"), ir.Product)
    assert isinstance(value("if b then 1 else 2"), ir.If)
    assert isinstance(value("if b then 1 else if x > 1 then 2 else 3"), ir.Cases)
    # Folding keeps what the nested chain would: the leading literals, never a later one.
    assert value("1 + 2 + x") == ir.Bin("+", ir.Lit(3, ir.INT), ir.Comp(0, ir.INT), ir.INT)
    assert value("1 + 2 + 3") == ir.Lit(6, ir.INT)
    assert value("if false then 1 else if true then 2 else x") == ir.Lit(2, ir.INT)


def test_nesting_beyond_the_limit_is_e602_everywhere():
    deep = HEAD + "reward r : " + "x + (" * 5000 + "x" + ")" * 5000 + "\n"
    for run in (lambda: parse(deep), lambda: mdpdsl.check(deep), lambda: mdpdsl.compile(deep)):
        with pytest.raises(MdpdslError) as info:
            run()
        (d,) = info.value.diagnostics
        assert d.code == "E602" and "more than 100 levels" in d.message
    # Parentheses that nest nothing are no nesting.
    assert reward_of("reward r : " + "(" * 5000 + "x" + ")" * 5000) == {x: x for x in range(4)}


def test_formulas_nesting_beyond_the_limit_are_e602_naming_them():
    text = HEAD + "formula f0 = x\n" + "".join(f"formula f{i} = f{i - 1} + 1\n" for i in range(1, 330)) + "reward r : f329\n"
    with pytest.raises(MdpdslError) as info:
        mdpdsl.check(text)
    (d,) = info.value.diagnostics
    assert d.code == "E602" and "formulas" in d.message
    assert d.notes[0].startswith("formulas inlined one inside the other: f329 -> f328 -> f327 -> ...")


SHAPES = {
    "right-nested sum": lambda n: "reward r : " + "x + (" * n + "x" + ")" * n,
    "nested if": lambda n: "reward r : " + "if b then (" * n + "x" + ") else 0" * n,
    "nested calls": lambda n: "reward r : " + "min(x, " * n + "x" + ")" * n,
    "nested formulas": lambda n: "formula f0 = x\n" + "".join(f"formula f{i} = max(f{i - 1}, 1) * 1\n" for i in range(1, n))
                                 + f"reward r : f{n - 1}",
}


def deepest_accepted(shape) -> str:
    lo, hi = 1, 3 * MAX_NESTING
    while lo < hi:
        mid = (lo + hi + 1) // 2
        try:
            parse(HEAD + shape(mid) + "\n")
            mdpdsl.check(HEAD + shape(mid) + "\n")
            lo = mid
        except MdpdslError as exc:
            assert exc.diagnostics[0].code == "E602", exc
            hi = mid - 1
    return HEAD + shape(lo) + "\n"


def with_frames_in_use(n: int, fn):
    """Run ``fn`` with ``n`` more frames on the stack (the callers an editor, pytest or a worker add)."""
    return fn() if n == 0 else with_frames_in_use(n - 1, fn)


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_the_deepest_accepted_expression_works_everywhere_with_room_to_spare(shape, tmp_path):
    from mdpdsl.interop.lsp import analyse
    from mdpdsl.interop.prism_lang import export_prism_lang

    text = deepest_accepted(SHAPES[shape])

    def everything():
        mir = mdpdsl.check(text)
        model = compile_ir(mir)
        copy = pickle.loads(pickle.dumps(mir))
        assert copy.rewards[0].value == mir.rewards[0].value and hash(copy.rewards[0].value) == hash(mir.rewards[0].value)
        ir_fingerprint(mir)
        format_model(parse(text))
        assert analyse(text).diagnostics == []
        export_prism_lang(model, tmp_path / "m.prism")
        return model

    with_frames_in_use(300, everything)


def test_the_api_never_raises_recursion_error_on_the_reproducers():
    from mdpdsl.interop.lsp import analyse

    texts = [HEAD + t + "\n" for t, _ in CHAINS.values()]
    texts.append(HEAD + "reward r : " + "-(" * 3000 + "x" + ")" * 3000 + "\n")
    texts.append(HEAD + "reward r : " + "min(" * 3000 + "x" + ")" * 3000 + "\n")
    texts.append(HEAD + "reward r : " + "2 ^ " * 3000 + "x\n")
    texts.append(HEAD + "const t[1..1] = " + "[" * 3000 + "1" + "]" * 3000 + "\n")
    for text in texts:
        for run in (mdpdsl.compile, lambda t: format_model(parse(t)), analyse):
            try:
                run(text)
            except MdpdslError as exc:
                assert exc.diagnostics[0].code in ("E602", "E503", "E407"), exc


def test_fmt_round_trips_chains_and_keeps_them_flat():
    text = HEAD + CHAINS["if chain 1000"][0] + "\n" + CHAINS["486 unary minus"][0].replace("reward r", "reward q") + "\n"
    out = format_model(parse(text))
    assert format_model(parse(out)) == out
    assert "else if x == 5 then 999 else -1" in out and "-" * 486 + "x" in out
    chained = HEAD + "reward r : a + b - (c + d) * e * f / g div h % i - -(j) and (k or l or m)\n"
    once = format_model(parse(chained))
    assert "a + b - (c + d) * e * f / g div h % i - -j and (k or l or m)" in once
    assert format_model(parse(once)) == once


def test_cli_check_syntax_only_and_fmt_on_long_and_deep_files(tmp_path):
    long = tmp_path / "long.mdp"
    long.write_text(HEAD + "reward r : " + " + ".join(["x"] * 20000) + "\n" + CHAINS["if chain 1000"][0] + "\n")
    deep = tmp_path / "deep.mdp"
    deep.write_text(HEAD + "reward r : " + "x * (" * 2000 + "x" + ")" * 2000 + "\n")

    def run(*args):
        return subprocess.run([sys.executable, "-m", "mdpdsl", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)

    for args in (["check", "--syntax-only", str(long)], ["check", str(long)], ["fmt", "--check", str(long)]):
        r = run(*args)
        assert "internal error" not in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert r.returncode in (0, 1), r.stderr
    r = run("fmt", "-w", str(long))
    assert r.returncode == 0 and run("fmt", "--check", str(long)).returncode == 0
    for args in (["check", "--syntax-only", str(deep)], ["fmt", str(deep)]):
        r = run(*args)
        assert r.returncode == 1 and "error[E602]" in r.stderr and "internal error" not in r.stderr, r.stderr


def test_aggregates_of_tens_of_thousands_of_elements():
    got = reward_of("reward r : sum k in 1..20000: k * x")
    assert got == {x: 20000 * 20001 // 2 * x for x in range(4)}
    got = reward_of("reward r : count k in 1..20000: x * 5000 > k")
    assert got == {x: min(x * 5000 - 1, 20000) if x else 0 for x in range(4)}


@pytest.mark.slow
def test_aggregates_at_the_documented_size():
    """Expansions are limited to 2,000,000 nodes: a sum of a million state-dependent terms is fine."""
    got = reward_of("reward r : sum k in 1..999990: x")
    assert got == {x: 999990 * x for x in range(4)}
    with pytest.raises(MdpdslError) as info:
        mdpdsl.check(HEAD + "reward r : sum k in 1..2000000: x\n")
    assert info.value.diagnostics[0].code == "E600"


def test_negative_mapping_keys_keep_their_sign(tmp_path):
    text = HEAD + "const m[-1..1] = {-1: 0.5, 0: 1, 1: 2}\nconst t[-2..-1, 1..2] = {(-2, 1): 1, (-2, 2): 2, (-1, 1): 3, (- 1, 2): 4}\n" \
                  "reward r : m[x - 2] + t[-1, 2]\n"
    mir = mdpdsl.check(text)
    assert mir.tables["m"].array.tolist() == [0.5, 1.0, 2.0]
    assert mir.tables["t"].array.tolist() == [[1, 2], [3, 4]]
    out = format_model(parse(text))
    assert "const m[-1..1] = {-1: 0.5, 0: 1, 1: 2}" in out and "(-1, 2): 4" in out
    assert format_model(parse(out)) == out
    f = tmp_path / "keys.mdp"
    f.write_text(text)
    from mdpdsl.cli import main

    assert main(["fmt", "-w", str(f)]) == 0
    assert mdpdsl.check_file(f).tables["m"].array.tolist() == [0.5, 1.0, 2.0]


def test_more_states_than_64_bit_codes_is_e600():
    for n, code in ((63, "E600"), (64, "E600"), (80, "E600")):
        text = f"mdp flags\ndiscount 0.9\nstate s[k in 1..{n}] : bool\naction stay : skip\n"
        with pytest.raises(MdpdslError) as info:
            mdpdsl.compile(text)
        assert info.value.diagnostics[0].code == code
    with pytest.raises(MdpdslError) as info:
        mdpdsl.compile(text, max_states=None)
    assert "64-bit state codes" in info.value.diagnostics[0].message


# ---------------------------------------------------------------- n-ary nodes evaluate like nested ones

INT_OPS = ["+", "-", "*", "//", "%"]


def nested(items, ops):
    acc = items[0]
    for op, item in zip(ops, items[1:], strict=True):
        ty = ir.REAL if op == "/" or acc.ty.kind == "real" or item.ty.kind == "real" else ir.INT
        acc = ir.Bin(op, acc, item, ty)
    return acc


def leaf(draw_value, cid):
    kind, v = draw_value
    if kind == "comp":
        return ir.Comp(cid, ir.INT)
    return ir.Lit(v, ir.INT if isinstance(v, int) else ir.REAL)


leaves = st.one_of(st.tuples(st.just("comp"), st.just(0)), st.tuples(st.just("lit"), st.integers(-50, 50)),
                   st.tuples(st.just("lit"), st.floats(-10, 10, allow_nan=False)))


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(st.lists(leaves, min_size=3, max_size=12), st.data())
def test_sums_and_products_evaluate_bit_for_bit_like_nested_binary_nodes(raw, data):
    items = tuple(leaf(r, 0) for r in raw)
    family = data.draw(st.sampled_from(["sum", "product"]))
    choices = ["+", "-"] if family == "sum" else ["*", "/", "//", "%"]
    ops = tuple(data.draw(st.sampled_from(choices)) for _ in items[1:])
    cls = ir.Sum if family == "sum" else ir.Product
    chain = cls(items, ops, ir.chain_types(items, ops)[-1])
    plain = nested(items, ops)
    assert chain.ty == plain.ty
    xs = np.arange(-5, 6, dtype=np.int64)
    a, b = Evaluator({}, lambda cid: xs), Evaluator({}, lambda cid: xs)
    fa, fb = a.find_fault(chain), b.find_fault(plain)
    assert (fa is None) == (fb is None)
    if fa is not None:
        assert fa.code == fb.code and np.array_equal(np.broadcast_to(fa.mask, xs.shape), np.broadcast_to(fb.mask, xs.shape))
        return
    va, vb = np.broadcast_to(a.value(chain), xs.shape), np.broadcast_to(b.value(plain), xs.shape)
    assert va.dtype == vb.dtype and np.array_equal(va, vb, equal_nan=True)
    # Folding a constant chain gives what folding the nested chain step by step gives (or the same fault).
    const = tuple(i if isinstance(i, ir.Lit) else ir.Lit(3, ir.INT) for i in items)
    assert folded(lambda: fold(cls(const, ops, ir.chain_types(const, ops)[-1]), {})) == folded(lambda: fold_nested(const, ops))


def fold_nested(items, ops):
    acc = items[0]
    for op, item in zip(ops, items[1:], strict=True):
        ty = ir.REAL if op == "/" or acc.ty.kind == "real" or item.ty.kind == "real" else ir.INT
        acc = fold(ir.Bin(op, acc, item, ty), {})
    return acc


def folded(run):
    """A folded constant as ``(type, value)``, or the fault's code."""
    try:
        lit = run()
    except FoldFault as fault:
        return fault.code
    assert isinstance(lit, ir.Lit)
    return lit.ty, repr(lit.value)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.integers(-20, 20)), min_size=2, max_size=10), st.integers(-20, 20))
def test_cases_evaluate_like_nested_ifs(branches, default):
    xs = np.arange(-4, 5, dtype=np.int64)
    x = ir.Comp(0, ir.INT)
    tests = tuple(ir.Cmp("<", x, ir.Lit(t, ir.INT)) for t, _ in branches)
    values = tuple(ir.Lit(v, ir.INT) if i % 2 else ir.Bin("*", x, ir.Lit(v, ir.INT), ir.INT) for i, (_, v) in enumerate(branches))
    d = ir.Lit(default, ir.INT)
    cases = ir.Cases(tests, values, d, ir.INT)
    chain = d
    for t, v in zip(reversed(tests), reversed(values), strict=True):
        chain = ir.If(t, v, chain, ir.INT)
    got = Evaluator({}, lambda cid: xs).value(cases)
    want = Evaluator({}, lambda cid: xs).value(chain)
    assert np.array_equal(np.broadcast_to(got, xs.shape), np.broadcast_to(want, xs.shape))
