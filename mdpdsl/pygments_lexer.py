"""Moved to :mod:`mdpdsl.interop.pygments_lexer`; this module keeps the old import path working."""

from .interop.pygments_lexer import MdpLexer

__all__ = ["MdpLexer"]
