"""CLI commands that connect mdpdsl to other tools: ``export`` (PRISM, Storm) and ``lsp`` (editors)."""

from __future__ import annotations

import argparse
import sys

from .cli import EXIT_ERROR, EXIT_OK, Progress, _add_model_args, _max_states, command, emit_json, parse_params
from .errors import Diagnostic, MdpdslError


def register(sub) -> None:
    """Add the ``export`` and ``lsp`` subcommands to the ``mdpdsl`` parser."""
    from .export import FORMATS

    p = sub.add_parser(
        "export", help="export a model for PRISM or Storm",
        description="Write a model in a model checker's format for cross-checking: PRISM explicit files (prism), "
                    "Storm's DRN (drn) or a PRISM-language module (prism-lang).  Terminal states get a zero-reward "
                    "self-loop labelled 'terminal'; rewards are exact state-action rewards; mdpdsl's discounted optimum "
                    "is Storm's R{\"reward\"}max=? [ Cdiscount=GAMMA ] (written to a .props file).",
        epilog="FILE may also be a compiled .npz model (not with prism-lang, which needs the source).")
    _add_model_args(p)
    p.add_argument("--format", "-f", required=True, choices=FORMATS, help="the output format")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory (created if missing), or a .drn / .prism file for drn / prism-lang")
    p.add_argument("--rewards", choices=("transition", "state"), default=None,
                   help="with --format prism: write .trew transition rewards (default, always exact) or .srew state "
                        "rewards (only if the reward does not depend on the action)")
    p.add_argument("--reachable", action="store_true", help="export only the states reachable from the initial distribution")
    p.add_argument("--max-states", type=_max_states, default=50_000_000, metavar="N",
                   help="refuse full builds with more states (default 50,000,000; 'none' for no limit)")
    p.add_argument("--json", action="store_true", help="print the written files as JSON")

    p = sub.add_parser(
        "lsp", help="run the language server (for editors)",
        description="Run the .mdp language server on stdin/stdout (Language Server Protocol): live diagnostics from "
                    "the compiler, hover with a component's domain and the model's state count, go-to-definition.  "
                    "Needs the 'lsp' extra: pip install 'mdpdsl[lsp]'.")
    p.add_argument("--stdio", action="store_true", help="use stdin/stdout (the default; accepted for editor configs)")


@command("export")
def cmd_export(args: argparse.Namespace) -> int:
    from .export import export

    if args.file.endswith(".npz"):
        if args.param or args.reachable:
            raise MdpdslError(Diagnostic("E804", "-p and --reachable need a .mdp source, not a compiled .npz model"))
        from .model import load

        model = load(args.file)
    else:
        from .compiler import compile_file

        bar = Progress("compiling")
        try:
            model = compile_file(args.file, parse_params(args.param), reachable=args.reachable,
                                 max_states=args.max_states, progress=bar)
        finally:
            bar.close()
    options = {} if args.rewards is None else {"rewards": args.rewards}
    files = export(model, args.format, args.output, **options)
    if args.json:
        emit_json({"format": args.format, "states": model.n_states, "files": {k: str(v) for k, v in files.items()}})
    else:
        for kind, path in files.items():
            print(f"wrote {path}")
    return EXIT_OK


@command("lsp")
def cmd_lsp(args: argparse.Namespace) -> int:
    try:
        from .lsp import serve
    except ImportError as exc:
        sys.stderr.write(f"mdpdsl lsp needs the 'lsp' extra ({exc.name} is missing): pip install 'mdpdsl[lsp]'\n")
        return EXIT_ERROR
    serve()
    return EXIT_OK
