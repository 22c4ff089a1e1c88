"""Experiments 1 and 2: compute time versus discounted return, per solver and iteration cap.

For each solver and each cap (Gauss–Seidel sweeps, or episodes for the
model-free learners) the policy is computed once, timed, and scored over the
same ``sims`` start states drawn once from the initial distribution (the
paper's Figures 4 and 5).

What the solvers are
--------------------
``vi``
    The flat model, ``solve(model, "gs", max_iter=cap)``: the reference's capped
    ``ValueIterationSolver`` (in-place sweeps in state order, belres 1e-3).
``bl_vi``
    mdpdsl's bi-level controller at ``exact`` fidelity, every low level solved
    with Gauss–Seidel capped at ``cap``; the high level is exact over the
    decision points (it has no sweeps to cap).
``bl_vi_ref``
    The reference's setup: the model's declared high level (the Manhattan
    heuristic, one γ per leg) over the same capped low levels, scored by the
    same flat simulator.  With ``reference_bookkeeping`` it is instead the
    reference's own algorithm and accounting
    (:class:`~mdpdsl.bilevel.reference.ReferenceBiLevel`: both levels capped,
    returns from γ¹ with each leg's boundary step counted twice; its exact
    value, on deterministic models, is the mean over every initial state).
``qlearning``, ``sarsa``
    Tabular TD learning with the reference's settings, ``cap`` episodes.

What is timed
-------------
``compute_seconds`` is solving only, model building excluded (as in the
reference, semantics.md §8.10); ``build_seconds`` is the building that was
left out (the flat compile for ``vi``/TD, the low-level compiles for the
bi-level solvers).  Bi-level: the low levels' value iteration and option
models plus the high level, the levels solved one after another on one
thread (single-core, like the flat solver).  Everything is solved once per cap; the
reference re-solved its high level and every low level for every simulated
episode, which ``reference_timing="per-episode"`` mimics (high-level solve
plus the solves of the legs each episode used, averaged over episodes).
Timings are the median of ``repeat`` runs (``compute_seconds_min`` and
``_max`` give the spread; with per-episode reference timing, the spread over
episodes), on one core (numba's parallel
kernels are limited to one thread); numba kernels are compiled, and every
solver is run once at cap 1, before anything is timed.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import make_directory
from .common import (
    ResultsFile,
    bilevel_timing,
    now_iso,
    policy_value,
    serial_executor,
    single_threaded,
    start_states,
    summarize,
    timed,
    warm_up,
)

__all__ = ["TradeoffConfig", "run_tradeoff", "SOLVERS", "DEFAULT_CAPS", "COLUMNS", "parse_caps"]

SOLVERS = ("vi", "bl_vi", "bl_vi_ref", "qlearning", "sarsa")

#: The caps of the reference's Experiment 1 run (semantics.md §6.1).
DEFAULT_CAPS = {
    "vi": [1, 5, 8, 10, 15, 20, 50, 100, 150],
    "bl_vi": [1, 10, 50, 100, 150, 300, 500, 1000],
    "bl_vi_ref": [1, 10, 50, 100, 150, 300, 500, 1000],
    "qlearning": [50, 500, 5000, 50000],
    "sarsa": [50, 500, 5000, 50000],
}

COLUMNS = ["solver", "cap", "compute_seconds", "mean", "std", "stderr", "n", "exact_value", "iterations",
           "build_seconds", "scoring", "compute_seconds_min", "compute_seconds_max", "repeats"]


def parse_caps(items, solvers) -> dict:
    """``["1,5,10"]`` (every solver) and/or ``["vi=1,5", "qlearning=50,500"]`` -> caps per solver."""
    caps = {s: list(DEFAULT_CAPS.get(s, [])) for s in solvers}
    for item in items or ():
        item = item.strip()
        if "=" in item:
            name, values = item.split("=", 1)
            names = [name.strip()]
        else:
            names, values = list(solvers), item
        for name in names:
            if name not in SOLVERS:
                from ..errors import suggest

                raise MdpdslError(Diagnostic("E804", f"--caps: unknown solver '{name}'", hint=suggest(name, SOLVERS)))
            try:
                caps[name] = [int(float(v)) for v in values.split(",") if v.strip()]
            except ValueError:
                raise MdpdslError(Diagnostic("E804", f"--caps {item}: expected integers separated by commas")) from None
            if any(c < 1 for c in caps[name]):
                raise MdpdslError(Diagnostic("E804", f"--caps {item}: caps must be at least 1"))
    return caps


@dataclass
class TradeoffConfig:
    """Settings of one trade-off run (written to ``config.json`` beside the results)."""

    file: str
    params: dict = field(default_factory=dict)
    solvers: list = field(default_factory=lambda: list(SOLVERS))
    caps: dict = field(default_factory=dict)
    sims: int = 500
    seed: int = 0
    reference_bookkeeping: bool = False
    accumulation: str = "current"
    reference_timing: str = "once"
    repeat: int = 1


@dataclass
class TradeoffResult:
    rows: list
    summary: dict
    csv: Path


def run_tradeoff(cfg: TradeoffConfig, out_dir, resume: bool = False,
                 progress: Optional[Callable] = None) -> TradeoffResult:
    """Run the trade-off experiment; writes ``out_dir/results.csv`` row by row and ``summary.json``."""
    from ..compiler import check_file
    from ..lower import compile_ir
    from ..solvers import solve

    for s in cfg.solvers:
        if s not in SOLVERS:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E804", f"unknown solver '{s}'", hint=suggest(s, SOLVERS) or
                                         f"use some of: {', '.join(SOLVERS)}"))
    if cfg.reference_timing not in ("once", "per-episode"):
        raise MdpdslError(Diagnostic("E804", f"unknown reference timing '{cfg.reference_timing}' (once or per-episode)"))
    if cfg.reference_timing == "per-episode" and not cfg.reference_bookkeeping:
        raise MdpdslError(Diagnostic("E804", "per-episode timing is the reference's; it needs --reference-bookkeeping"))
    caps = {s: list(cfg.caps.get(s) or DEFAULT_CAPS[s]) for s in cfg.solvers}
    out = make_directory(out_dir)
    t_start = time.perf_counter()
    mir = check_file(cfg.file, cfg.params)
    model = compile_ir(mir)
    if model.layers is None:
        raise MdpdslError(Diagnostic("E801", "the trade-off experiment needs a model with a clock"))
    starts = start_states(model, cfg.sims, cfg.seed)
    config = {**asdict(cfg), "caps": caps, "model": mir.name, "states": model.n_states, "started": now_iso()}
    results = ResultsFile(out / "results.csv", COLUMNS, ("solver", "cap"), config, resume=resume)
    jobs = [(s, c) for s in cfg.solvers for c in caps[s]]
    todo = [(s, c) for s, c in jobs if not results.done(solver=s, cap=c)]
    with single_threaded():
        warm_up()
        opt = solve(model, "backward")
        v_star = opt.values
        ctx = SolverRuns(cfg, mir, model, starts)
        for i, (solver, cap) in enumerate(todo):
            if progress is not None:
                progress(i, len(todo), f"{solver} cap {cap}")
            ctx.warm(solver)
            row = ctx.run(solver, cap)
            results.add(row)
    if progress is not None:
        progress(len(todo), len(todo), "")
    summary = {
        "model": mir.name, "file": cfg.file, "params": dict(cfg.params), "states": model.n_states,
        "actions": model.n_actions, "clock_layers": int(model.layers.size - 1), "sims": cfg.sims, "seed": cfg.seed,
        "optimum_value_at_init": float(opt.value_at_init()),
        "optimum_on_starts": float(np.mean(v_star[starts])),
        "deterministic": bool(np.all(np.diff(model.P.indptr) <= 1)),
        "rows_run": len(todo), "rows_total": len(jobs), "wall_seconds": time.perf_counter() - t_start,
        "cpu_count": os.cpu_count(), "load_average_at_end": list(os.getloadavg()),
        "reference_bookkeeping": cfg.reference_bookkeeping,
    }
    import json

    from ..files import atomic_write

    atomic_write(out / "summary.json", lambda f: f.write((json.dumps(summary, indent=2) + "\n").encode()))
    return TradeoffResult(results.rows, summary, results.path)


class SolverRuns:
    """The solver runs of one experiment on one model: warm-up, timing spread and episodes per solver."""

    def __init__(self, cfg: TradeoffConfig, mir, model, starts):
        self.cfg, self.mir, self.model, self.starts = cfg, mir, model, starts
        self._warmed: set = set()
        self._spread: list = []

    def _score(self, controller) -> dict:
        from ..simulate import simulate

        res = simulate(self.model, controller, n=self.starts.size, seed=self.cfg.seed, start=self.starts)
        return summarize(res.returns)

    def warm(self, solver: str) -> None:
        """One untimed run at cap 1, so that first-call costs (JIT, caches) stay out of the timings."""
        if solver not in self._warmed:
            self._warmed.add(solver)
            saved = self.cfg.repeat
            self.cfg.repeat = 1
            try:
                self.run(solver, 1)
            finally:
                self.cfg.repeat = saved

    def run(self, solver: str, cap: int) -> dict:
        fn = {"vi": self._vi, "bl_vi": self._bl, "bl_vi_ref": self._bl_ref, "qlearning": self._td,
              "sarsa": self._td, "backward": self._backward, "bl_backward": self._bl_backward}[solver]
        self._spread = []
        row = fn(solver, cap)
        lo, hi = self._spread if self._spread and "compute_seconds_min" not in row else (None, None)
        row = {"compute_seconds_min": lo, "compute_seconds_max": hi, "repeats": self.cfg.repeat, **row}
        row.update(solver=solver, cap=cap)
        return row

    def _deterministic(self) -> bool:
        return bool(np.all(np.diff(self.model.P.indptr) <= 1))

    def _init_value(self, values) -> float:
        m = self.model
        return float(np.dot(m.init_prob, values[m.init_index]))

    def _vi(self, solver, cap):
        from ..solvers import solve

        def once():
            p = solve(self.model, "gs", max_iter=cap)
            return p, p.seconds

        pol, secs = timed(once, self.cfg.repeat, self._spread)
        return {"compute_seconds": secs, **self._score(pol), "iterations": pol.iterations,
                "exact_value": self._init_value(policy_value(self.model, pol.actions)),
                "build_seconds": self.model.build_seconds, "scoring": "flat"}

    def _backward(self, solver, cap):
        from ..solvers import solve

        def once():
            p = solve(self.model, "backward")
            return p, p.seconds

        pol, secs = timed(once, self.cfg.repeat, self._spread)
        return {"compute_seconds": secs, **self._score(pol), "iterations": pol.iterations,
                "exact_value": pol.value_at_init(), "build_seconds": self.model.build_seconds, "scoring": "flat"}

    def _bl_backward(self, solver, cap):
        return self._bl(solver, cap, fidelity="exact", backend="backward")

    def _td(self, solver, cap):
        from ..solvers import solve

        def once():
            p = solve(self.model, solver, max_iter=cap, seed=self.cfg.seed)
            return p, p.seconds

        pol, secs = timed(once, self.cfg.repeat, self._spread)
        return {"compute_seconds": secs, **self._score(pol), "iterations": pol.iterations,
                "exact_value": self._init_value(policy_value(self.model, pol.actions)),
                "build_seconds": self.model.build_seconds, "scoring": "flat"}

    def _derive(self, fidelity, cap, backend="gs"):
        from ..bilevel import derive

        def once():
            ex = serial_executor()
            try:
                bl = derive(self.mir, fidelity=fidelity, backend=backend, max_iter=cap, executor=ex)
                bl.solve()
            finally:
                ex.shutdown()
            s, b = bilevel_timing(bl)
            bl._timing = (s, b)
            return bl, s

        return timed(once, self.cfg.repeat, self._spread)

    def _bl(self, solver, cap, fidelity="exact", backend="gs"):
        bl, secs = self._derive(fidelity, cap, backend)
        return {"compute_seconds": secs, **self._score(bl.controller(self.model)),
                "iterations": max(int(low.policy.iterations) for low in bl.lows),
                "exact_value": bl.value_at_init(), "build_seconds": bl._timing[1], "scoring": "flat"}

    def _bl_ref(self, solver, cap):
        if not self.cfg.reference_bookkeeping:
            return self._bl(solver, cap, fidelity="declared")
        from ..bilevel.reference import ReferenceBiLevel

        def once():
            ref = ReferenceBiLevel(self.mir, max_iters=cap, accumulation=self.cfg.accumulation)
            ref.solve()
            return ref, sum(t["solve"] for t in ref.timings.values())

        ref, secs = timed(once, self.cfg.repeat, self._spread)
        codes = self.model.codec.code_of_index(self.starts)
        memo: dict = {}

        def episode(c):
            if c not in memo:
                memo[c] = ref.episode(c)
            return memo[c]

        episodes = [episode(int(c)) for c in codes]
        returns = np.array([e.reward for e in episodes])
        exact = None
        m = self.model
        if self._deterministic() and m.init_index.size <= 10_000:
            # Deterministic dynamics: one episode per initial state is the exact expectation.
            init_codes = m.codec.code_of_index(m.init_index)
            exact = float(np.dot(m.init_prob, [episode(int(c)).reward for c in init_codes]))
        if self.cfg.reference_timing == "per-episode":
            t = ref.timings
            per = [t["high"]["solve"] + sum(t[label]["solve"] for _s, label in e.legs) for e in episodes]
            secs = float(np.mean(per))
            self._spread = [float(np.min(per)), float(np.max(per))]  # over episodes, not repeats
        return {"compute_seconds": secs, **summarize(returns), "iterations": int(ref.hl_policy.iterations),
                "exact_value": exact, "build_seconds": sum(t["build"] for t in ref.timings.values()),
                "scoring": f"reference-{self.cfg.accumulation}"}
