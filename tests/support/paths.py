"""Where the tests find the repository and their data, wherever a test file sits under ``tests/``."""

from __future__ import annotations

from pathlib import Path

#: The repository (or unpacked sdist) root.
ROOT = Path(__file__).resolve().parents[2]
TESTS = ROOT / "tests"
EXAMPLES = ROOT / "examples"
#: Golden diagnostics of models (``NAME.mdp`` -> ``NAME.txt``), see ``support/golden_runner.py``.
GOLDEN = TESTS / "golden"
#: Golden diagnostics of the command line itself, see ``support/cli_golden_runner.py``.
GOLDEN_CLI = TESTS / "golden_cli"
FIXTURES = TESTS / "fixtures"
MISSIONS = TESTS / "missions"
SUPPORT = TESTS / "support"
