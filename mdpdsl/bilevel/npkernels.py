"""The exact bi-level kernels in numpy (the same functions as :mod:`.kernels`, see :mod:`.engines`)."""

from __future__ import annotations

from .layout import UNKNOWN, Dims, FlatStep, Opts, Steps, new_memo, new_table  # noqa: F401
from .nphigh import *  # noqa: F401,F403
from .nplow import *  # noqa: F401,F403
