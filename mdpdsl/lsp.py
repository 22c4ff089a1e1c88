"""Moved to :mod:`mdpdsl.interop.lsp`; this module keeps the old import path working."""

from .interop.lsp import (
    VALIDATE_MAX_STATES,
    Analysis,
    Definition,
    analyse,
    build_server,
    serve,
)

__all__ = ["Analysis", "analyse", "build_server", "serve", "VALIDATE_MAX_STATES", "Definition"]
