"""Shared pieces of the experiments: start states, exact policy values, timing, result files.

Everything here is presentation-free: no printing, progress through callbacks.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write
from ..model import CompiledModel

__all__ = ["start_states", "policy_value", "warm_up", "ResultsFile", "timed", "SOLVER_LABELS", "bilevel_timing",
           "serial_executor", "single_threaded"]

#: How each solver name is shown in plots and tables.
SOLVER_LABELS = {
    "vi": "vi (flat, Gauss-Seidel VI)",
    "bl_vi": "bl_vi (bi-level, exact)",
    "bl_vi_ref": "bl_vi_ref (bi-level, reference heuristic)",
    "qlearning": "qlearning",
    "sarsa": "sarsa",
    "backward": "backward (flat, one exact pass)",
    "bl_backward": "bl_backward (bi-level exact, one pass per level)",
}


def start_states(model: CompiledModel, n: int, seed: int) -> np.ndarray:
    """``n`` start states (indices) drawn once from the initial distribution with ``seed``.

    Every solver of an experiment is scored from these same states.
    """
    if n < 1:
        raise MdpdslError(Diagnostic("E804", f"--sims must be at least 1, not {n}"))
    rng = np.random.default_rng(seed)
    return rng.choice(np.asarray(model.init_index, dtype=np.int64), size=n, p=np.asarray(model.init_prob))


def policy_value(model: CompiledModel, actions: np.ndarray) -> np.ndarray:
    """Exact value of a stationary policy in every state (clock models: one backward pass over the layers)."""
    from ..solvers import kernels

    if model.layers is None:
        raise MdpdslError(Diagnostic("E801", "exact policy values need a clock component"))
    S = model.n_states
    V = np.zeros(S)
    pol = np.asarray(actions, dtype=np.int64)
    pol = np.where(model.terminal, -1, pol)
    P = model.P
    L = model.layers
    for i in range(L.size - 2, -1, -1):
        kernels.policy_rows_eval(P.indptr, P.indices, P.data, model.R, pol, model.discount, V, int(L[i]), int(L[i + 1]))
    return V


def warm_up() -> None:
    """Run every numba kernel once on a tiny model so that no timing includes JIT compilation."""
    from ..compiler import compile as compile_text
    from ..solvers import solve

    tiny = compile_text(_TINY)
    for backend in ("gs", "backward"):
        solve(tiny, backend, max_iter=5)
    for backend in ("qlearning", "sarsa"):
        solve(tiny, backend, max_iter=20, seed=0)
    policy_value(tiny, solve(tiny, "backward").actions)


_TINY = """
mdp warmup
discount 0.9
state t : 1..4 clock init 1
action a : t' = t + 1
action b : t' = t + 1
reward r : 1 on a
terminal when t == 4
"""


def timed(fn: Callable, repeat: int = 1, spread: Optional[list] = None):
    """Call ``fn()`` ``repeat`` times; returns ``(last result, median of its reported seconds)``.

    ``fn`` returns ``(result, seconds)`` where ``seconds`` is what the caller chose to time.
    ``spread``, if given, receives the smallest and largest of the timings.
    """
    results, secs = None, []
    for _ in range(max(1, int(repeat))):
        results, s = fn()
        secs.append(float(s))
    if spread is not None:
        spread[:] = [min(secs), max(secs)]
    return results, float(statistics.median(secs))


@contextlib.contextmanager
def single_threaded():
    """Run numba's parallel kernels on one thread (restored afterwards).

    The experiments time single-core work: on a shared 2-core machine the
    parallel kernels' thread barriers can cost far more than the work itself
    (measured: flat backward induction on 16,800 states took 0.28 s with two
    threads under load, 0.0003 s on one).
    """
    import numba

    saved = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(saved)


def serial_executor() -> ThreadPoolExecutor:
    """A one-thread executor: the bi-level levels are solved one after another (single-core timings).

    numba's thread count is per thread, so the worker gets the caller's (one, inside
    :func:`single_threaded`).
    """
    import numba

    return ThreadPoolExecutor(max_workers=1, initializer=numba.set_num_threads, initargs=(numba.get_num_threads(),))


def bilevel_timing(bl) -> tuple[float, float]:
    """``(solve seconds, build seconds)`` of a solved :class:`~mdpdsl.bilevel.BiLevel`.

    Solve = the low levels' value iteration and option models, plus the high level;
    build = compiling the low-level models (the counterpart of the flat model's compile).
    """
    solve_s = sum(low.solve_seconds + low.option_seconds for low in bl.lows) + bl.stats["high_level_seconds"]
    build_s = sum(low.compile_seconds for low in bl.lows)
    return float(solve_s), float(build_s)


def summarize(returns: np.ndarray) -> dict:
    r = np.asarray(returns, dtype=np.float64)
    n = int(r.size)
    std = float(r.std(ddof=1)) if n > 1 else 0.0
    return {"mean": float(r.mean()), "std": std, "stderr": std / math.sqrt(n) if n else float("nan"), "n": n}


class ResultsFile:
    """A CSV written row by row (atomically rewritten after each row), with ``--resume`` support.

    Parameters
    ----------
    path:
        The CSV file.
    columns:
        Column names, in order.
    key:
        The columns that identify a row (e.g. ``("solver", "cap")``).
    config:
        The run's settings; written to ``config.json`` beside the CSV.  A resumed
        run must have the same settings.
    resume:
        Keep the rows already in the file (and skip them) instead of starting over.
    """

    def __init__(self, path, columns: Sequence[str], key: Sequence[str], config: dict, resume: bool = False):
        self.path = Path(path)
        self.columns = list(columns)
        self.key = tuple(key)
        self.rows: list[dict] = []
        self.config_path = self.path.parent / "config.json"
        if not self.path.parent.is_dir():
            raise MdpdslError(Diagnostic("E803", f"cannot write {self.path}: directory {self.path.parent} does not exist"))
        if resume and self.path.exists():
            if self.config_path.exists():
                old = json.loads(self.config_path.read_text())
                diff = sorted(k for k in set(old) | set(config)
                              if k not in _RESUME_FREE and k != "resumed" and old.get(k) != config.get(k))
                if diff:
                    raise MdpdslError(Diagnostic(
                        "E804", f"--resume: {self.path.parent} holds a run with different settings ({', '.join(diff)})",
                        hint="use the same options, or another output directory"))
            with open(self.path, newline="") as f:
                for row in csv.DictReader(f):
                    self.rows.append(row)
        if resume and self.config_path.exists() and self.rows:
            # Keep the first run's settings; record what each resumption changed.
            old = json.loads(self.config_path.read_text())
            changed = {k: v for k, v in config.items() if k != "resumed" and old.get(k) != v}
            config = {**old, "resumed": old.get("resumed", []) + [changed]}
        atomic_write(self.config_path, lambda f: f.write((json.dumps(config, indent=2) + "\n").encode()))
        self._write()

    def done(self, **key) -> bool:
        want = tuple(str(key[k]) for k in self.key)
        return any(tuple(str(r[k]) for k in self.key) == want for r in self.rows)

    def add(self, row: dict) -> None:
        self.rows.append({c: _cell(row.get(c)) for c in self.columns})
        self._write()

    def _write(self) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        for r in self.rows:
            w.writerow(r)
        data = buf.getvalue().encode()
        atomic_write(self.path, lambda f: f.write(data))


#: Settings that may change between a run and its resumption (they do not change the numbers).
_RESUME_FREE = {"solvers", "caps", "sizes", "started", "repeat"}


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return ""
        return repr(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def read_results(path) -> list[dict]:
    """Rows of a results CSV with numbers parsed (empty cells become ``None``)."""
    out = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            out.append({k: _parse(v) for k, v in row.items()})
    return out


def _parse(v: str):
    if v is None or v == "":
        return None
    try:
        i = int(v)
        return i
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")
