"""Solver throughput (not a test): each backend's seconds and backups/s, pymdptoolbox beside them,
and the memory-bandwidth bound.

    python bench/solve_bench.py [--skip-16m] [--skip-toolbox]

For each model: every exact backend (and the model-free ones at a fixed
episode budget), pymdptoolbox's ``ValueIteration.run()`` on the same matrices
(measured in the same run; only ``run()`` is timed — its constructor is
quadratic on sparse input), and the bandwidth bound: the bytes one Bellman
sweep must read and write divided by a streaming rate measured here.
End to end (fresh process, ``mdpdsl solve``): targets (issue #3) are the
50x50 visit model compiled and solved exactly in under 0.5 s, and the 16 M
state measurement model (rover_measure N=50 T=100 K=3) in under 4 s.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.solvers import solve  # noqa: E402


def streaming_rate() -> float:
    """Bytes/s of a large sequential read-and-write (numpy copy of 512 MiB)."""
    a = np.ones(1 << 26)
    b = np.empty_like(a)
    np.copyto(b, a)
    best = 0.0
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(b, a)
        dt = time.perf_counter() - t0
        best = max(best, 2 * a.nbytes / dt)
    return best


def sweep_bytes(m) -> int:
    P = m.P
    S = m.n_states
    return (P.indptr.nbytes + P.indices.nbytes + P.data.nbytes + m.R.nbytes + m.mask.nbytes
            + P.nnz * 8 + 3 * S * 8)  # successor value reads, value write + read, policy write


def toolbox(m, iterations: int):
    import mdptoolbox.mdp
    import mdptoolbox.util

    # The toolbox's constructor is quadratic on sparse input (hours at 2 M states): its input
    # validation and its bound on the number of iterations (max_iter is given here instead) are
    # skipped; the matrices are valid by construction.  Only run() is timed.
    mdptoolbox.mdp._util.check = lambda P, R: None
    mdptoolbox.mdp.ValueIteration._boundIter = lambda self, epsilon: None

    A = m.n_actions
    mats = []
    for a in range(A):
        Pa = m.transition(a)
        empty = (np.diff(Pa.indptr) == 0).astype(float)
        # The toolbox needs stochastic rows: terminal states get self-loops with reward 0.
        mats.append(sp.csr_matrix(Pa + sp.diags(empty, format="csr")))
    R = np.where(m.mask, m.R, np.where(m.terminal[:, None], 0.0, -1e9))
    vi = mdptoolbox.mdp.ValueIteration(mats, R, m.discount, epsilon=1e-12, max_iter=iterations)
    t0 = time.perf_counter()
    vi.run()
    return time.perf_counter() - t0, np.asarray(vi.V), vi.iter


def bench_model(name, params, rate, exact, free_budget, with_toolbox):
    m = mdpdsl.compile_file(EXAMPLES / name, params, max_states=None)
    S, A = m.n_states, m.n_actions
    print(f"\n## {name} {params}: {S:,} states, {A} actions, {m.n_transitions:,} transitions "
          f"(compiled in {m.build_seconds:.3f} s)", flush=True)
    ref = solve(m, "backward")
    bound_sweep = sweep_bytes(m) / rate
    rows = []
    for b in exact:
        opts = {"tol": 1e-12, "max_iter": 10_000} if b == "gs" else {}
        solve(m, b, **opts)  # warm the kernels (JIT cache load)
        t0 = time.perf_counter()
        pol = solve(m, b, **opts)
        dt = time.perf_counter() - t0
        sweeps = pol.iterations if b != "backward" else 1
        backups = sweeps * S * A
        err = float(np.max(np.abs(pol.values - ref.values)))
        rows.append({"solver": b, "seconds": dt, "sweeps": sweeps, "backups/s": backups / dt,
                     "bound s": bound_sweep * sweeps, "x bound": dt / (bound_sweep * sweeps), "max |V - V*|": err})
        print(f"  {b:<10} {dt:8.3f} s  {sweeps:5d} sweeps  {backups / dt / 1e6:8.1f} M backups/s  "
              f"{dt / (bound_sweep * sweeps):6.1f}x the bandwidth bound  max|V-V*| {err:.1e}", flush=True)
    for b in ("qlearning", "sarsa"):
        pol = solve(m, b, max_iter=free_budget, seed=0)
        steps = pol.info["steps"]
        rows.append({"solver": f"{b} ({free_budget} episodes)", "seconds": pol.seconds, "sweeps": None,
                     "backups/s": steps / pol.seconds, "bound s": None, "x bound": None,
                     "max |V - V*|": float(np.max(np.abs(pol.values - ref.values)))})
        print(f"  {b:<10} {pol.seconds:8.3f} s  {steps:,} TD updates ({steps / pol.seconds / 1e6:.1f} M/s)", flush=True)
    if with_toolbox:
        try:
            dt, V, it = toolbox(m, iterations=ref.iterations + 1)
            err = float(np.max(np.abs(V - ref.values)))
            rows.append({"solver": "pymdptoolbox ValueIteration", "seconds": dt, "sweeps": it,
                         "backups/s": it * S * A / dt, "bound s": bound_sweep * it, "x bound": dt / (bound_sweep * it),
                         "max |V - V*|": err})
            print(f"  {'toolbox':<10} {dt:8.3f} s  {it:5d} sweeps  {it * S * A / dt / 1e6:8.1f} M backups/s  "
                  f"max|V-V*| {err:.1e}", flush=True)
        except Exception as exc:  # report, don't hide
            print(f"  pymdptoolbox failed: {type(exc).__name__}: {exc}")
    print()
    print(table(rows, [("solver", "solver"), ("seconds", "seconds"), ("sweeps", "sweeps"), ("backups/s", "backups/s"),
                       ("bound s", "bandwidth bound s"), ("x bound", "x bound"), ("max |V - V*|", "max |V - V*|")]))
    return rows


def end_to_end(name, params, target):
    pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
    runs = [cli_json("solve", EXAMPLES / name, *pargs, "--max-states", "none") for _ in range(3)]
    best = min(runs, key=lambda r: r["build_seconds"] + r["solve_seconds"])
    total = best["build_seconds"] + best["solve_seconds"]
    print(f"end to end: mdpdsl solve {name} {' '.join(pargs)}: build+solve {total:.3f} s (best of 3; "
          f"whole process {best['wall_seconds']:.2f} s incl. start-up), peak {best['peak_memory_mb']:.0f} MiB — "
          f"{'meets' if total < target else 'misses'} the {target} s target")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--skip-16m", action="store_true")
    ap.add_argument("--skip-toolbox", action="store_true")
    args = ap.parse_args()
    print(f"# solve benchmark ({load_note()})")
    rate = streaming_rate()
    print(f"measured streaming rate: {rate / 1e9:.1f} GB/s (numpy copy, 512 MiB)")
    all_exact = ["backward", "numba", "vi", "gs", "pi"]
    bench_model("rover_visit.mdp", {"N": 50, "T": 100}, rate, all_exact, 20_000, not args.skip_toolbox)
    bench_model("rover_measure.mdp", {"N": 30, "T": 60}, rate, all_exact, 20_000, not args.skip_toolbox)
    print()
    end_to_end("rover_visit.mdp", {"N": 50, "T": 100}, 0.5)
    if not args.skip_16m:
        bench_model("rover_measure.mdp", {"N": 50, "T": 100, "K": 3}, rate, ["backward", "numba"], 2_000, False)
        end_to_end("rover_measure.mdp", {"N": 50, "T": 100, "K": 3}, 4.0)


if __name__ == "__main__":
    main()
