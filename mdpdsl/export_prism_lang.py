"""Moved to :mod:`mdpdsl.interop.prism_lang`; this module keeps the old import path working."""

from .interop.prism_lang import export_prism_lang, prism_program

__all__ = ["export_prism_lang", "prism_program"]
