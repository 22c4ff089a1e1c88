"""Solve times of this checkout and others, interleaved, best of ROUNDS (not a test).

    python bench/solve_against.py /path/to/this,/path/to/other[,...] ROUNDS

Each checkout runs its own ``.venv/bin/python`` on its own code: the 50x50 visit rover (backward, numba,
gs, vi) and the 30x30 measuring rover (backward, numba, gs, pi), the checkouts in turn each round so a
change in machine load hits all alike.  It prints a table of the best times, the ratio of each other
checkout to the first, and whether the values at the initial distribution are the same.
"""
import json
import subprocess
import sys

PROBE = r'''
import json, sys, time
import mdpdsl
from mdpdsl.solvers import solve
plan = json.loads(sys.argv[1]); out = {}
for name, params, backs in plan:
    m = mdpdsl.compile_file("examples/" + name, params, max_states=None)
    for b in backs:
        o = {"tol": 1e-12, "max_iter": 10_000} if b == "gs" else {}
        if b in ("numba", "gs"): solve(m, b, **o)  # load the JIT cache
        t0 = time.perf_counter(); pol = solve(m, b, **o); dt = time.perf_counter() - t0
        out[f"{name} {params} {b}"] = [dt, float(pol.value_at_init())]
print(json.dumps(out))
'''
roots = sys.argv[1].split(","); rounds = int(sys.argv[2])
plan = [["rover_visit.mdp", {"N": 50, "T": 100}, ["backward", "numba", "gs", "vi"]],
        ["rover_measure.mdp", {"N": 30, "T": 60}, ["backward", "numba", "gs", "pi"]]]
best = {r: {} for r in roots}
for k in range(rounds):
    for r in roots:
        res = json.loads(subprocess.run([f"{r}/.venv/bin/python", "-c", PROBE, json.dumps(plan)], cwd=r, check=True,
                                        capture_output=True, text=True).stdout)
        for key, (dt, v) in res.items():
            old = best[r].get(key)
            best[r][key] = [min(dt, old[0]) if old else dt, v]
        print(f"round {k + 1} {r}: " + ", ".join(f"{key.split()[-1]} {dt:.3f}" for key, (dt, _v) in res.items()), flush=True)
print("| case | " + " | ".join(roots) + " | ratio " + " / ".join(r.rsplit('/', 1)[-1] for r in roots[1:]) + " vs " + roots[0].rsplit('/', 1)[-1] + " | same value |")
for key in best[roots[0]]:
    ts = [best[r][key][0] for r in roots]; vs = {best[r][key][1] for r in roots}
    print(f"| {key} | " + " | ".join(f"{t:.3f}" for t in ts) + " | " + " / ".join(f"{t / ts[0]:.2f}" for t in ts[1:]) + f" | {len(vs) == 1} |")
