"""Experiment 3: flat versus bi-level return and compute time as the problem grows (the paper's Figure 6).

For each size the model is compiled with ``size_param = size`` (the other
parameters fixed; in ``rover_visit.mdp`` the horizon follows as ``T = 2N``),
start states are drawn once with the seed, and every solver is run to
convergence (Gauss–Seidel with a large cap, like the reference's
``vary_grid_size``) and scored from those starts.  Solvers and timing are
those of :mod:`mdpdsl.experiments.tradeoff`; two more are available here:
``backward`` (the flat model in one exact backward pass) and ``bl_backward``
(the exact bi-level controller with each low level solved by one backward
pass).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write, make_directory
from .common import ResultsFile, now_iso, single_threaded, start_states, warm_up
from .tradeoff import SolverRuns, TradeoffConfig

__all__ = ["ScalingConfig", "run_scaling", "SCALING_SOLVERS", "COLUMNS"]

SCALING_SOLVERS = ("vi", "bl_vi", "bl_vi_ref", "backward", "bl_backward")

COLUMNS = ["size", "label", "solver", "compute_seconds", "mean", "std", "stderr", "n", "exact_value", "optimum",
           "iterations", "build_seconds", "states", "scoring", "compute_seconds_min", "compute_seconds_max", "repeats"]


@dataclass
class ScalingConfig:
    """Settings of one scaling run (written to ``config.json`` beside the results)."""

    file: str
    sizes: list = field(default_factory=lambda: [10, 20, 30, 40, 50])
    size_param: str = "N"
    params: dict = field(default_factory=dict)
    solvers: list = field(default_factory=lambda: ["vi", "bl_vi", "bl_vi_ref"])
    sims: int = 500
    seed: int = 0
    max_iter: int = 50_000
    label: str = "{size_param}={size}"
    reference_bookkeeping: bool = False
    accumulation: str = "current"
    reference_timing: str = "once"
    repeat: int = 1


def run_scaling(cfg: ScalingConfig, out_dir, resume: bool = False, progress: Optional[Callable] = None):
    """Run the scaling experiment; writes ``out_dir/results.csv`` row by row and ``summary.json``."""
    from ..compiler import check_file
    from ..lower import compile_ir
    from ..solvers import solve

    for s in cfg.solvers:
        if s not in SCALING_SOLVERS:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E804", f"unknown solver '{s}' for the scaling experiment",
                                         hint=suggest(s, SCALING_SOLVERS) or f"use some of: {', '.join(SCALING_SOLVERS)}"))
    if cfg.reference_timing == "per-episode" and not cfg.reference_bookkeeping:
        raise MdpdslError(Diagnostic("E804", "per-episode timing is the reference's; it needs --reference-bookkeeping"))
    if cfg.size_param in cfg.params:
        raise MdpdslError(Diagnostic("E804", f"-p {cfg.size_param}=... conflicts with --sizes (which sets {cfg.size_param})"))
    out = make_directory(out_dir)
    t_start = time.perf_counter()
    config = {**asdict(cfg), "started": now_iso()}
    results = ResultsFile(out / "results.csv", COLUMNS, ("size", "solver"), config, resume=resume)
    with single_threaded():
        warm_up()
        jobs = [(z, s) for z in cfg.sizes for s in cfg.solvers]
        todo = [(z, s) for z, s in jobs if not results.done(size=z, solver=s)]
        per_size = {}
        old_summary = out / "summary.json"
        if resume and old_summary.exists():
            per_size = {int(k) if str(k).lstrip("-").isdigit() else k: v
                        for k, v in json.loads(old_summary.read_text()).get("per_size", {}).items()}
        done = 0
        for size in cfg.sizes:
            mine = [s for z, s in todo if z == size]
            if not mine:
                continue
            params = {**cfg.params, cfg.size_param: size}
            if progress is not None:
                progress(done, len(todo), f"{cfg.size_param}={size}: compiling")
            mir = check_file(cfg.file, params)
            model = compile_ir(mir, max_states=None)
            starts = start_states(model, cfg.sims, cfg.seed)
            opt = solve(model, "backward")
            fields = {**{k: v for k, v in mir.params.items()}, "size": size, "size_param": cfg.size_param,
                      "states": f"{model.n_states:,}"}
            try:
                label = cfg.label.format(**fields)
            except (KeyError, IndexError, ValueError) as exc:
                raise MdpdslError(Diagnostic("E804", f"--label {cfg.label!r}: {exc}",
                                             hint="use {size}, {states} or the model's parameter names, e.g. '{N}x{N}, T={T}'")) from None
            tcfg = TradeoffConfig(file=cfg.file, params=params, sims=cfg.sims, seed=cfg.seed,
                                  reference_bookkeeping=cfg.reference_bookkeeping, accumulation=cfg.accumulation,
                                  reference_timing=cfg.reference_timing, repeat=cfg.repeat)
            ctx = SolverRuns(tcfg, mir, model, starts)
            per_size[size] = {"states": model.n_states, "optimum_value_at_init": float(opt.value_at_init()),
                              "optimum_on_starts": float(np.mean(opt.values[starts])), "label": label,
                              "build_seconds": model.build_seconds}
            for solver in mine:
                if progress is not None:
                    progress(done, len(todo), f"{cfg.size_param}={size}: {solver}")
                ctx.warm(solver)
                row = ctx.run(solver, cfg.max_iter)
                row.update(size=size, label=label, states=model.n_states, optimum=per_size[size]["optimum_on_starts"])
                results.add(row)
                done += 1
            del ctx, model, mir, opt
    if progress is not None:
        progress(len(todo), len(todo), "")
    summary = {"file": cfg.file, "params": dict(cfg.params), "sizes": list(cfg.sizes), "sims": cfg.sims,
               "seed": cfg.seed, "per_size": per_size, "rows_run": len(todo), "rows_total": len(jobs),
               "wall_seconds": time.perf_counter() - t_start, "cpu_count": os.cpu_count(),
               "load_average_at_end": list(os.getloadavg())}
    from ..compiler import check_file as _cf

    summary["model"] = _cf(cfg.file, {**cfg.params, cfg.size_param: cfg.sizes[0]}).name
    atomic_write(out / "summary.json", lambda f: f.write((json.dumps(summary, indent=2) + "\n").encode()))
    from .tradeoff import TradeoffResult

    return TradeoffResult(results.rows, summary, results.path)
