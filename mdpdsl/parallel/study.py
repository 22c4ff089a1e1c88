"""Parameter studies: solve one model at many parameter points, with any executor.

Each point is a :class:`StudyJob` — the model's text, its data files and the
point's parameters (:class:`~mdpdsl.parallel.executors.ModelSource`), never matrices.
The worker compiles and solves, and returns one small :class:`dict` per point
(the solver's summary, the state count and SHA-256 digests of the value and
action arrays, so results from different executors can be compared exactly
without shipping the arrays back).  Points run through
:func:`mdpdsl.parallel.executors.map_jobs`, so a failing point or a dead worker is an
:class:`~mdpdsl.errors.MdpdslError` naming the point.

>>> from mdpdsl.parallel.study import study                         # doctest: +SKIP
>>> rows = study("examples/rover_visit.mdp", {"N": [10, 20, 30]})   # doctest: +SKIP
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write, dumps_json
from .executors import ModelSource, data_files, map_jobs, model_source

__all__ = ["StudyJob", "run_study_job", "study", "points", "write_results"]


@dataclass
class StudyJob:
    """One point of a study: what travels to the worker."""

    source: ModelSource
    params: dict  # this point's parameter values (override the source's)
    backend: str = "auto"
    tol: Optional[float] = None
    max_iter: Optional[int] = None
    seed: int = 0
    max_states: Optional[int] = 50_000_000
    reachable: bool = False
    extra: dict = field(default_factory=dict)


def run_study_job(job: StudyJob) -> dict:
    """Compile and solve one point (runs on a worker); returns its summary row."""
    from ..lower import compile_ir
    from ..solvers.registry import choose_backend, get_backend, solve

    t0 = time.perf_counter()
    mir = job.source.check(job.params)
    name = choose_backend(mir) if job.backend == "auto" else job.backend
    b = get_backend(name)
    build = 0.0
    opts = dict(tol=job.tol, max_iter=job.max_iter, seed=job.seed, **job.extra)
    if b.streaming and not job.reachable:
        policy = solve(mir, name, max_states=job.max_states, **opts)
    else:
        model = compile_ir(mir, reachable=job.reachable, max_states=job.max_states)
        build = model.build_seconds
        policy = solve(model, name, **opts)
    row = {"params": dict(job.params), "model": mir.name, "states": int(policy.n_states), **policy.summary(),
           "build_seconds": build, "job_seconds": time.perf_counter() - t0,
           "values_sha256": _digest(policy.values), "actions_sha256": _digest(policy.actions)}
    return row


def _digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(str(a.dtype).encode() + b"|")
    h.update(a.tobytes())
    return h.hexdigest()


def points(vary: Mapping[str, Sequence]) -> list[dict]:
    """The cartesian product of the varied parameters, the last one varying fastest."""
    names = list(vary)
    for n in names:
        if len(vary[n]) == 0:
            raise MdpdslError(Diagnostic("E804", f"--vary {n}: no values", hint=f"for example --vary {n}=10,20,30"))
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(list(vary[n]) for n in names))]


def study(model, vary: Mapping[str, Sequence], *, params: Optional[Mapping] = None, backend: str = "auto",
          executor=None, tol: Optional[float] = None, max_iter: Optional[int] = None, seed: int = 0,
          max_states: Optional[int] = 50_000_000, reachable: bool = False, timeout: Optional[float] = None,
          progress=None, data_root=None, **extra) -> list[dict]:
    """Solve ``model`` at every point of ``vary`` (cartesian product); one result row per point, in order.

    Parameters
    ----------
    model:
        A ``.mdp`` path, or a resolved ``ModelIR`` (its text and data files travel).
    vary:
        Parameter name -> values, e.g. ``{"N": [10, 20, 30]}``.
    params:
        Parameters fixed for every point.
    backend, tol, max_iter, seed, max_states, reachable, **extra:
        As for ``mdpdsl solve``.
    executor:
        Any ``concurrent.futures.Executor``, a ``dask.distributed.Client``, or
        ``None`` (a thread pool on this machine); see :mod:`mdpdsl.parallel.executors`.
    timeout:
        Seconds to wait for all points.
    data_root:
        For models you do not trust: a directory every data file must resolve
        inside, at every point (``E806`` otherwise; see :func:`mdpdsl.compiler.check`).

    Raises
    ------
    MdpdslError
        The model's own errors (checked here first at the fixed parameters, and
        on the worker at each point, with a note naming the point), or ``E805``
        if a worker died (see :func:`~mdpdsl.parallel.executors.map_jobs`).
    """
    from ..compiler import check_file
    from ..ir import ModelIR

    fixed = {k: v for k, v in (params or {}).items()}
    overlap = sorted(set(fixed) & set(vary))
    if overlap:
        raise MdpdslError(Diagnostic("E804", f"parameter {overlap[0]} is both fixed (params) and varied (vary)"))
    mir = model if isinstance(model, ModelIR) else check_file(model, fixed, data_root=data_root)
    src = dataclasses.replace(model_source(mir, params=fixed), data_root=data_root)
    pts = points(vary)
    jobs = []
    for p in pts:
        # Data-file paths may name a varied parameter: ship each point's own files.
        files = data_files(mir, {**mir.params, **p}, src.base_dir, data_root=data_root) if src.files else {}
        jobs.append(StudyJob(dataclasses.replace(src, files=files), p, backend, tol, max_iter, seed, max_states,
                             reachable, dict(extra)))
    labels = ["the point " + ", ".join(f"{k}={v}" for k, v in p.items()) for p in pts]
    return map_jobs(run_study_job, jobs, executor, labels=labels, timeout=timeout, progress=progress)


COLUMNS = ("states", "value_at_init", "iterations", "converged", "backend", "solve_seconds", "build_seconds",
           "job_seconds", "values_sha256")


def write_results(rows: list[dict], path: Union[str, os.PathLike]) -> Path:
    """Write study rows to ``.json`` (everything) or ``.csv`` (one column per parameter, then :data:`COLUMNS`), atomically."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        text = dumps_json(rows) + "\n"
    elif path.suffix.lower() == ".csv":
        names = list(rows[0]["params"]) if rows else []
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(names + list(COLUMNS))
        for r in rows:
            w.writerow([r["params"][n] for n in names] + [_cell(r.get(c)) for c in COLUMNS])
        text = buf.getvalue()
    else:
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: use a .json or .csv file name"))
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def _cell(v):
    if isinstance(v, float):
        return repr(v)
    return v
