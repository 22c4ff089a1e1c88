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

__all__ = ["main", "build_parser", "command_of", "COMMAND_INDEX", "COMMAND_MODULES", "COMMANDS", "command", "Progress", "emit_json", "parse_params",
           "peak_memory_mb", "fmt_count", "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_NOT_CONVERGED", "EXIT_INTERNAL",
           "EXIT_INTERRUPTED", "EXIT_TERMINATED", "cmd_check", "cmd_compile", "cmd_fmt"]

#: Modules that add subcommands, in the order ``mdpdsl --help`` lists them: each has
#: ``register(subparsers)`` and decorates its command functions with :func:`~.common.command`.
COMMAND_MODULES: tuple[str, ...] = ("mdpdsl.cli.check", "mdpdsl.cli.solve", "mdpdsl.cli.bilevel", "mdpdsl.cli.ecosystem",
                                     "mdpdsl.cli.study", "mdpdsl.cli.experiment")


#: The module that registers each subcommand, in the order ``mdpdsl --help`` lists them (a test checks this
#: against what the modules register): a command line naming one of them imports that module only, since
#: importing all of them costs start-up time (``mdpdsl check`` needs none of the solvers or exporters).
COMMAND_INDEX: dict[str, str] = {
    "check": "mdpdsl.cli.check", "compile": "mdpdsl.cli.check", "fmt": "mdpdsl.cli.check",
    "solve": "mdpdsl.cli.solve", "simulate": "mdpdsl.cli.solve", "backends": "mdpdsl.cli.solve",
    "plan": "mdpdsl.cli.bilevel", "export": "mdpdsl.cli.ecosystem", "lsp": "mdpdsl.cli.ecosystem",
    "study": "mdpdsl.cli.study", "experiment": "mdpdsl.cli.experiment", "render": "mdpdsl.cli.experiment",
}

_LAZY_EXPORTS = {"cmd_check": "mdpdsl.cli.check", "cmd_compile": "mdpdsl.cli.check", "cmd_fmt": "mdpdsl.cli.check"}


def __getattr__(name: str):
    # ``mdpdsl.cli.cmd_check`` and friends stay importable without loading their module with the package.
    if name in _LAZY_EXPORTS:
        return getattr(importlib.import_module(_LAZY_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def command_of(argv: Sequence[str]) -> Optional[str]:
    """The subcommand ``argv`` runs if it names one first (options before it mean ``None``)."""
    return argv[0] if argv and argv[0] in COMMAND_INDEX else None


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The ``mdpdsl`` argument parser.

    Parameters
    ----------
    command : str, optional
        A subcommand of :data:`COMMAND_INDEX`: only the module registering it is imported, so the parser
        knows that module's subcommands only.  By default every module of :data:`COMMAND_MODULES` is.
    """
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
    for name in COMMAND_MODULES if command not in COMMAND_INDEX else (COMMAND_INDEX[command],):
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
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(command_of(argv))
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
