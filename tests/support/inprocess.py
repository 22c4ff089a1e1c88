"""The CLI run inside the test process (faster than a subprocess; output captured)."""

from __future__ import annotations

import contextlib
import io

from mdpdsl.cli import main as cli_main


def run(*argv) -> tuple[int, str, str]:
    """``mdpdsl ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli_main([str(a) for a in argv])
        except SystemExit as exc:  # argparse: a malformed command line
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()
