"""Where independent work runs: ``concurrent.futures`` executors by name.

``local`` (the default) is a thread pool: numpy and the numba kernels release
the GIL, and nothing is copied.  ``processes`` is a process pool started with
*spawn* — forking a process whose numba kernels already ran under GNU OpenMP
is unsafe.  Any other ``concurrent.futures.Executor`` (e.g. a Dask client's
``get_executor()``) can be passed in from Python.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Optional

from .errors import Diagnostic, MdpdslError, suggest

__all__ = ["make_executor", "EXECUTORS"]

EXECUTORS = ("local", "threads", "processes")


def make_executor(kind: str = "local", workers: Optional[int] = None) -> Executor:
    """An executor by name: ``local``/``threads`` (thread pool) or ``processes`` (spawned process pool)."""
    n = workers or os.cpu_count() or 1
    if kind in ("local", "threads"):
        return ThreadPoolExecutor(max_workers=n)
    if kind == "processes":
        return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
    raise MdpdslError(Diagnostic("E804", f"unknown executor '{kind}'", hint=suggest(kind, EXECUTORS),
                                 notes=(f"executors: {', '.join(EXECUTORS)}",)))
