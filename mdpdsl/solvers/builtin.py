"""Importing this module registers the built-in backends."""

from . import exact  # noqa: F401
from . import td  # noqa: F401
from . import mpi  # noqa: F401  (mpi4py is imported only when an MPI backend runs)
