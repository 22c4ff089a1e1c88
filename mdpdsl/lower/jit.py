"""Generated kernels at run time: when to use them, the on-disk cache, and running them on threads.

A model's kernel module (:mod:`mdpdsl.lower.codegen`) is written to the
``kernels`` directory of the cache (:mod:`mdpdsl.cache`: ``$MDPDSL_CACHE_DIR``,
else ``~/.cache/mdpdsl``) as ``k<hash>.py``, the hash being that of its source
(which is a function of the IR), and imported from there; numba compiles its
functions with ``cache=True``, so their machine code is cached next to it in
``__pycache__`` and a later process (or another model with the same IR)
loads it instead of compiling.  Files are written to a temporary name and
linked into place, so processes that race to write the same kernel are safe:
the first one's file stays, the same bytes, and numba's own cache files are
written atomically too.  Without a usable cache directory the kernels are
written to a private temporary directory (and compiled in every process).

``MDPDSL_KERNELS`` chooses: ``auto`` (default) uses kernels for models with
at least :data:`KERNEL_MIN_ENTRIES` (state, action, outcome) entries — below
that, importing numba and loading the cached code costs more than the numpy
evaluator takes —, ``always`` for every model the generator supports (the
tests use it), ``never`` for none.  ``MDPDSL_THREADS`` sets how many threads
run a kernel over a range of states (default: the CPUs this process may use).
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional, Sequence

import numpy as np

from .. import cache
from .llvmpages import release_llvm_pages

if TYPE_CHECKING:
    from . import codegen

__all__ = ["KERNEL_MIN_ENTRIES", "Kernels", "KernelFailure", "setting", "wanted", "load", "load_step", "threads", "split",
           "run_chunks", "run_flagged", "declined", "new_bad", "prepare_numba"]

#: In ``auto`` mode, models with fewer (state, action, outcome) entries than this use the numpy evaluator.
KERNEL_MIN_ENTRIES = 1 << 20

_SETTINGS = ("auto", "always", "never")
_LOCK = threading.Lock()
_LOADED: dict[str, tuple] = {}  # key -> (module, path)
_DECLINED: dict[str, str] = {}
_FAILED: dict[str, str] = {}  # kernel key -> why numba could not compile or load it
_SOURCES: dict[int, tuple] = {}  # id(ModelIR) -> (weak reference, KernelSource or Unsupported)
_STEP_SOURCES: dict[int, tuple] = {}  # id(ModelIR) -> (weak reference, goals, numberings, KernelSource or Unsupported)
_POOL = None
_POOL_SIZE = 0
_NUMBA_READY = False


def setting(explicit: Optional[str] = None) -> str:
    """``auto``, ``always`` or ``never``: ``explicit`` if given, else ``$MDPDSL_KERNELS`` (default ``auto``)."""
    value = (explicit if explicit is not None else os.environ.get("MDPDSL_KERNELS", "auto")).strip().lower()
    if value in ("1", "true", "yes", "on"):
        value = "always"
    elif value in ("0", "false", "no", "off"):
        value = "never"
    if value not in _SETTINGS:
        raise ValueError(f"kernels must be one of {', '.join(_SETTINGS)}, not {value!r}")
    return value


def wanted(low, explicit: Optional[str] = None) -> bool:
    """Whether a :class:`~mdpdsl.lower.Lowering` should be evaluated with generated kernels."""
    mode = setting(explicit)
    if mode == "never":
        return False
    if mode == "always":
        return True
    entries = low.n_codes * max(low.n_actions, 1) * max(low.max_outcomes, 1)
    return entries >= KERNEL_MIN_ENTRIES


def threads() -> int:
    """Threads that run a kernel over a range of states (``$MDPDSL_THREADS``, else the usable CPUs)."""
    env = os.environ.get("MDPDSL_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Kernels:
    """The compiled functions of one model's kernel module, with its constant arrays bound.

    Each mode of :data:`~mdpdsl.lower.codegen.MODES` is a method
    ``mode(lo, hi, *args)`` over the state codes ``lo..hi-1``.
    """

    def __init__(self, module, source: "codegen.KernelSource", path: Path):
        self.module = module
        self.source = source
        self.path = path
        self.n_actions = source.n_actions
        self.max_outcomes = source.max_outcomes
        self.deterministic = source.deterministic
        data = source.data
        for mode in source.modes:
            fn = getattr(module, mode)
            setattr(self, mode, _bind(fn, data, source.key))


class KernelFailure(RuntimeError):
    """numba could not compile (or load) a generated kernel: a bug of the generator.

    Callers fall back to the numpy evaluator, except under ``MDPDSL_KERNELS=always``
    (the tests), where it is raised.
    """


def _bind(fn, data: tuple, key: str) -> Callable:
    def call(lo, hi, *args):
        try:
            return fn(lo, hi, *data, *args)
        except Exception as exc:
            if type(exc).__module__.startswith("numba"):  # a typing or lowering error of the generated code
                _FAILED[key] = f"{type(exc).__name__}: {exc}"
                raise KernelFailure(f"generated kernel {fn.__name__} failed to compile: {_FAILED[key][:500]}") from exc
            raise

    call.__name__ = fn.__name__
    return call


def declined(low) -> Optional[str]:
    """Why the generator declines this model (``None`` if it does not)."""
    from . import codegen

    try:
        _source(low)
    except codegen.Unsupported as exc:
        return str(exc)
    return None


def _source(low) -> "codegen.KernelSource":
    """The generated source of a Lowering's model, generated once per model object (it is immutable)."""
    from . import codegen

    mir = low.ir
    got = _SOURCES.get(id(mir))
    if got is not None and got[0]() is mir:
        if isinstance(got[1], codegen.Unsupported):
            raise got[1]
        return got[1]
    try:
        src = codegen.generate(low)
    except codegen.Unsupported as exc:
        src = exc
    key = id(mir)
    _SOURCES[key] = (weakref.ref(mir, _forget(key)), src)
    if isinstance(src, codegen.Unsupported):
        raise src
    return src


def prepare_numba() -> None:
    """Import numba and load its lazily registered implementations, once per process.

    numba loads them on its first compilation or cache load, and on the way
    imports ``scipy.linalg`` only to see whether BLAS is there (about 0.3 s of
    a short command).  The kernels call no BLAS: the probe is answered "no" for
    that moment only.  numba's linear algebra still imports scipy when first
    used; only its ``np.convolve``/``np.correlate`` use a plain loop instead of BLAS.

    Then llvmlite's clean library pages leave the resident set
    (:func:`~mdpdsl.lower.llvmpages.release_llvm_pages`): LLVM's set-up made
    most of its ~80 MB of code resident, and little of it is used again.
    """
    global _NUMBA_READY
    with _LOCK:
        if _NUMBA_READY:
            return
        blas = "scipy.linalg.cython_blas"
        probe = blas not in sys.modules
        if probe:
            sys.modules[blas] = None  # makes "import scipy.linalg.cython_blas" raise ImportError
        try:
            from numba.core.registry import cpu_target

            cpu_target.target_context.refresh()
        finally:
            if probe and sys.modules.get(blas, False) is None:
                del sys.modules[blas]
        _NUMBA_READY = True
        release_llvm_pages()


def _forget(key: int) -> Callable:
    def forget(_ref) -> None:
        _SOURCES.pop(key, None)

    return forget


def _forget_step(key: int) -> Callable:
    def forget(_ref) -> None:
        _STEP_SOURCES.pop(key, None)

    return forget


def load(low) -> Optional[Kernels]:
    """The kernels of a :class:`~mdpdsl.lower.Lowering`'s model; ``None`` if the generator declines it."""
    from . import codegen

    try:
        src = _source(low)
    except codegen.Unsupported as exc:
        _DECLINED[low.ir.name] = str(exc)
        return None
    return _load_source(src)


def load_step(low, goals, numberings) -> Optional[Kernels]:
    """The flat-step kernel (:func:`~mdpdsl.lower.codegen.generate_step`) of a Lowering's model, the bi-level
    split's goals and the successors' numberings; ``None`` if the generator declines them (or numba cannot
    load it)."""
    from . import codegen

    mir = low.ir
    goals = tuple(goals)
    numberings = tuple(tuple(int(x) for x in strides) for strides in numberings)
    got = _STEP_SOURCES.get(id(mir))
    if got is None or got[0]() is not mir or not _same_nodes(got[1], goals) or got[2] != numberings:
        try:
            src = codegen.generate_step(low, goals, numberings)
        except codegen.Unsupported as exc:
            src = exc
        key = id(mir)
        _STEP_SOURCES[key] = got = (weakref.ref(mir, _forget_step(key)), goals, numberings, src)
    if isinstance(got[3], codegen.Unsupported):
        return None
    return _load_source(got[3])


def _same_nodes(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))


def _load_source(src: "codegen.KernelSource") -> Optional[Kernels]:
    if src.key in _FAILED:
        return None
    try:
        prepare_numba()
    except ImportError as exc:  # numba (or llvmlite) unusable here
        _FAILED[src.key] = f"{type(exc).__name__}: {exc}"
        if setting() == "always":
            raise
        return None
    with _LOCK:
        got = _LOADED.get(src.key)
        if got is None:
            try:
                path = _write(src)
                got = _LOADED[src.key] = (_import(path, src.key), path)
            except (ImportError, OSError) as exc:  # numba (or llvmlite) unusable here, no writable place
                _FAILED[src.key] = f"{type(exc).__name__}: {exc}"
                if setting() == "always":
                    raise
                return None
    module, path = got
    return Kernels(module, src, path)  # the same code may serve models with other tables: bind this one's


def _write(src: "codegen.KernelSource") -> Path:
    """The kernel's file in the cache (written once, atomically), else in a private temporary directory."""
    name = f"k{src.key[:32]}.py"
    data = src.source.encode("utf-8")
    directory = cache.directory("kernels")
    if directory is not None:
        path = directory / name
        if _intact(path, data):
            return path
        if cache.publish(path, lambda f: f.write(data), replace=path.exists()):
            _prune(directory, keep=path)
            return path
    import tempfile

    path = Path(tempfile.mkdtemp(prefix="mdpdsl-kernels-")) / name
    path.write_bytes(data)
    return path


#: The kernel cache keeps about this many models' kernels (the least recently written are removed).
MAX_KERNELS = 256


def _prune(directory: Path, keep: Path) -> None:
    """Remove the oldest kernel modules, and numba's cache files of them, beyond :data:`MAX_KERNELS`."""
    try:
        modules = sorted(directory.glob("k*.py"), key=lambda p: p.stat().st_mtime)
        for old in modules[:max(0, len(modules) - MAX_KERNELS)]:
            if old == keep:
                continue
            for f in list((directory / "__pycache__").glob(f"{old.stem}.*")) + [old]:
                f.unlink(missing_ok=True)
    except OSError:
        pass  # another process pruned at the same time: nothing lost but cache


def _intact(path: Path, data: bytes) -> bool:
    try:
        return hashlib.sha256(path.read_bytes()).digest() == hashlib.sha256(data).digest()
    except OSError:
        return False


def _import(path: Path, key: str):
    import importlib.util

    name = f"mdpdsl_kernel_{key[:32]}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


# --------------------------------------------------------------------- running over ranges of states


def split(lo: int, hi: int, pieces: int, align: int = 1) -> list[tuple[int, int]]:
    """``lo..hi`` in at most ``pieces`` consecutive ranges, boundaries multiples of ``align`` (but the ends)."""
    n = hi - lo
    if n <= 0:
        return []
    pieces = max(1, min(pieces, n // max(align, 1) or 1))
    cuts = [lo]
    for k in range(1, pieces):
        c = lo + (n * k) // pieces
        c -= (c - lo) % align
        if c > cuts[-1]:
            cuts.append(c)
    cuts.append(hi)
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]


def run_chunks(fn: Callable, ranges: Sequence[tuple[int, int]], n_threads: Optional[int] = None) -> list:
    """``[fn(lo, hi) for lo, hi in ranges]``, on a pool of threads when there are several (the kernels release the GIL)."""
    n_threads = threads() if n_threads is None else n_threads
    if n_threads <= 1 or len(ranges) <= 1:
        return [fn(lo, hi) for lo, hi in ranges]
    pool = _pool(n_threads)
    futures = [pool.submit(fn, lo, hi) for lo, hi in ranges]
    return [f.result() for f in futures]


def _pool(n_threads: int):
    global _POOL, _POOL_SIZE
    with _LOCK:
        if _POOL is None or _POOL_SIZE < n_threads:
            from concurrent.futures import ThreadPoolExecutor

            _POOL = ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="mdpdsl-kernel")
            _POOL_SIZE = n_threads
        return _POOL


def new_bad(n: int = 1) -> np.ndarray:
    """``(n, 2)`` flag records for kernel calls: the first flagged code (``-1``: none) and its kind."""
    out = np.empty((n, 2), dtype=np.int64)
    out[:, 0] = -1
    out[:, 1] = 0
    return out


def run_flagged(call: Callable, ranges: Sequence[tuple[int, int]]) -> tuple[list, Optional[int], int]:
    """Run ``call(lo, hi, bad)`` over ``ranges`` (:func:`run_chunks`), each with its own flag record.

    Returns
    -------
    results, code, kind
        The calls' results, the first flagged state code over all ranges
        (``None``: none) and the kind of its flag (1: a model check, 2: a
        successor outside the value buffer).
    """
    bads = new_bad(len(ranges))
    jobs = [(lo, hi, bads[k]) for k, (lo, hi) in enumerate(ranges)]
    by_range = {(lo, hi): bad for lo, hi, bad in jobs}
    results = run_chunks(lambda lo, hi: call(lo, hi, by_range[(lo, hi)]), ranges)
    hit = bads[:, 0] >= 0
    if not hit.any():
        return results, None, 0
    k = int(np.flatnonzero(hit)[np.argmin(bads[hit, 0])])
    return results, int(bads[k, 0]), int(bads[k, 1])
