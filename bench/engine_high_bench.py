"""The exact split's high-level side, numba kernels against the numpy engine (not a test), in one process, warm.

    python bench/engine_high_bench.py [--model rover_visit.mdp] [-p N=40] [--n 300] [--repeats 3]

Per engine (best of ``--repeats``, each on a freshly solved split, numba's kernels loaded by a first
run): the controller's value at the initial states (the solve's query), its values from ``--n`` random
off-nominal states (codes drawn uniformly from the flat product) and one contingency plan from each of
20 of them.  Prints each figure and the ratio numpy / numba.  The low levels run in whichever engine
``npkernels`` provides for them.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, load_note  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.bilevel import derive  # noqa: E402
from mdpdsl.lower import Lowering  # noqa: E402


def measure(ir, engine, codes) -> tuple:
    bl = derive(ir, fidelity="exact", engine=engine)
    bl.solve()
    t0 = time.perf_counter()
    bl.value_at_init()
    t1 = time.perf_counter()
    bl.values(codes)
    t2 = time.perf_counter()
    for c in codes[:20]:
        bl.plan(int(c))
    t3 = time.perf_counter()
    return t1 - t0, t2 - t1, (t3 - t2) / 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="rover_visit.mdp")
    ap.add_argument("-p", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    params = dict(x.split("=", 1) for x in args.p)
    print(f"# high-level engines ({load_note()})")
    ir = mdpdsl.check_file(EXAMPLES / args.model, params)
    total = Lowering(ir).n_codes
    codes = np.random.default_rng(args.seed).choice(total, size=min(args.n, total), replace=False).astype(np.int64)
    measure(ir, "numba", codes[:5])  # load numba's kernels
    best = {}
    for _ in range(args.repeats):
        for engine in ("numba", "numpy"):
            got = measure(ir, engine, codes)
            best[engine] = [min(a, b) for a, b in zip(best.get(engine, got), got, strict=True)]
    print(f"{args.model} {params}")
    print("| | numba | numpy | numpy / numba |")
    print("|---|---:|---:|---:|")
    for i, what in enumerate(["value at the initial states", f"values from {codes.size} off-nominal states",
                              "one plan"]):
        a, b = best["numba"][i], best["numpy"][i]
        print(f"| {what} | {a * 1000:.1f} ms | {b * 1000:.1f} ms | {b / a:.2f} |")


if __name__ == "__main__":
    main()
