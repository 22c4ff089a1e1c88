"""Documentation generated from the code itself, so that it cannot go stale.

:func:`cli_markdown` renders the command-line reference from the argparse
parser (:func:`mdpdsl.cli.build_parser`), including every command that a
module in :data:`mdpdsl.cli.COMMAND_MODULES` registers.  ``docs/cli.md`` is
its output, committed so that links to it work outside the site too, and kept
current by a test (``tests/docs/test_docs.py``); regenerate it with::

    python -m mdpdsl.cli.docgen cli > docs/cli.md

(``python -m mdpdsl.docgen cli``, the old path, works too).
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional

__all__ = ["cli_markdown", "subcommands"]


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommand parsers of ``parser``, by name, in registration order."""
    for action in parser._actions:  # argparse keeps no public accessor for these
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _help_of(parser: argparse.ArgumentParser, name: str) -> str:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                if choice.dest == name:
                    return choice.help or ""
    return ""


def _usage(p: argparse.ArgumentParser) -> str:
    """``p``'s usage line at a fixed width (argparse would follow the terminal's)."""
    saved = p.formatter_class
    p.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=100)
    try:
        return p.format_usage().strip()
    finally:
        p.formatter_class = saved


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _option_rows(p: argparse.ArgumentParser) -> list[str]:
    rows = []
    for a in p._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if a.option_strings:
            name = ", ".join(f"`{o}`" for o in a.option_strings)
            if a.nargs != 0:
                metavar = a.metavar or (("{" + ",".join(map(str, a.choices)) + "}") if a.choices else a.dest.upper())
                name += f" `{metavar}`"
        else:
            name = f"`{a.metavar or a.dest}`"
        help_text = (a.help or "") if a.help is not argparse.SUPPRESS else ""
        if "%" in help_text:  # argparse formats every help string: '%%' is a percent sign
            help_text = help_text % {"default": a.default, "prog": p.prog}
        extra = []
        if a.choices and a.option_strings:
            extra.append("one of " + ", ".join(f"`{c}`" for c in a.choices))
        if a.required and a.option_strings:
            extra.append("required")
        if isinstance(a, argparse._AppendAction) and "repeatable" not in help_text:
            extra.append("repeatable")
        desc = help_text + (" (" + "; ".join(extra) + ")" if extra else "")
        rows.append(f"| {_cell(name)} | {_cell(desc)} |")
    return rows


def cli_markdown(parser: Optional[argparse.ArgumentParser] = None) -> str:
    """The CLI reference as Markdown.

    Parameters
    ----------
    parser:
        The parser to document (default: :func:`mdpdsl.cli.build_parser`).

    Returns
    -------
    str
        The rules for the files commands write (:data:`~.common.OUTPUT_RULES`), then one
        section per subcommand with its usage, description and options.
    """
    if parser is None:
        from . import build_parser

        parser = build_parser()
    out = [
        "# CLI reference",
        "",
        "<!-- Generated from mdpdsl.cli.build_parser(); do not edit: python -m mdpdsl.cli.docgen cli > docs/cli.md -->",
        "",
        parser.description or "",
        "",
        "```text",
        _usage(parser),
        "```",
        "",
    ]
    if parser.epilog:
        out += [parser.epilog, ""]
    subs = subcommands(parser)
    out += ["| command | what it does |", "| --- | --- |"]
    out += [f"| [`{name}`](#mdpdsl-{name}) | {_cell(_help_of(parser, name))} |" for name in subs]
    out.append("")
    from .common import OPTION_RULES, OUTPUT_RULES

    out += ["## Files: outputs, inputs and modes", "", OUTPUT_RULES.rstrip(), ""]
    out += ["## Option values", "", OPTION_RULES.rstrip(), ""]
    for name, p in subs.items():
        out += _section(f"mdpdsl {name}", p)
        # Commands with their own subcommands (mdpdsl experiment tradeoff, ...): one section each.
        for sub_name, q in subcommands(p).items():
            out += _section(f"mdpdsl {name} {sub_name}", q)
    return "\n".join(out).rstrip() + "\n"


def _section(title: str, p: argparse.ArgumentParser) -> list[str]:
    out = [f"## {title}", ""]
    if p.description:
        out += [p.description, ""]
    out += ["```text", _usage(p), "```", ""]
    rows = _option_rows(p)
    if rows:
        out += ["| argument | meaning |", "| --- | --- |"] + rows + [""]
    if p.epilog:
        out += [p.epilog, ""]
    return out


def main(argv: Optional[list[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv != ["cli"]:
        sys.stderr.write("usage: python -m mdpdsl.docgen cli\n")
        return 2
    sys.stdout.write(cli_markdown())
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
