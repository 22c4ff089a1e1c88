"""Golden tests of the diagnostics users see: ``tests/golden/*.mdp`` -> ``*.txt``.

Each case runs the real CLI in a subprocess (see ``golden_runner.py``) and
compares its stderr with the stored text.  Regenerate after an intended
change with ``python tests/update_goldens.py`` and review the diff.
"""

from __future__ import annotations

import re
from concurrent.futures import ThreadPoolExecutor

import pytest
from support.golden_runner import EXPECTED_EXIT, cases, command, expected_path, run

CASES = cases()
# Model errors are found by evaluating the states, so they must show one.
WITH_EXAMPLE_STATE = {
    "update_out_of_domain", "probabilities_not_one", "probability_negative", "no_available_action",
    "false_clock", "division_by_zero", "table_index_out_of_range", "sqrt_negative", "discount_one_with_cycles",
    "integer_overflow_state", "real_overflow_state",
    "log_nonpositive", "family_out_of_domain", "family_probabilities_not_one", "subset_index_out_of_range",
}
_HEAD = re.compile(r"^(?P<file>[^\s:]+\.mdp):(?P<line>\d+):(?P<col>\d+): error\[(?P<code>E\d{3})\]: \S", re.M)
_CARET = re.compile(r"^ +\| +\^+$", re.M)


@pytest.fixture(scope="module")
def results():
    """Run every case once, two at a time (each run is a fresh interpreter)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(CASES, pool.map(run, CASES), strict=True))


@pytest.fixture(params=CASES, ids=[c.stem for c in CASES])
def outcome(request, results):
    return request.param, results[request.param]


def test_there_are_enough_distinct_error_classes():
    codes = set()
    for case in CASES:
        text = expected_path(case).read_text(encoding="utf-8")
        codes |= {m.group("code") for m in _HEAD.finditer(text)}
    assert len(CASES) >= 15 and len(codes) >= 15, sorted(codes)


def test_stderr_matches_golden(outcome):
    case, proc = outcome
    want = expected_path(case)
    assert want.exists(), f"no golden for {case.name}: run python tests/update_goldens.py {case.stem}"
    assert proc.stderr == want.read_text(encoding="utf-8"), (
        f"{case.name}: stderr differs from {want.name} (python tests/update_goldens.py {case.stem} to accept)\n"
        f"--- got ---\n{proc.stderr}")


def test_exit_status_and_no_traceback(outcome):
    case, proc = outcome
    assert proc.returncode == EXPECTED_EXIT, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert proc.stdout == ""


def test_every_diagnostic_has_location_and_caret(outcome):
    case, proc = outcome
    heads = list(_HEAD.finditer(proc.stderr))
    assert heads, proc.stderr
    blocks = proc.stderr.split("\n\n")
    assert len(blocks) == len(heads), proc.stderr
    for head, block in zip(heads, blocks, strict=True):
        assert head.group("file") == case.name  # relative, as given on the command line
        assert _CARET.search(block), block
        line = int(head.group("line"))
        assert f" {line} | " in block  # the source line is quoted
    if case.stem in WITH_EXAMPLE_STATE:
        assert "  = example state: " in proc.stderr, proc.stderr


def test_run_lines_name_the_file():
    for case in CASES:
        args = command(case)
        assert args[0] in ("check", "compile"), case.name
    assert WITH_EXAMPLE_STATE <= {c.stem for c in CASES}
