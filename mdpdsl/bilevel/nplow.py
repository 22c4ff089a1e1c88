"""numpy engine, low-level side: the flat step, the low levels' solves and the option models
(the functions of the same names in :mod:`.kernels`; see :mod:`.engines`)."""

from __future__ import annotations

__all__: list = []
