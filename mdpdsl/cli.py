"""The ``mdpdsl`` command line: presentation, progress bars and exit codes.

The library never prints or exits; this module does both.  Exit codes:

====  =====================================================================
0     success
1     the model, a data file, a state or an option is wrong (diagnostics printed)
2     the command line itself is malformed (usage printed by argparse)
3     a solver stopped before reaching its tolerance (result written, warning printed)
70    internal error (a bug in mdpdsl; set MDPDSL_DEBUG=1 for the traceback)
130   interrupted
====  =====================================================================
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

from .errors import Diagnostic, MdpdslError, render, to_json

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NOT_CONVERGED, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 70, 130

COMMANDS: dict[str, Callable] = {}


def command(name: str):
    def deco(fn):
        COMMANDS[name] = fn
        return fn

    return deco


# ---------------------------------------------------------------- helpers


def parse_params(items: Optional[Sequence[str]]) -> dict:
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


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def emit_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(type(o))


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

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
        if self.enabled and self.drawn:
            sys.stderr.write("\r" + " " * 100 + "\r")
            sys.stderr.flush()


def _add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="the .mdp model file")
    p.add_argument("-p", "--param", action="append", metavar="NAME=VALUE", default=[],
                   help="override a parameter (repeatable), e.g. -p N=50")


def _add_executor_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--executor", default="local", choices=["local", "threads", "processes", "dask"],
                   help=f"{what} (default local: a thread pool; "
                        "processes: spawned processes; dask: a Dask cluster, see --scheduler)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="with --executor dask: the Dask scheduler (default: start a local cluster on 127.0.0.1)")


def _max_states(value: str) -> Optional[int]:
    if value.lower() in ("none", "0", "inf", "unlimited"):
        return None
    try:
        v = int(float(value))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{value}' is not a number of states")
    if v < 0:
        raise argparse.ArgumentTypeError("must be positive")
    return v


def fmt_count(n: int) -> str:
    return f"{n:,}"


# ---------------------------------------------------------------- commands


@command("check")
def cmd_check(args) -> int:
    from .compiler import check_file
    from .lower import validate

    try:
        mir = check_file(args.file, parse_params(args.param))
        if not args.syntax_only:
            validate(mir, max_states=args.max_states)
    except MdpdslError as exc:
        if args.json:
            sys.stdout.write(json.dumps({"ok": False, "diagnostics": [d.to_json() for d in exc.diagnostics]}, indent=2) + "\n")
            return EXIT_ERROR
        raise
    if args.json:
        emit_json({"ok": True, "diagnostics": [], "model": mir.name,
                   "components": len(mir.components), "actions": len(mir.actions)})
    else:
        print(f"{args.file}: ok ({mir.name}: {len(mir.components)} state components, {len(mir.actions)} actions, "
              f"{len(mir.rewards)} reward terms)")
    return EXIT_OK


@command("compile")
def cmd_compile(args) -> int:
    from .compiler import check_file
    from .lower import compile_ir

    t0 = time.perf_counter()
    mir = check_file(args.file, parse_params(args.param))
    if args.bilevel:
        from . import cli_bilevel

        return cli_bilevel.compile_bilevel(args, mir)
    bar = Progress("compiling")
    try:
        model = compile_ir(mir, reachable=args.reachable, max_states=args.max_states, progress=bar)
    finally:
        bar.close()
    total = time.perf_counter() - t0
    out = None
    if args.output:
        out = model.save(args.output)
    info = {
        "name": model.name,
        "states": model.n_states,
        "actions": model.n_actions,
        "transitions": model.n_transitions,
        "build_seconds": round(model.build_seconds, 6),
        "total_seconds": round(total, 6),
        "peak_memory_mb": round(peak_memory_mb(), 1),
        "clock": model.clock,
        "layers": None if model.layers is None else int(model.layers.size - 1),
        "reachable_only": model.reachable_only,
        "params": model.params,
    }
    if out is not None:
        info["output"] = str(out)
    if args.json:
        emit_json(info)
    else:
        print(f"{model.name}: {fmt_count(model.n_states)} states, {model.n_actions} actions, "
              f"{fmt_count(model.n_transitions)} transitions" + (" (reachable only)" if model.reachable_only else ""))
        print(f"built in {model.build_seconds:.3f} s, peak memory {info['peak_memory_mb']:.0f} MiB")
        if out is not None:
            print(f"wrote {out}")
    return EXIT_OK


@command("fmt")
def cmd_fmt(args) -> int:
    from .compiler import read_source
    from .fmt import format_model
    from .model import atomic_write
    from .parse import parse

    text = read_source(args.file)
    model = parse(text, args.file)
    out = format_model(model)
    if args.check:
        if out != text:
            print(f"{args.file}: would be reformatted", file=sys.stderr)
            return EXIT_ERROR
        return EXIT_OK
    if args.write:
        if out != text:
            target = os.path.realpath(args.file)  # through a symlink, not over it
            mode = os.stat(target).st_mode & 0o7777

            def write(f):
                f.write(out.encode("utf-8"))
                os.fchmod(f.fileno(), mode)  # the temporary file is 0600; keep the original's mode

            try:
                atomic_write(target, write)
            except OSError as exc:  # a read-only directory, a full disk: the user's to fix, not a bug
                raise MdpdslError(Diagnostic("E803", f"cannot write {args.file}: {exc.strerror or exc}")) from None
        return EXIT_OK
    sys.stdout.write(out)
    return EXIT_OK


# ---------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="mdpdsl",
        description="Compile, solve and decompose Markov decision processes written in the .mdp language.",
        epilog="Exit codes: 0 ok, 1 bad model or input, 2 bad command line, 3 not converged, 70 internal error.",
    )
    parser.add_argument("--version", action="version", version=f"mdpdsl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("check", help="parse and check a model", description="Parse and check a model; exit 0 if it is valid, 1 otherwise.")
    _add_model_args(p)
    p.add_argument("--json", action="store_true", help="print diagnostics as JSON")
    p.add_argument("--syntax-only", action="store_true",
                   help="only parse and resolve (skip the model checks that evaluate every state)")
    p.add_argument("--max-states", type=_max_states, default=50_000_000, metavar="N",
                   help="refuse to check models with more states (default 50,000,000)")

    p = sub.add_parser("compile", help="compile a model to sparse matrices",
                       description="Compile a model and report its size; optionally save it as .npz.")
    _add_model_args(p)
    p.add_argument("--reachable", action="store_true", help="only the states reachable from the initial distribution")
    p.add_argument("--max-states", type=_max_states, default=50_000_000, metavar="N",
                   help="refuse full builds with more states (default 50,000,000; 'none' for no limit)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("-o", "--output", metavar="FILE", help="write the compiled model (.npz) or, with --bilevel, a directory")
    p.add_argument("--bilevel", action="store_true", help="show the bi-level decomposition instead")
    p.add_argument("--graph", metavar="PNG", help="with --bilevel: draw the high-level decision graph")
    p.add_argument("--fidelity", default="exact", help="with --bilevel: exact, optimistic or declared")
    _add_executor_args(p, "with --bilevel: where the low-level solves run")

    p = sub.add_parser("fmt", help="pretty-print a model", description="Print a model in canonical form (comments kept).")
    p.add_argument("file", help="the .mdp model file")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-w", "--write", action="store_true", help="rewrite the file in place (atomically)")
    g.add_argument("--check", action="store_true", help="exit 1 if the file is not formatted")

    import importlib

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


#: Modules that add subcommands: each has ``register(subparsers)`` and
#: decorates its command functions with :func:`command`.
COMMAND_MODULES: tuple[str, ...] = ("mdpdsl.cli_solve", "mdpdsl.cli_bilevel", "mdpdsl.cli_ecosystem", "mdpdsl.cli_study",
                                     "mdpdsl.cli_experiment")


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return COMMANDS[args.command](args)
    except MdpdslError as exc:
        if getattr(args, "json", False) and args.command not in ("check",):
            sys.stdout.write(json.dumps({"ok": False, "diagnostics": [d.to_json() for d in exc.diagnostics]}, indent=2) + "\n")
        sys.stderr.write(render(exc.diagnostics, exc.sources) + "\n")
        return EXIT_ERROR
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
        sys.stderr.write(f"mdpdsl: internal error: {type(exc).__name__}: {exc}\n"
                         "This is a bug in mdpdsl. Set MDPDSL_DEBUG=1 to see the traceback, and please report it.\n")
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover - `python -m mdpdsl.cli`
    # Dispatch through the imported module: command modules register there, not in __main__.
    from mdpdsl.cli import main as _main

    sys.exit(_main())
