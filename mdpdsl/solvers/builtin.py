"""Importing this module registers the built-in backends."""

from . import exact  # noqa: F401
from . import td  # noqa: F401
