"""Moved to :mod:`mdpdsl.parallel.memory`; this module keeps the old import path working."""

from .parallel.memory import (
    Estimate,
    check_memory,
    estimate,
    parse_size,
    physical_memory,
)

__all__ = ["Estimate", "estimate", "physical_memory", "check_memory", "parse_size"]
