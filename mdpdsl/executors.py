"""Moved to :mod:`mdpdsl.parallel.executors`; this module keeps the old import path working."""

from .parallel.executors import (
    EXECUTORS,
    DaskExecutor,
    ModelSource,
    as_executor,
    data_files,
    is_thread_pool,
    make_executor,
    map_jobs,
    model_source,
)

__all__ = ["make_executor", "EXECUTORS", "map_jobs", "as_executor", "DaskExecutor", "ModelSource", "model_source",
           "is_thread_pool", "data_files"]
