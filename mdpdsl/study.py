"""Moved to :mod:`mdpdsl.parallel.study`; this module keeps the old import path working."""

from .parallel.study import (
    COLUMNS,
    StudyJob,
    points,
    run_study_job,
    study,
    write_results,
)

__all__ = ["StudyJob", "run_study_job", "study", "points", "write_results", "COLUMNS"]
