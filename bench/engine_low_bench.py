"""The exact fidelity's low-level functions per engine (not a test): numpy (:mod:`mdpdsl.bilevel.nplow`) against
the numba kernels, in one process, warm (each engine's split is solved once before it is timed).

    python bench/engine_low_bench.py [--only "rover_visit.mdp N=40"] [--repeat 3] [--threads 1]

Each function's time is summed over its calls in one ``BiLevel.solve`` (the low levels and the options run
on thread pools, so their sum can exceed the wall time; ``--threads 1`` runs them one at a time, which
compares the engines' work without the pools' contention); the best of ``--repeat`` solves is printed, with
the numpy / numba ratio.  Everything else of the solve (the flat block evaluator, the high level) is left out.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import defaultdict

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.bilevel import derive, nplow  # noqa: E402

CASES = [("rover_visit.mdp", {"N": 20}), ("rover_visit.mdp", {"N": 40}), ("rover_measure.mdp", {"N": 30, "T": 60}),
         ("helicopter.mdp", {}), ("helicopter.mdp", {"TARGETS": 5, "T": 30})]
FUNCS = list(nplow.__all__)


def timed_solve(ir, engine: str) -> dict:
    """Seconds per function over one solve of a fresh split with ``engine``."""
    bl = derive(ir, engine=engine)
    mod = bl.kernels
    spent = defaultdict(float)
    lock = threading.Lock()
    saved = {name: getattr(mod, name) for name in FUNCS}

    def wrap(name, fn):
        def run(*args):
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                with lock:
                    spent[name] += time.perf_counter() - t0
        return run

    for name, fn in saved.items():
        setattr(mod, name, wrap(name, fn))
    try:
        t0 = time.perf_counter()
        bl.solve()
        spent["(whole solve)"] = time.perf_counter() - t0
    finally:
        for name, fn in saved.items():
            setattr(mod, name, fn)
    return dict(spent)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", help="'file.mdp K=V ...' (repeatable)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="workers of the solve's thread pools")
    args = ap.parse_args()
    if args.threads:
        import os

        os.cpu_count = lambda: args.threads  # the pools size themselves by the core count
    cases = CASES
    if args.only:
        cases = []
        for spec in args.only:
            name, *kv = spec.split()
            cases.append((name, {k: int(v) for k, v in (x.split("=") for x in kv)}))
    print(load_note() + (f"; thread pools of {args.threads}" if args.threads else ""))
    for name, params in cases:
        ir = mdpdsl.check_file(EXAMPLES / name, params)
        best = {}
        for engine in ("numba", "numpy"):
            timed_solve(ir, engine)  # warm: numba's kernels loaded, numpy's caches filled
            runs = [timed_solve(ir, engine) for _ in range(args.repeat)]
            best[engine] = {k: min(r.get(k, 0.0) for r in runs) for k in runs[0]}
        rows = []
        for f in FUNCS + ["(whole solve)"]:
            a, b = best["numba"].get(f, 0.0), best["numpy"].get(f, 0.0)
            rows.append({"function": f, "numba_s": a, "numpy_s": b, "ratio": b / a if a > 0 else None})
        total = {e: sum(best[e].get(f, 0.0) for f in FUNCS) for e in best}
        rows.append({"function": "(these functions)", "numba_s": total["numba"], "numpy_s": total["numpy"],
                     "ratio": total["numpy"] / total["numba"] if total["numba"] > 0 else None})
        print(f"\n{name} {' '.join(f'{k}={v}' for k, v in params.items()) or 'defaults'}")
        print(table(rows, [("function", "function"), ("numba_s", "numba (s)"), ("numpy_s", "numpy (s)"),
                           ("ratio", "numpy / numba")]))


if __name__ == "__main__":
    main()
