"""Moved to :mod:`mdpdsl.cli.docgen`; this module keeps the old import path and ``python -m mdpdsl.docgen cli`` working."""

import sys

from .cli.docgen import cli_markdown, main, subcommands

__all__ = ["cli_markdown", "subcommands", "main"]

if __name__ == "__main__":  # pragma: no cover - python -m mdpdsl.docgen cli
    sys.exit(main())
