"""The numeric rules: 64-bit integers are checked, reals are finite, probabilities have a 1e-9 tolerance.

Issue 15 found integers that wrapped around silently (``(x + 10) ^ 40``, ``B + 1`` at the maximum,
``2^62 * 4``, CSV cells and uint64 ``.npy`` values beyond 64 bits), infinities and NaN accepted
(``1e308 * (x + 1)``, ``inf - inf``, CSV ``nan``/``inf``/``1e400``), and ``0.3 - x*0.1`` refused as a
negative probability.  Each is a diagnostic now, or just works.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.paths import ROOT

import mdpdsl
from mdpdsl import MdpdslError
from mdpdsl.numeric import INT_MAX, INT_MIN

HEAD = "mdp m\ndiscount 0.9\nstate x : 0..3\naction a : x' = min(x + 1, 3)\n"


def error(text: str, **kw):
    with pytest.raises(MdpdslError) as info:
        mdpdsl.compile(text, **kw)
    return info.value.diagnostics[0]


def rewards(text: str) -> list:
    m = mdpdsl.compile(text)
    return [float(m.R[m.state_index({"x": x}), 0]) for x in range(4)]


# ---------------------------------------------------------------- integers


@pytest.mark.parametrize("expr, value", [
    ("B + 1", 2**63), ("2^62 * 4", 2**64), ("-B - 2", -(2**63) - 1), ("B * B", INT_MAX**2), ("3^40", 3**40),
    ("abs(-B - 1)", 2**63), ("(-B - 1) div -1", 2**63), ("floor(1e300)", None),
])
def test_integer_constants_are_computed_exactly(expr, value):
    d = error(HEAD + f"param B = {INT_MAX}\nparam C = {expr}\n")
    assert d.code == "E407" and "beyond 64-bit integers" in d.message
    if value is not None:
        assert str(value) in d.message


def test_a_huge_constant_power_is_refused_without_computing_it():
    d = error(HEAD + "param C = 2 ^ 100000000000\n")
    assert d.code == "E407"


def test_integer_constants_at_the_limits_are_fine():
    mir = mdpdsl.check(HEAD + f"param B = {INT_MAX}\nparam C = -B - 1\nparam D = B - 1 + 1\nparam E = 2^62 - 1 + 2^62\n")
    assert mir.params["C"] == INT_MIN and mir.params["D"] == INT_MAX and mir.params["E"] == INT_MAX
    d = error(HEAD + f"param B = {INT_MAX}\n", params={"B": str(2**63)})
    assert d.code == "E501"


@pytest.mark.parametrize("expr, bad_x", [
    ("(x + 10) ^ 40", 0), ("x * 3037000500 * 3037000500", 1), (f"x + {INT_MAX} - 5", 1),
    (f"x - {INT_MAX} - 5 + x", 0), (f"-(x - {INT_MAX} - 1)", 0), (f"abs(x - {INT_MAX} - 1)", 0),
    ("floor(x * 1e300)", 1), ("round(real(x) * 1e19)", 1), (f"(x - {INT_MAX} - 1) div (x * 2 - 1)", 0),
])
def test_state_dependent_integer_overflow_is_e407_with_an_example_state(expr, bad_x):
    d = error(HEAD + f"reward r : {expr}\n")
    assert d.code == "E407" and d.example_state == {"x": bad_x}, d
    assert "64-bit" in d.message and "reward 'r'" in d.message


def test_results_that_fit_are_not_flagged():
    assert rewards(HEAD + f"reward r : x + {INT_MAX - 3}\n") == [float(INT_MAX - 3 + x) for x in range(4)]
    assert rewards(HEAD + "reward r : x * 3037000499 * 1\n") == [float(3037000499 * x) for x in range(4)]
    assert rewards(HEAD + f"reward r : {INT_MIN + 3} - x\n") == [float(INT_MIN + 3 - x) for x in range(4)]
    assert rewards(HEAD + "reward r : (x + 1) ^ 31\n") == [float((x + 1) ** 31) for x in range(4)]


def test_overflow_is_only_a_fault_where_the_expression_is_used():
    assert rewards(HEAD + "reward r : if x < 3 then (x + 10) ^ 5 else x ^ 2 * 0\n") == [1e5, 11.0**5, 12.0**5, 0.0]
    d = error(HEAD + "reward r : if x < 3 then 0 else (x + 10) ^ 40\n")
    assert d.code == "E407" and d.example_state == {"x": 3}


def test_a_table_computed_from_an_expression_is_checked():
    d = error(HEAD + f"const t[k in 1..4] = k * {INT_MAX // 3}\nreward r : t[x + 1]\n")
    assert d.code == "E407" and "table 't'" in d.message


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.integers(-(2**62), 2**62), st.integers(-(2**62), 2**62), st.sampled_from(["+", "-", "*"]))
def test_state_dependent_checks_agree_with_exact_arithmetic(a, b, op):
    """``(x*a + a) op (x*b + b)`` for x = 0, 1: E407 exactly when a value on the way leaves 64 bits."""
    f = {"+": lambda u, v: u + v, "-": lambda u, v: u - v, "*": lambda u, v: u * v}[op]
    values = [a, 2 * a, b, 2 * b, f(a, b), f(2 * a, 2 * b)]
    fits = all(INT_MIN <= v <= INT_MAX for v in values)
    text = f"mdp m\ndiscount 0.9\nstate x : 0..1\naction s : skip\nreward r : (x * {a} + {a}) {op} (x * {b} + {b})\n"
    try:
        m = mdpdsl.compile(text)
    except MdpdslError as exc:
        assert not fits and exc.diagnostics[0].code == "E407", exc
        return
    assert fits
    assert m.R[m.state_index({"x": 0}), 0] == float(f(a, b))
    assert m.R[m.state_index({"x": 1}), 0] == float(f(2 * a, 2 * b))


# ---------------------------------------------------------------- reals


@pytest.mark.parametrize("expr, example", [("1e308 * (x + 1)", {"x": 1}), ("1e200 ^ real(x)", {"x": 2}),
                                           ("1e308 * 10 - 1e308 * 10 + x", None), ("real(x) / 1e-310 * 1e300", {"x": 1})])
def test_real_overflow_is_e407(expr, example):
    d = error(HEAD + f"reward r : {expr}\n")
    assert d.code == "E407" and "64-bit reals" in d.message
    assert d.example_state == example


def test_non_finite_literals_and_parameters_are_refused():
    d = error(HEAD + "reward r : 1e999 - 1e999\n")
    assert d.code == "E407" and "1e999" in d.message
    for bad in ("inf", "nan", "-inf", "1e400"):
        d = error(HEAD + "param X = 1.5\nreward r : X * x\n", params={"X": bad})
        assert d.code == "E501", bad
    d = error(HEAD + "param X = 1.5\nreward r : X * x\n", params={"X": float("nan")})
    assert d.code == "E501"


def test_reward_terms_that_add_up_to_infinity_are_e407():
    d = error(HEAD + "reward p : 1e308 * real(min(x, 1))\nreward q : 1e308 * real(min(x, 1))\n")
    assert d.code == "E407" and "add up" in d.message and d.example_state == {"x": 1}


# ---------------------------------------------------------------- data files


def table(tmp_path, name: str, data, column: str = "") -> dict:
    path = tmp_path / name
    if isinstance(data, str):
        path.write_text(data)
    else:
        np.save(path, data)
    text = HEAD + f'const t[1..3] = load "{name}"' + (f" column {column}" if column else "") + "\nreward r : t[x div 2 + 1]\n"
    return mdpdsl.check(text, path=str(tmp_path / "m.mdp"), base_dir=tmp_path)


@pytest.mark.parametrize("cell, what", [("99999999999999999999", "beyond 64-bit integers"),
                                        ("-9223372036854775809", "beyond 64-bit integers"),
                                        ("nan", "not a finite number"), ("inf", "not a finite number"),
                                        ("-Infinity", "not a finite number"), ("1e400", "not a finite number")])
def test_csv_cells_no_table_can_hold_are_e503(tmp_path, cell, what):
    with pytest.raises(MdpdslError) as info:
        table(tmp_path, "v.csv", f"v\n1\n{cell}\n3\n", "v")
    (d,) = info.value.diagnostics
    assert d.code == "E503" and "row 3" in d.message and what in d.message


def test_csv_integers_are_read_exactly(tmp_path):
    mir = table(tmp_path, "v.csv", f"v\n9007199254740993\n{INT_MAX}\n{INT_MIN}\n", "v")
    assert mir.tables["t"].array.tolist() == [9007199254740993, INT_MAX, INT_MIN]
    assert mir.tables["t"].ty.kind == "int"
    mir = table(tmp_path, "w.csv", "v\n1.0\n2\n1e20\n", "v")
    assert mir.tables["t"].ty.kind == "real" and mir.tables["t"].array.tolist() == [1.0, 2.0, 1e20]


def test_a_header_only_csv_is_e503(tmp_path):
    with pytest.raises(MdpdslError) as info:
        table(tmp_path, "h.csv", "x,v\n", "v")
    assert info.value.diagnostics[0].code == "E503" and "no data rows" in info.value.diagnostics[0].message


@pytest.mark.parametrize("array, what", [(np.array([1, 2**64 - 1, 3], dtype=np.uint64), "beyond 64-bit integers"),
                                         (np.array([1.0, np.nan, 3.0]), "not a finite number"),
                                         (np.array([1.0, 2.0, -np.inf], dtype=np.float32), "not a finite number")])
def test_npy_values_no_table_can_hold_are_e503(tmp_path, array, what):
    with pytest.raises(MdpdslError) as info:
        table(tmp_path, "v.npy", array)
    (d,) = info.value.diagnostics
    assert d.code == "E503" and what in d.message and "index" in d.message


def test_npy_uint64_within_range_is_an_int_table(tmp_path):
    mir = table(tmp_path, "v.npy", np.array([1, 2, INT_MAX], dtype=np.uint64))
    assert mir.tables["t"].array.tolist() == [1, 2, INT_MAX] and mir.tables["t"].ty.kind == "int"


def test_no_numpy_warning_reaches_stderr(tmp_path):
    (tmp_path / "v.csv").write_text("v\n1\n99999999999999999999\n3\n")
    cases = {"csv": HEAD + 'const t[1..3] = load "v.csv" column v\nreward r : t[1]\n',
             "power": HEAD + "reward r : (x + 10) ^ 40\n", "real": HEAD + "reward r : 1e308 * (x + 1)\n",
             "floor": HEAD + "reward r : floor(x * 1e300)\n", "fits": HEAD + "reward r : (x + 10) ^ 5 / 0.5\n"}
    for name, text in cases.items():
        f = tmp_path / f"{name}.mdp"
        f.write_text(text)
        for command in ("check", "solve"):
            r = subprocess.run([sys.executable, "-m", "mdpdsl", command, str(f)], capture_output=True, text=True,
                               cwd=ROOT, timeout=120)
            assert "Warning" not in r.stderr and "internal error" not in r.stderr, (name, r.stderr)
            assert r.returncode == (0 if name == "fits" else 1), (name, r.stderr)


# ---------------------------------------------------------------- probabilities


def test_probabilities_within_the_tolerance_of_0_and_1_are_clamped():
    text = HEAD.replace("action a : x' = min(x + 1, 3)\n", "") + (
        "action a : 0.3 - x * 0.1 : x' = min(x + 1, 3) | 0.7 + x * 0.1 : skip\n"
        "action c : 0.3 - 3 * 0.1 : x' = 0 | 0.7 + 3 * 0.1 : skip\n"
        "action d : 1 + 1e-12 - real(x) * 0 : skip\n")
    assert 0.3 - 3 * 0.1 < 0  # the rounding this is about
    m = mdpdsl.compile(text)
    assert m.P.data.min() >= 0.0 and m.P.data.max() <= 1.0
    row = m.state_index({"x": 3}) * m.n_actions
    assert m.P[[row], :].toarray().tolist() == [[0.0, 0.0, 0.0, 1.0]]
    sums = np.asarray(m.P.sum(axis=1)).reshape(-1)
    assert np.allclose(sums[sums > 0], 1.0)


def test_probabilities_beyond_the_tolerance_are_still_e402():
    for p in ("0.3 - x * 0.1 - 1e-8", "-0.001"):
        text = HEAD.replace("action a : x' = min(x + 1, 3)\n", "") + f"action a : {p} : skip | 1 - ({p}) : skip\n"
        assert error(text).code == "E402", p


# ---------------------------------------------------------------- JSON


def test_json_output_never_holds_nan_or_infinity(tmp_path):
    f = tmp_path / "m.mdp"
    f.write_text(HEAD + "reward r : x\n")
    for args in (["solve", str(f), "--backend", "qlearning", "--max-iter", "20", "--json"],
                 ["solve", str(f), "--json"], ["compile", str(f), "--json"], ["check", str(f), "--json"]):
        r = subprocess.run([sys.executable, "-m", "mdpdsl", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert r.returncode == 0, r.stderr

        json.loads(r.stdout, parse_constant=_refuse_constant)
    from mdpdsl.files import dumps_json

    assert json.loads(dumps_json({"a": float("nan"), "b": np.array([1.0, np.inf]), "c": np.float64(-np.inf)})) == \
        {"a": None, "b": [1.0, None], "c": None}


def _refuse_constant(name):
    raise AssertionError(f"bare {name} in JSON output")
