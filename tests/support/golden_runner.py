"""Shared by ``test_golden.py`` and ``update_goldens.py``: run one golden case.

A case is ``tests/golden/NAME.mdp`` whose first line says how to run it::

    // run: mdpdsl compile -p N=ten {file}

``{file}`` is replaced by the case's file name.  The command runs as a real
subprocess (``python -m mdpdsl``) with ``tests/golden`` as the working
directory, so every path in the output is relative and the goldens pass from
any checkout location.  ``NAME.txt`` holds the expected stderr; every case is
an error case and must exit with status 1.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from .paths import GOLDEN

GOLDEN_DIR = GOLDEN
EXPECTED_EXIT = 1
_RUN = re.compile(r"^//\s*run:\s*mdpdsl\s+(?P<args>.+?)\s*$")


def cases() -> list[Path]:
    return sorted(GOLDEN_DIR.glob("*.mdp"))


def command(case: Path) -> list[str]:
    first = case.read_text(encoding="utf-8").splitlines()[0]
    mo = _RUN.match(first)
    if mo is None:
        raise ValueError(f"{case.name}: the first line must be '// run: mdpdsl COMMAND ... {{file}}', not {first!r}")
    args = [a.replace("{file}", case.name) for a in shlex.split(mo.group("args"))]
    if case.name not in args:
        raise ValueError(f"{case.name}: the run line does not mention {{file}}")
    return args


def run(case: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MDPDSL_DEBUG"}
    env["PYTHONIOENCODING"] = "utf-8"
    return subprocess.run(
        [sys.executable, "-m", "mdpdsl", *command(case)],
        cwd=GOLDEN_DIR, env=env, capture_output=True, text=True, encoding="utf-8", timeout=120,
    )


def expected_path(case: Path) -> Path:
    return case.with_suffix(".txt")
