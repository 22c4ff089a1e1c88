"""``mdpdsl check``, ``mdpdsl compile`` and ``mdpdsl fmt``: a model's text, its checks and its matrices."""

from __future__ import annotations

import os
import sys
import time

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write
from .bilevel import compile_bilevel
from .common import (
    EXIT_ERROR,
    EXIT_OK,
    Progress,
    add_executor_args,
    add_force_arg,
    add_max_states_arg,
    add_model_args,
    check_outputs,
    command,
    emit_diagnostics_json,
    emit_json,
    fmt_count,
    parse_params,
    peak_memory_mb,
    refuse_without,
)


def register(sub) -> None:
    """Add the ``check``, ``compile`` and ``fmt`` subcommands to the ``mdpdsl`` parser."""
    p = sub.add_parser("check", help="parse and check a model", description="Parse and check a model; exit 0 if it is valid, 1 otherwise.")
    add_model_args(p)
    p.add_argument("--json", action="store_true", help="print diagnostics as JSON")
    p.add_argument("--syntax-only", action="store_true",
                   help="only parse and resolve (skip the model checks that evaluate every state)")
    add_max_states_arg(p, "refuse to check models with more states (default 50,000,000)")

    p = sub.add_parser("compile", help="compile a model to sparse matrices",
                       description="Compile a model and report its size; optionally save it as .npz.")
    add_model_args(p)
    p.add_argument("--reachable", action="store_true", help="only the states reachable from the initial distribution")
    add_max_states_arg(p, "refuse full builds with more states (default 50,000,000; 'none' for no limit)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("-o", "--output", metavar="FILE", help="write the compiled model (.npz) or, with --bilevel, a directory")
    p.add_argument("--bilevel", action="store_true", help="show the bi-level decomposition instead")
    p.add_argument("--graph", metavar="PNG", help="with --bilevel: draw the high-level decision graph")
    p.add_argument("--fidelity", default=None, help="with --bilevel: exact (default), optimistic or declared")
    add_executor_args(p, "with --bilevel: where the low-level solves run")
    add_force_arg(p)

    p = sub.add_parser("fmt", help="pretty-print a model",
                       description="Print a model in canonical form (comments kept).  FILE '-' reads the model from "
                                   "stdin and writes the formatted text to stdout (for editors' formatter hooks).")
    p.add_argument("file", help="the .mdp model file, or - for stdin")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-w", "--write", action="store_true", help="rewrite the file in place (atomically)")
    g.add_argument("--check", action="store_true", help="exit 1 if the file is not formatted")


@command("check")
def cmd_check(args) -> int:
    """Parse, resolve and (unless ``--syntax-only``) run the model checks over every state."""
    from ..compiler import check_file
    from ..lower import validate

    try:
        mir = check_file(args.file, parse_params(args.param))
        if not args.syntax_only:
            validate(mir, max_states=args.max_states)
    except MdpdslError as exc:
        if args.json:
            emit_diagnostics_json(exc)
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
    """Compile to sparse matrices and report the size (or, with ``--bilevel``, the decomposition)."""
    from ..compiler import check_file
    from ..lower import compile_ir

    refuse_without(args, "--bilevel", "graph", "fidelity", "executor", "scheduler")
    t0 = time.perf_counter()
    mir = check_file(args.file, parse_params(args.param))
    if args.bilevel:
        return compile_bilevel(args, mir)
    check_outputs(args.output)
    with Progress("compiling") as bar:
        model = compile_ir(mir, reachable=args.reachable, max_states=args.max_states, progress=bar)
    total = time.perf_counter() - t0
    out = model.save(args.output) if args.output else None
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
    """Print the canonical form, check that the file has it (``--check``) or rewrite it (``-w``)."""
    from ..compiler import read_source
    from ..fmt import format_model
    from ..parse import parse

    stdin = args.file == "-"
    if stdin and args.write:
        raise MdpdslError(Diagnostic("E804", "fmt -w needs a file; with '-' the formatted text goes to stdout"))
    text = _read_stdin() if stdin else read_source(args.file)
    name = "<stdin>" if stdin else args.file
    out = format_model(parse(text, name))
    if args.check:
        if out != text:
            print(f"{name}: would be reformatted", file=sys.stderr)
            return EXIT_ERROR
        return EXIT_OK
    if args.write:
        if out != text:
            _rewrite_in_place(args.file, out)
        return EXIT_OK
    sys.stdout.write(out)
    return EXIT_OK


def _read_stdin() -> str:
    """The model text on stdin (UTF-8, a byte-order mark allowed, newlines as written)."""
    data = sys.stdin.buffer.read() if hasattr(sys.stdin, "buffer") else sys.stdin.read().encode("utf-8")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot read stdin: {exc}")) from None


def _rewrite_in_place(path: str, text: str) -> None:
    """Replace ``path``'s contents atomically, through a symlink (not over it); the file keeps its mode.

    The one write that replaces an input on purpose (``in_place``); a read-only
    directory or a full disk is an ``E803`` diagnostic.
    """
    atomic_write(os.path.realpath(path), lambda f: f.write(text.encode("utf-8")), in_place=True)
