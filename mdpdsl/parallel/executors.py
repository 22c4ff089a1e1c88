"""Where independent work runs: ``concurrent.futures`` executors by name, and :func:`map_jobs`.

``local`` (the default) is a thread pool: numpy and the numba kernels release
the GIL, and nothing is copied.  ``processes`` is a process pool started with
*spawn* — forking a process whose numba kernels already ran under GNU OpenMP
is unsafe.  ``dask`` submits to a Dask cluster (``pip install 'mdpdsl[dask]'``):
a scheduler address (``tcp://HOST:PORT``) connects to a running cluster; with
no address a :class:`~dask.distributed.LocalCluster` of spawned worker
processes is started on 127.0.0.1.  Any other ``concurrent.futures.Executor``,
or a ``dask.distributed.Client``, can be passed in from Python (see
:func:`as_executor`).

Work sent to another process is a *job*: a small picklable object holding the
model text, its parameters and the contents of the data files it loads
(:class:`ModelSource`) — never compiled matrices.  The worker compiles and
solves, and returns only what the caller needs.  :func:`map_jobs` runs a
picklable function over jobs with any executor, returns the results in job
order, and turns every failure — a job that raised, a worker process that
died, a lost scheduler, a timeout — into an :class:`~mdpdsl.errors.MdpdslError`
naming the job, instead of a hang or a raw traceback.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import logging
import multiprocessing
import os
import posixpath
import re
import tempfile
import time
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

from ..errors import Diagnostic, MdpdslError, suggest

__all__ = ["make_executor", "EXECUTORS", "map_jobs", "as_executor", "DaskExecutor", "ModelSource", "model_source",
           "data_files", "is_thread_pool"]

EXECUTORS = ("local", "threads", "processes", "dask")

#: Exceptions (by class name) that mean the process running a job went away, not that the job failed.
_LOST = {"BrokenProcessPool", "BrokenExecutor", "KilledWorker", "CommClosedError", "FutureCancelledError",
         "CancelledError", "StreamClosedError"}


def make_executor(kind: str = "local", workers: Optional[int] = None, scheduler: Optional[str] = None) -> Executor:
    """An executor by name.

    Parameters
    ----------
    kind:
        ``local``/``threads`` (thread pool), ``processes`` (spawned process
        pool) or ``dask``.
    workers:
        Pool size (default: the number of cores); for ``dask`` without a
        scheduler, the number of local worker processes.
    scheduler:
        ``dask`` only: the scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
        Without one, a local cluster on 127.0.0.1 is started (and closed by
        ``shutdown()``).

    Raises
    ------
    MdpdslError
        ``E804`` unknown kind, ``workers`` below 1, a scheduler given to a
        non-dask executor, or dask not installed; ``E805`` the scheduler
        cannot be reached.
    """
    if scheduler is not None and kind != "dask":
        raise MdpdslError(Diagnostic("E804", f"a scheduler only applies to the 'dask' executor (not '{kind}')",
                                     hint="use kind='dask', or no scheduler"))
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise MdpdslError(Diagnostic("E804", f"workers must be a whole number >= 1, not {workers!r}"))
    n = workers or os.cpu_count() or 1
    if kind in ("local", "threads"):
        return ThreadPoolExecutor(max_workers=n)
    if kind == "processes":
        return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
    if kind == "dask":
        return DaskExecutor.connect(scheduler, workers=workers)
    raise MdpdslError(Diagnostic("E804", f"unknown executor '{kind}'", hint=suggest(kind, EXECUTORS),
                                 notes=(f"executors: {', '.join(EXECUTORS)}",)))


def _need_dask():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise MdpdslError(Diagnostic("E804", "--executor dask needs dask.distributed, which is not installed",
                                     hint="pip install 'mdpdsl[dask]'")) from None
    return distributed


class DaskExecutor(Executor):
    """A ``concurrent.futures`` executor over a ``dask.distributed.Client``.

    Tasks are submitted with ``pure=False`` (two identical jobs are two tasks;
    a resubmitted job never picks up an earlier task's cached result or
    error).  ``shutdown()`` closes the client — and the local cluster — only
    if this executor created them.
    """

    def __init__(self, client, *, own: bool = False, cluster=None):
        self.client = client
        self._own = own
        self._cluster = cluster
        self._ex = client.get_executor(pure=False)

    @classmethod
    def connect(cls, scheduler: Optional[str] = None, *, workers: Optional[int] = None,
                connect_timeout: float = 20.0) -> "DaskExecutor":
        """Connect to ``scheduler``, or start a local cluster of ``workers`` spawned processes on 127.0.0.1."""
        distributed = _need_dask()
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            # Worker logs stay quiet: a failing job surfaces as an MdpdslError, not a logged traceback.
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                               dashboard_address=None, silence_logs=logging.CRITICAL)
            return cls(distributed.Client(cluster), own=True, cluster=cluster)
        if not re.match(r"^[a-z]+://", scheduler):
            scheduler = "tcp://" + scheduler
        try:
            client = distributed.Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise MdpdslError(Diagnostic("E805", f"cannot reach the Dask scheduler at {scheduler}: {exc}",
                                         hint="start one with 'dask scheduler' and workers with "
                                              "'dask worker tcp://HOST:8786', then pass --scheduler tcp://HOST:8786")) from None
        return cls(client, own=True)

    def submit(self, fn, /, *args, **kwargs):
        return self._ex.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False):
        self._ex.shutdown(wait=wait and not cancel_futures)
        if self._own:
            self.client.close()
            if self._cluster is not None:
                self._cluster.close()


def as_executor(executor) -> Optional[Executor]:
    """Accept a ``concurrent.futures.Executor``, a ``dask.distributed.Client`` (wrapped), or ``None``."""
    if executor is None or isinstance(executor, Executor):
        return executor
    if type(executor).__name__ == "Client" and hasattr(executor, "get_executor"):
        return DaskExecutor(executor)
    raise MdpdslError(Diagnostic("E804", f"not an executor: {type(executor).__name__}",
                                 hint="pass a concurrent.futures.Executor, a dask.distributed.Client, or None"))


def is_thread_pool(executor) -> bool:
    """Whether jobs run in this process (so they may share memory instead of being shipped)."""
    return isinstance(executor, ThreadPoolExecutor)


# ---------------------------------------------------------------- running jobs


def map_jobs(fn: Callable, jobs: Sequence, executor=None, *, labels: Optional[Sequence[str]] = None,
             timeout: Optional[float] = None, progress: Optional[Callable[[int, int], None]] = None) -> list:
    """``[fn(job) for job in jobs]``, run with ``executor``; results in job order.

    Parameters
    ----------
    fn:
        A picklable (module-level) function of one job.
    jobs:
        Picklable jobs — ship model text and parameters (:class:`ModelSource`), not matrices.
    executor:
        Any ``concurrent.futures.Executor`` (e.g. :func:`make_executor`), a
        ``dask.distributed.Client``, or ``None`` for a thread pool on this machine.
    labels:
        A name for each job, used in error messages (default ``job 1``, ``job 2``, ...).
    timeout:
        Seconds to wait for all jobs (``None``: no limit).
    progress:
        ``progress(done, total)`` after each finished job.

    Raises
    ------
    MdpdslError
        The first failure, with the job's label: a job's own ``MdpdslError``
        (its diagnostics, plus a note naming the job), ``E805`` if a job raised
        anything else, its worker process died or the jobs timed out.  The
        remaining jobs are cancelled.
    """
    jobs = list(jobs)
    labels = list(labels) if labels is not None else [f"job {i + 1}" for i in range(len(jobs))]
    if len(labels) != len(jobs):
        raise ValueError("one label per job")
    if not jobs:
        return []
    ex = as_executor(executor)
    own = ex is None
    if own:
        ex = ThreadPoolExecutor(max_workers=max(1, min(len(jobs), os.cpu_count() or 1)))
    t_end = None if timeout is None else time.monotonic() + timeout
    futures: list = []
    try:
        try:
            futures = [ex.submit(fn, job) for job in jobs]
        except Exception as exc:
            raise _job_error(exc, labels[len(futures)], "could not be submitted") from exc
        index = {f: i for i, f in enumerate(futures)}
        results: list = [None] * len(jobs)
        pending = set(futures)
        done_count = 0
        while pending:
            left = None if t_end is None else max(0.0, t_end - time.monotonic())
            done, pending = cf.wait(pending, timeout=left, return_when=cf.FIRST_COMPLETED)
            if not done:
                names = ", ".join(labels[index[f]] for f in sorted(pending, key=index.get)[:5])
                raise MdpdslError(Diagnostic("E805", f"{len(pending)} of {len(jobs)} jobs did not finish within {timeout:g} s",
                                             notes=(f"still running: {names}",),
                                             hint="raise the timeout, or check that the workers are alive"))
            for f in sorted(done, key=index.get):
                i = index[f]
                try:
                    results[i] = f.result()
                except BaseException as exc:  # noqa: BLE001 - every failure becomes a diagnostic
                    if isinstance(exc, KeyboardInterrupt):
                        raise
                    raise _job_error(exc, labels[i]) from exc
                done_count += 1
                if progress is not None:
                    progress(done_count, len(jobs))
        return results
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        if own:
            ex.shutdown(wait=False, cancel_futures=True)


def _job_error(exc: BaseException, label: str, what: str = "failed") -> MdpdslError:
    if isinstance(exc, MdpdslError):
        diags = list(exc.diagnostics)
        diags[0] = dataclasses.replace(diags[0], notes=tuple(diags[0].notes) + (f"while running {label}",))
        return MdpdslError(diags, exc.sources)
    name = type(exc).__name__
    if name in _LOST or isinstance(exc, cf.BrokenExecutor):
        return MdpdslError(Diagnostic(
            "E805", f"the worker running {label} died or was lost ({name}: {exc})".replace(" ()", ""),
            hint="a worker killed by the system (often out of memory) or a lost connection ends like this; "
                 "check the workers' memory and logs, then rerun"))
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] == "mdpdsl":
        return MdpdslError(Diagnostic("E805", f"{label} {what}: the worker cannot import mdpdsl",
                                      hint="install the same mdpdsl version on every worker: pip install 'mdpdsl[dask]'"))
    return MdpdslError(Diagnostic("E805", f"{label} {what} on a worker: {name}: {exc}",
                                  hint="this looks like a bug in mdpdsl or in the job function; "
                                       "run it with --executor local and MDPDSL_DEBUG=1 to see the traceback"))


# ---------------------------------------------------------------- what travels: model text, parameters, data files


@dataclass
class ModelSource:
    """A model as it travels to a worker: its text, parameters and the data files it loads.

    ``files`` maps each data-file path as written in the model (after
    ``{param}`` substitution; relative to the model's directory) to its bytes,
    so workers need no shared file system.  Absolute paths are not shipped:
    they must exist on the workers.  With ``data_root``, every data file the
    worker reads must resolve inside it (or be one of the shipped files).
    """

    text: str
    path: str = "<string>"
    params: dict = field(default_factory=dict)
    base_dir: Optional[str] = None
    files: dict = field(default_factory=dict)
    data_root: Optional[str] = None

    def check(self, params: Optional[dict] = None):
        """Resolve the model (with ``params`` overriding :attr:`params`) on this machine."""
        from ..compiler import check

        p = dict(self.params)
        p.update(params or {})
        root = self.data_root
        if not self.files:
            return check(self.text, path=self.path, params=p, base_dir=self.base_dir, data_root=root)
        with tempfile.TemporaryDirectory(prefix="mdpdsl-job-") as tmp:
            depth = max((_parent_depth(rel) for rel in self.files), default=0)
            base = Path(tmp, *(["d"] * depth))
            for rel, data in self.files.items():
                dest = base / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_bytes(data)
            try:  # the shipped files were checked against the data root where they were read
                return check(self.text, path=self.path, params=p, base_dir=base,
                             data_root=None if root is None else [tmp, root])
            except MdpdslError as exc:
                # A data file that was not shipped (e.g. its path uses a derived parameter):
                # fall back to the worker's own file system, where the caller's directory may be shared.
                if not any(d.code == "E502" for d in exc.diagnostics) or not self.base_dir or not Path(self.base_dir).is_dir():
                    raise
        return check(self.text, path=self.path, params=p, base_dir=self.base_dir, data_root=root)


def _parent_depth(rel: str) -> int:
    parts = posixpath.normpath(rel.replace(os.sep, "/")).split("/")
    n = 0
    while n < len(parts) and parts[n] == "..":
        n += 1
    return n


def model_source(model_ir, params: Optional[dict] = None) -> ModelSource:
    """The :class:`ModelSource` of a resolved model: its text, parameters, and the data files it read.

    ``params`` (default: the model's resolved parameters) are the values the
    worker passes to the compiler.  The files are those the resolver recorded
    (:attr:`~mdpdsl.ir.ModelIR.data_files`), read again from where it read them.

    Raises
    ------
    MdpdslError
        ``E502`` if a data file's bytes changed since the model was resolved
        (the workers would compile a different model from this one).
    """
    path = model_ir.path
    base_dir = str(Path(path).resolve().parent) if path not in ("", "<string>") and Path(path).exists() else os.getcwd()
    p = dict(model_ir.params) if params is None else dict(params)
    return ModelSource(model_ir.text, path, p, base_dir, data_files(model_ir))


def data_files(model, params: Optional[dict] = None, base_dir: Optional[str] = None, *, data_root=None) -> dict:
    """``{path as written, {param} substituted: bytes}`` of the relative data files a model loads.

    ``model`` is a resolved ``ModelIR``: without ``params``, the files its
    resolver read (:attr:`~mdpdsl.ir.ModelIR.data_files`, checked against
    their SHA-256); with ``params``, the paths it loads filled in with those
    parameters instead, read below ``base_dir`` (files that do not exist
    there are left out).  ``model`` may also be a parsed model
    (:class:`mdpdsl.ast.Model`), whose ``load`` paths are filled in the same way.

    Raises
    ------
    MdpdslError
        ``E806`` with ``data_root`` (a directory, or several), for a path filled in with
        ``params`` that does not resolve inside it; ``E502`` as for :func:`model_source`.
    """
    from .. import ast
    from ..resolve.datafiles import fill_path_params, within_data_root

    if params is None:
        return _recorded_files(model)
    if isinstance(model, ast.Model):
        written = [i.value.path for i in model.items if isinstance(i, ast.ConstDecl) and isinstance(i.value, ast.Load)]
    else:
        written = [r.written for r in model.data_files.values()]
    out = {}
    for w in written:
        rel = fill_path_params(w, params)
        f = Path(rel) if Path(rel).is_absolute() else Path(base_dir) / rel
        if data_root is not None and not within_data_root(f, data_root):
            raise MdpdslError(Diagnostic("E806", f"data file outside the data root: {rel}",
                                         notes=(f"it resolves to {os.path.realpath(f)}",)))
        if Path(rel).is_absolute() or rel in out:
            continue
        if f.is_file():
            out[rel] = f.read_bytes()
    return out


def _recorded_files(model_ir) -> dict:
    out = {}
    for rel, record in model_ir.data_files.items():
        f = Path(record.resolved)
        if Path(rel).is_absolute() or not f.is_file():
            continue  # absolute paths must exist on the workers; a vanished file is the worker's E502
        data = f.read_bytes()
        if hashlib.sha256(data).hexdigest() != record.sha256:
            raise MdpdslError(Diagnostic("E502", f"data file changed since the model was checked: {rel}",
                                         notes=(f"it is {record.resolved}",),
                                         hint="check the model again, then ship it"))
        out[rel] = data
    return out
