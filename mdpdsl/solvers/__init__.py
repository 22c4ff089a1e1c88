"""Solver backends behind one interface (see :mod:`mdpdsl.solvers.base`).

>>> from mdpdsl.solvers import solve
>>> policy = solve(model, backend="backward")    # doctest: +SKIP
"""

from .base import Backend, SolveOptions
from .registry import backends, get_backend, register, solve

__all__ = ["Backend", "SolveOptions", "backends", "get_backend", "register", "solve"]
