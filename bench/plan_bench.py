"""Planning latency (not a test): contingency plans from 1,000 random off-nominal states.

    python bench/plan_bench.py [--model rover_visit.mdp] [-p N=50] [--n 1000]

After the offline solve, each plan starts from a random state (random
position, time and tracking flags): most were never seen by the high level, so
their value is computed on demand from the cached low-level solutions.
Target (issue #4): median under 10 ms.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="rover_visit.mdp")
    ap.add_argument("-p", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--fidelity", default="exact")
    ap.add_argument("--alternatives", type=int, default=None, help="options besides its best one the exact controller weighs")
    ap.add_argument("--weigh-ties", action="store_true", help="the exact controller also weighs tied moves")
    ap.add_argument("--no-weigh-ties", action="store_true", help="the exact controller does not weigh tied moves")
    ap.add_argument("--no-lookahead", action="store_true", help="the exact controller without its one-step lookahead")
    ap.add_argument("--rollout", type=int, default=None, help="rounds of rollout over the exact controller (default: auto)")
    args = ap.parse_args()
    params = dict(x.split("=", 1) for x in args.p)
    print(f"# plan benchmark ({load_note()})")
    mir = mdpdsl.check_file(EXAMPLES / args.model, params)
    bl = derive(mir, fidelity=args.fidelity, weigh_ties=True if args.weigh_ties else (False if args.no_weigh_ties else None), lookahead=not args.no_lookahead,
                rollout=args.rollout, **({} if args.alternatives is None else {"alternatives": args.alternatives}))
    t0 = time.perf_counter()
    bl.solve()
    offline = time.perf_counter() - t0
    print(f"{args.model} {params}: offline solve {offline:.3f} s, {bl.high.codes.size:,} decision points")
    rng = np.random.default_rng(args.seed)
    codec = bl.codec
    comps = codec.components
    states = []
    for _ in range(args.n):
        s = {}
        for c in comps:
            if c.is_clock:
                s[c.name] = int(rng.integers(c.lo, c.lo + c.size - 1))  # a live time (not the final layer)
            elif c.kind == "bool":
                s[c.name] = bool(rng.integers(0, 2))
            elif c.kind == "enum":
                s[c.name] = c.labels[int(rng.integers(0, c.size))]
            else:
                s[c.name] = int(rng.integers(c.lo, c.lo + c.size))
        states.append(s)
    known_before = bl.high.codes.size
    lat, lat_json = [], []
    for s in states:
        t0 = time.perf_counter()
        plan = bl.plan(s)
        t1 = time.perf_counter()
        plan.to_json()
        t2 = time.perf_counter()
        lat.append(t1 - t0)
        lat_json.append(t2 - t0)
    ms = np.array(lat) * 1000
    msj = np.array(lat_json) * 1000
    print(f"{args.n} random states ({bl.high.codes.size - known_before:,} decision points added on demand)")
    print(f"plan:           median {np.median(ms):.2f} ms, p90 {np.percentile(ms, 90):.2f} ms, max {ms.max():.2f} ms")
    print(f"plan + to_json: median {np.median(msj):.2f} ms, p90 {np.percentile(msj, 90):.2f} ms, max {msj.max():.2f} ms")
    print(f"median under 10 ms: {'yes' if np.median(ms) < 10 else 'no'}")


if __name__ == "__main__":
    main()
