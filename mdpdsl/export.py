"""Moved to :mod:`mdpdsl.interop` (``export``, ``prism``, ``drn``, ``naming``); this module keeps the old import path working."""

from .interop.drn import export_drn
from .interop.export import FORMATS, export
from .interop.naming import (
    PRISM_KEYWORDS,
    REWARD_NAME,
    TERMINAL_LABEL,
    action_labels,
    prism_identifier,
    storm_property,
    variable_names,
)
from .interop.prism import export_prism

__all__ = ["FORMATS", "export", "export_prism", "export_drn", "storm_property", "prism_identifier", "variable_names",
           "action_labels", "TERMINAL_LABEL", "REWARD_NAME", "PRISM_KEYWORDS"]
