#!/usr/bin/env python3
"""Regenerate the expected output of the CLI golden cases (``tests/cli_golden_runner.py``).

    python tests/update_cli_goldens.py            # every case
    python tests/update_cli_goldens.py NAME ...   # only these cases

Review the diff (``git diff tests/golden_cli``) before committing: a golden is a
promise about what users see.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from support.cli_golden_runner import CASES, expected_path, run  # noqa: E402


def main(argv: list[str]) -> int:
    chosen = list(CASES)
    if argv:
        missing = sorted(set(argv) - set(CASES))
        if missing:
            print(f"no such case: {', '.join(missing)}", file=sys.stderr)
            return 2
        chosen = [n for n in chosen if n in argv]
    bad = 0
    for name in chosen:
        proc = run(name)
        out = expected_path(name)
        old = out.read_text(encoding="utf-8") if out.exists() else None
        out.write_text(proc.stderr, encoding="utf-8")
        state = "new" if old is None else ("changed" if old != proc.stderr else "same")
        note = ""
        if proc.returncode != CASES[name].exit:
            note = f"  WARNING: exit status {proc.returncode}, expected {CASES[name].exit}"
            bad += 1
        if "Traceback" in proc.stderr or "internal error" in proc.stderr:
            note += "  WARNING: traceback"
            bad += 1
        print(f"{state:8} {name}{note}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
