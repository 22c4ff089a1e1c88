"""The exact bi-level kernels in numpy (the same functions as :mod:`.kernels`, see :mod:`.engines`)."""

from __future__ import annotations

from .layout import UNKNOWN, Dims, FlatStep, Opts, Steps, new_lazy, new_memo, new_table  # noqa: F401
from .nphigh import *  # noqa: F401,F403
from .nplow import *  # noqa: F401,F403


def __getattr__(name):
    # While the port is under way: what is not written in numpy yet comes from the numba kernels.
    from . import kernels

    return getattr(kernels, name)
