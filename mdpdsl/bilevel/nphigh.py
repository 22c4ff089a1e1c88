"""numpy engine, high-level side: the high level's table, the controller and plans
(the functions of the same names in :mod:`.kernels`; see :mod:`.engines`)."""

from __future__ import annotations

__all__: list = []
