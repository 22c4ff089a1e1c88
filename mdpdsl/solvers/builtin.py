"""The backends that ship with mdpdsl (the registry loads them on first use)."""

from __future__ import annotations


def builtin_backends() -> tuple:
    """The built-in :class:`~mdpdsl.solvers.base.Backend` classes, in the order ``mdpdsl backends`` lists them."""
    from . import exact, mpi, td  # mpi4py itself is imported only when an MPI backend runs

    return exact.BACKENDS + td.BACKENDS + mpi.BACKENDS
