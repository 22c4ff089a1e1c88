"""The ``mdpdsl`` command line: presentation, progress bars and exit codes.

The library never prints or exits; this package does both.  :func:`main` is
the console script; :func:`build_parser` assembles the parser from the
command modules in :data:`COMMAND_MODULES`, each with ``register(subparsers)``
and command functions decorated with :func:`~.common.command`.  Exit codes
(documented there), the registry and the helpers every command shares are in
:mod:`.common`.

While a command runs, its outputs are guarded (:func:`mdpdsl.files.guard_outputs`):
inputs are never overwritten, existing files only with ``--force``
(:data:`~.common.OUTPUT_RULES`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from typing import Optional, Sequence

from ..errors import MdpdslError, render
from ..files import guard_outputs
from .check import cmd_check, cmd_compile, cmd_fmt
from .common import (
    COMMANDS,
    EXIT_ERROR,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    EXIT_TERMINATED,
    EXIT_USAGE,
    FORCE_HINT,
    Progress,
    command,
    emit_diagnostics_json,
    emit_json,
    fmt_count,
    internal_error_message,
    parse_params,
    peak_memory_mb,
)

__all__ = ["main", "build_parser", "COMMAND_MODULES", "COMMANDS", "command", "Progress", "emit_json", "parse_params",
           "peak_memory_mb", "fmt_count", "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_NOT_CONVERGED", "EXIT_INTERNAL",
           "EXIT_INTERRUPTED", "EXIT_TERMINATED", "cmd_check", "cmd_compile", "cmd_fmt"]

#: Modules that add subcommands, in the order ``mdpdsl --help`` lists them: each has
#: ``register(subparsers)`` and decorates its command functions with :func:`~.common.command`.
COMMAND_MODULES: tuple[str, ...] = ("mdpdsl.cli.check", "mdpdsl.cli.solve", "mdpdsl.cli.bilevel", "mdpdsl.cli.ecosystem",
                                     "mdpdsl.cli.study", "mdpdsl.cli.experiment")


def build_parser() -> argparse.ArgumentParser:
    """The ``mdpdsl`` argument parser, with every subcommand of :data:`COMMAND_MODULES`."""
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="mdpdsl",
        description="Compile, solve and decompose Markov decision processes written in the .mdp language.",
        epilog="Exit codes: 0 ok, 1 bad model or input, 2 bad command line, 3 not converged, 70 internal error, "
               "130 interrupted, 143 terminated. Outputs never overwrite an input, and replace an existing file only "
               "with --force.",
    )
    parser.add_argument("--version", action="version", version=f"mdpdsl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread: every clean-up that runs on Ctrl-C runs for it too."""


def _terminate(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Turn SIGTERM into :class:`Terminated` while a command runs (main thread only; restored after)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``mdpdsl`` with ``argv`` (default: the process's arguments); returns the exit code."""
    # Numba colours its error messages through colorama, whose exit handler then writes ESC[0m to a
    # stdout that is a terminal -- and under mpiexec it is one (a pty), so `--json | json.tool` broke.
    os.environ.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        with _sigterm_as_interrupt(), guard_outputs(force=getattr(args, "force", False), force_hint=FORCE_HINT):
            return COMMANDS[args.command](args)
    except MdpdslError as exc:
        if getattr(args, "json", False) and args.command not in ("check",):
            emit_diagnostics_json(exc)
        sys.stderr.write(render(exc.diagnostics, exc.sources) + "\n")
        return EXIT_ERROR
    except Terminated:
        sys.stderr.write("mdpdsl: terminated\n")
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        sys.stderr.write("mdpdsl: interrupted\n")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except MemoryError:
        sys.stderr.write("mdpdsl: out of memory; try --reachable, --backend backward, or --bilevel\n")
        return EXIT_ERROR
    except Exception as exc:  # a bug: never show users a raw traceback
        if os.environ.get("MDPDSL_DEBUG"):
            raise
        sys.stderr.write(internal_error_message(exc))
        return EXIT_INTERNAL
