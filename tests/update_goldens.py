#!/usr/bin/env python3
"""Regenerate the expected output of the golden error tests.

    python tests/update_goldens.py            # every case in tests/golden/
    python tests/update_goldens.py NAME ...   # only these cases (NAME or NAME.mdp)

Review the diff (``git diff tests/golden``) before committing: a golden is a
promise about what users see.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from support.golden_runner import EXPECTED_EXIT, GOLDEN_DIR, cases, expected_path, run  # noqa: E402


def main(argv: list[str]) -> int:
    chosen = cases()
    if argv:
        wanted = {Path(a).stem for a in argv}
        chosen = [c for c in chosen if c.stem in wanted]
        missing = wanted - {c.stem for c in chosen}
        if missing:
            print(f"no such case in {GOLDEN_DIR}: {', '.join(sorted(missing))}", file=sys.stderr)
            return 2
    bad = 0
    for case in chosen:
        proc = run(case)
        out = expected_path(case)
        old = out.read_text(encoding="utf-8") if out.exists() else None
        out.write_text(proc.stderr, encoding="utf-8")
        state = "new" if old is None else ("changed" if old != proc.stderr else "same")
        note = ""
        if proc.returncode != EXPECTED_EXIT:
            note = f"  WARNING: exit status {proc.returncode}, expected {EXPECTED_EXIT}"
            bad += 1
        if "Traceback" in proc.stderr:
            note += "  WARNING: traceback"
            bad += 1
        print(f"{state:8} {case.name}{note}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
