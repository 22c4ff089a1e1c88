"""CLI commands that connect mdpdsl to other tools: ``export`` (PRISM, Storm) and ``lsp`` (editors)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import Diagnostic, MdpdslError
from ..files import ensure_directory
from .common import (
    EXIT_ERROR,
    EXIT_OK,
    Progress,
    add_data_root_arg,
    add_force_arg,
    add_max_states_arg,
    add_model_args,
    check_outputs,
    command,
    data_root,
    emit_json,
    parse_params,
)


def register(sub) -> None:
    """Add the ``export`` and ``lsp`` subcommands to the ``mdpdsl`` parser."""
    from ..interop.export import FORMATS

    p = sub.add_parser(
        "export", help="export a model for PRISM or Storm",
        description="Write a model in a model checker's format for cross-checking: PRISM explicit files (prism), "
                    "the same in the dialect Storm's explicit parser reads (storm-explicit), Storm's DRN (drn) or a "
                    "PRISM-language module (prism-lang).  Terminal states get a zero-reward self-loop labelled "
                    "'terminal'; every format has the labels init, terminal, goal and goal_TARGET (with goals) and the "
                    "model's own; rewards are exact state-action rewards; mdpdsl's discounted optimum is Storm's "
                    "R{\"reward\"}max=? [ Cdiscount=GAMMA ] (written to a .props file).",
        epilog="FILE may also be a compiled .npz model (not with prism-lang, which needs the source).")
    add_model_args(p)
    p.add_argument("--format", "-f", required=True, choices=FORMATS, help="the output format")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output directory (created if missing), or a .drn / .prism file for drn / prism-lang")
    p.add_argument("--rewards", choices=("transition", "state"), default=None,
                   help="with --format prism or storm-explicit: write .trew transition rewards (default, always exact) "
                        "or .srew state rewards (only if the reward does not depend on the action)")
    p.add_argument("--reward-shift", action="store_true",
                   help="with --format storm-explicit, whose parser refuses negative rewards: add -min(R) to every "
                        "reward, which adds -min(R) / (1 - discount) to every value (recorded in the .props and .json)")
    p.add_argument("--reachable", action="store_true", help="export only the states reachable from the initial distribution")
    add_max_states_arg(p, "refuse full builds with more states (default 50,000,000; 'none' for no limit)")
    p.add_argument("--json", action="store_true", help="print the written files as JSON")
    add_force_arg(p)

    p = sub.add_parser(
        "lsp", help="run the language server (for editors)",
        description="Run the .mdp language server on stdin/stdout (Language Server Protocol): live diagnostics from "
                    "the compiler, hover with a component's domain and the model's state count, go-to-definition, "
                    "completion, formatting, document symbols, references, rename and semantic tokens.  "
                    "Needs the 'lsp' extra: pip install 'mdpdsl[lsp]'.")
    p.add_argument("--stdio", action="store_true", help="use stdin/stdout (the default; accepted for editor configs)")
    add_data_root_arg(p, "for documents you do not trust")


@command("export")
def cmd_export(args: argparse.Namespace) -> int:
    """Compile the model (or load a compiled ``.npz``) and write it in ``--format``."""
    from ..interop.export import export

    if args.file.endswith(".npz"):
        if args.param or args.reachable:
            raise MdpdslError(Diagnostic("E804", "-p and --reachable need a .mdp source, not a compiled .npz model"))
        from ..model import load

        model = load(args.file)
    else:
        from ..compiler import compile_file

        with Progress("compiling") as bar:
            model = compile_file(args.file, parse_params(args.param), reachable=args.reachable,
                                 max_states=args.max_states, progress=bar)
    if Path(args.output).suffix in (".drn", ".prism", ".nm"):  # a file; a directory's files are checked as written
        ensure_directory(Path(args.output).parent)  # created if missing, as the help says
        check_outputs(args.output)
    options = {"rewards": args.rewards, "reward_shift": args.reward_shift}
    files = export(model, args.format, args.output, **options)
    if args.json:
        emit_json({"format": args.format, "states": model.n_states, "files": {k: str(v) for k, v in files.items()}})
    else:
        for path in files.values():
            print(f"wrote {path}")
    return EXIT_OK


@command("lsp")
def cmd_lsp(args: argparse.Namespace) -> int:
    """Serve the language server on stdin/stdout (needs the ``lsp`` extra)."""
    try:
        import lsprotocol  # noqa: F401 - the server imports them when it starts; fail here, with the hint
        import pygls  # noqa: F401

        from ..interop.lsp import serve
    except ImportError as exc:
        sys.stderr.write(f"mdpdsl lsp needs the 'lsp' extra ({exc.name} is missing): pip install 'mdpdsl[lsp]'\n")
        return EXIT_ERROR
    serve(data_root=data_root(args))
    return EXIT_OK
