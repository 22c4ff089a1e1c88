"""What every command of the ``mdpdsl`` command line shares.

Exit codes:

====  =====================================================================
0     success
1     the model, a data file, a state or an option is wrong (diagnostics printed)
2     the command line itself is malformed (usage printed by argparse)
3     a solver stopped before reaching its tolerance (result written, warning printed)
70    internal error (a bug in mdpdsl; set MDPDSL_DEBUG=1 for the traceback)
130   interrupted
====  =====================================================================

Also here: the :func:`command` registry, the argument helpers shared by
several commands (:func:`add_model_args`, :func:`parse_params`,
:func:`add_executor_args`, :func:`add_max_states_arg`), JSON output
(:func:`emit_json`), the :class:`Progress` bar, and the memory guard that
refuses a solve before it allocates (:func:`check_solve_memory`).  Command
modules import from here and from the library, never from each other's
private names.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from typing import Callable, Optional, Sequence

from ..errors import Diagnostic, MdpdslError
from ..files import dumps_json

__all__ = [
    "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_NOT_CONVERGED", "EXIT_INTERNAL", "EXIT_INTERRUPTED",
    "COMMANDS", "command", "parse_params", "peak_memory_mb", "emit_json", "emit_diagnostics_json",
    "internal_error_message", "Progress", "add_model_args", "add_executor_args", "add_max_states_arg", "max_states",
    "fmt_count", "check_solve_memory",
]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NOT_CONVERGED, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 70, 130

#: Command functions by subcommand name, filled by :func:`command`.
COMMANDS: dict[str, Callable] = {}


def command(name: str):
    """Register the decorated ``fn(args) -> exit code`` as the function of subcommand ``name``."""

    def deco(fn):
        COMMANDS[name] = fn
        return fn

    return deco


# ---------------------------------------------------------------- arguments


def add_model_args(p: argparse.ArgumentParser) -> None:
    """The model file and its repeatable ``-p NAME=VALUE`` overrides (read them with :func:`parse_params`)."""
    p.add_argument("file", help="the .mdp model file")
    p.add_argument("-p", "--param", action="append", metavar="NAME=VALUE", default=[],
                   help="override a parameter (repeatable), e.g. -p N=50")


def parse_params(items: Optional[Sequence[str]]) -> dict:
    """``["N=50", "T=8"]`` -> ``{"N": "50", "T": "8"}`` (values stay text; the resolver types them).

    Raises
    ------
    MdpdslError
        ``E804`` for an item without ``=`` or with an empty name.
    """
    out: dict = {}
    for item in items or ():
        if "=" not in item:
            raise MdpdslError(Diagnostic("E804", f"-p {item}: expected NAME=VALUE", hint="for example -p N=50"))
        name, value = item.split("=", 1)
        name = name.strip()
        if not name:
            raise MdpdslError(Diagnostic("E804", f"-p {item}: the parameter name is empty"))
        out[name] = value.strip()
    return out


def add_executor_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--executor`` and ``--scheduler``; ``what`` says what runs there."""
    p.add_argument("--executor", default="local", choices=["local", "threads", "processes", "dask"],
                   help=f"{what} (default local: a thread pool; "
                        "processes: spawned processes; dask: a Dask cluster, see --scheduler)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="with --executor dask: the Dask scheduler (default: start a local cluster on 127.0.0.1)")


def max_states(value: str) -> Optional[int]:
    """The argparse type of ``--max-states``: a count, or ``none``/``0``/``inf``/``unlimited`` for no limit."""
    if value.lower() in ("none", "0", "inf", "unlimited"):
        return None
    try:
        v = int(float(value))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{value}' is not a number of states") from None
    if v < 0:
        raise argparse.ArgumentTypeError("must be positive")
    return v


def add_max_states_arg(p: argparse.ArgumentParser, help: str) -> None:
    """``--max-states N`` (default 50,000,000) with the command's own ``help``."""
    p.add_argument("--max-states", type=max_states, default=50_000_000, metavar="N", help=help)


# ---------------------------------------------------------------- output


def fmt_count(n: int) -> str:
    """``1234567`` -> ``1,234,567``."""
    return f"{n:,}"


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def emit_json(obj) -> None:
    """Print ``obj`` as indented JSON on stdout (numpy values included)."""
    sys.stdout.write(dumps_json(obj) + "\n")


def emit_diagnostics_json(exc: MdpdslError) -> None:
    """Print a failure as ``{"ok": false, "diagnostics": [...]}`` on stdout (the ``--json`` form of an error)."""
    emit_json({"ok": False, "diagnostics": [d.to_json() for d in exc.diagnostics]})


def internal_error_message(exc: BaseException) -> str:
    """What the user sees instead of a traceback when mdpdsl has a bug."""
    return (f"mdpdsl: internal error: {type(exc).__name__}: {exc}\n"
            "This is a bug in mdpdsl. Set MDPDSL_DEBUG=1 to see the traceback, and please report it.\n")


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal.

    Call it as ``progress(done, total, note)``.  Use it as a context manager:
    the line is cleared when the block ends, also when it ends with an
    exception::

        with Progress("solving") as progress:
            solve(model, progress=progress)
    """

    def __init__(self, label: str, enabled: Optional[bool] = None):
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.drawn = False

    def __call__(self, done: float, total: float = 0, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1 and (not total or done < total):
            return
        self.last = now
        elapsed = now - self.t0
        if total:
            frac = min(max(done / total, 0.0), 1.0)
            width = 28
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            line = f"\r{self.label} [{bar}] {frac * 100:5.1f}% {elapsed:6.1f}s {note}"
        else:
            line = f"\r{self.label} {done:g} {elapsed:6.1f}s {note}"
        sys.stderr.write(line[:120].ljust(80))
        sys.stderr.flush()
        self.drawn = True

    def close(self) -> None:
        """Clear the bar's line, if it drew one (calling it again does nothing)."""
        if self.enabled and self.drawn:
            sys.stderr.write("\r" + " " * 100 + "\r")
            sys.stderr.flush()
            self.drawn = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


# ---------------------------------------------------------------- guards


def check_solve_memory(mir, backend: str, streamed: bool, limit, can_stream: bool = True) -> None:
    """Refuse (E601) before allocating when the estimated peak memory exceeds ``limit``.

    ``limit`` is in bytes (``None``: 80% of this machine's RAM).  The
    diagnostic suggests the ways of solving that would fit: streaming the
    clock layers (``--backend backward``) or the bi-level split.
    """
    from ..parallel.memory import check_memory, estimate, physical_memory

    limit = int(0.8 * physical_memory()) if limit is None else limit
    kind = ("matrixfree" if backend == "matrixfree" else "backward-streamed") if streamed else (
        "bilevel" if backend == "bilevel" else backend)
    est = estimate(mir, kind)
    if est.bytes <= limit:
        return
    alternatives = []
    if can_stream and kind != "backward-streamed" and mir.clock is not None:
        alternatives.append(f"--backend backward (streams clock layers: ~{estimate(mir, 'backward-streamed').text().split(' (')[0]})")
    if kind != "bilevel":
        try:
            alternatives.append(f"--bilevel (~{estimate(mir, 'bilevel').text().split(' (')[0]})")
        except Exception:  # the model has no bi-level split: suggest the others
            pass
    alternatives.append("fewer targets or a smaller grid")
    check_memory(est, limit, "try " + ", or ".join(alternatives))
