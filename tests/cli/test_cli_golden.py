"""Golden tests of what the command line says about its files and options (see ``cli_golden_runner.py``).

Regenerate after an intended change with ``python tests/update_cli_goldens.py`` and review the diff.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest
from support.cli_golden_runner import CASES, expected_path, run

NAMES = sorted(CASES)


@pytest.fixture(scope="module")
def results():
    """Run every case once, two at a time (each run is a fresh interpreter)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(NAMES, pool.map(run, NAMES), strict=True))


@pytest.mark.parametrize("name", NAMES)
def test_stderr_matches_golden(name, results):
    proc, want = results[name], expected_path(name)
    assert want.exists(), f"no golden for {name}: run python tests/update_cli_goldens.py {name}"
    assert proc.stderr == want.read_text(encoding="utf-8"), (
        f"{name}: stderr differs from {want.name} (python tests/update_cli_goldens.py {name} to accept)\n"
        f"--- got ---\n{proc.stderr}")


@pytest.mark.parametrize("name", NAMES)
def test_exit_status_and_no_traceback(name, results):
    proc = results[name]
    assert proc.returncode == CASES[name].exit, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert proc.stdout == ""


def test_every_file_diagnostic_has_a_code():
    for name in NAMES:
        text = expected_path(name).read_text(encoding="utf-8")
        assert "error[E" in text or CASES[name].exit == 2, name  # exit 2: argparse's usage message


def test_every_golden_file_has_a_case():
    stored = {p.stem for p in expected_path("x").parent.glob("*.txt")}
    assert stored == set(CASES), sorted(stored ^ set(CASES))
