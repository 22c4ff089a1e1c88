"""The numpy block evaluator's cost on small blocks (not a test): ``Lowering.evaluate`` per call.

    python bench/evaluator_bench.py [--rounds 5] [--calls 15] [--against DIR]

Cases: the helicopter split's flat step (examples/helicopter.mdp, K=4, numpy
engine: one batch block of 6,864 representative states, what ``solve
--bilevel`` evaluates), and the whole grid of a few small examples.  "first"
is the first block of a freshly checked model (what a ``mdpdsl`` process
pays: nothing about the model is known yet), "again" a second block of the
same lowering.  Each figure is the median over ``--calls`` models (blocks),
and the median of those over ``--rounds`` fresh processes.

``--against DIR`` also runs the code of another checkout (a directory holding
an ``mdpdsl`` package, e.g. ``git archive REF mdpdsl grammars | tar -x -C DIR``),
in turn with this one each round so that the machine's load hits both alike,
and prints the ratio this / that.  The load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(__file__))
from common import ROOT, load_note, table  # noqa: E402

#: (label, example, params, kind): kind "split" is the bi-level flat step's block, "grid" the whole state grid.
CASES = [
    ("helicopter split flat step", "helicopter.mdp", {}, "split"),
    ("helicopter K=2 T=10 grid", "helicopter.mdp", {"TARGETS": 2, "T": 10}, "grid"),
    ("rover_visit N=8 grid", "rover_visit.mdp", {"N": 8}, "grid"),
    ("rover_measure_drill grid", "rover_measure_drill.mdp", {}, "grid"),
    ("slippery_grid grid", "slippery_grid.mdp", {}, "grid"),
]

PROBE = r'''
import json, statistics, sys, time
root, plan, calls = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
if root:  # another checkout's package instead of this environment's (editable) install
    sys.meta_path[:] = [f for f in sys.meta_path if not type(f).__module__.startswith("__editable__")]
    sys.path.insert(0, root)
import mdpdsl
from mdpdsl.lower import Lowering
out = {}
for label, path, params, kind in plan:
    def blocks():
        mir = mdpdsl.check_file(path, params)
        if kind == "split":
            from mdpdsl.bilevel import derive
            from mdpdsl.bilevel.exact import _FlatStepBuild
            bl = derive(mir)
            b = _FlatStepBuild(bl)
            codes = b.codes(0, b.nZ)
            return bl.flat, lambda: bl.flat.batch_block(codes)
        low = Lowering(mir)
        return low, lambda: low.grid_block(0, low.shape[0])
    first, again = [], []
    for i in range(calls + 1):
        low, make = blocks()
        t0 = time.perf_counter(); low.evaluate(make()); t1 = time.perf_counter()
        low.evaluate(make()); t2 = time.perf_counter()
        if i:  # the first model of a process also pays for imports and numpy's first calls
            first.append(t1 - t0); again.append(t2 - t1)
    out[label] = [statistics.median(first), statistics.median(again)]
print(json.dumps({"file": mdpdsl.__file__, "times": out}))
'''


def probe(root: str, calls: int) -> dict:
    plan = [[label, str(ROOT / "examples" / name), params, kind] for label, name, params, kind in CASES]
    got = subprocess.run([sys.executable, "-c", PROBE, root, json.dumps(plan), str(calls)], cwd=ROOT, check=True,
                         capture_output=True, text=True)
    data = json.loads(got.stdout)
    if root:
        assert data["file"].startswith(os.path.abspath(root)), data["file"]
    return data["times"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="fresh processes per checkout")
    ap.add_argument("--calls", type=int, default=15, help="models (blocks) timed per process and case")
    ap.add_argument("--against", metavar="DIR", help="also time the mdpdsl package in DIR, in turn with this one")
    args = ap.parse_args()
    roots = {"this": ""} | ({"that": args.against} if args.against else {})
    runs = {name: [] for name in roots}
    print(load_note(), flush=True)
    for r in range(args.rounds):
        for name, root in roots.items():
            runs[name].append(probe(root, args.calls))
        print(f"round {r + 1}: " + "; ".join(
            f"{name} {runs[name][-1][CASES[0][0]][0] * 1e3:.1f} ms" for name in roots) + f" ({CASES[0][0]}, first)",
              flush=True)
    rows = []
    for label, *_ in CASES:
        row = {"case": label}
        for name in roots:
            for k, when in enumerate(("first", "again")):
                row[f"{name} {when}"] = statistics.median(run[label][k] for run in runs[name]) * 1e3
        if args.against:
            for when in ("first", "again"):
                row[f"ratio {when}"] = row[f"this {when}"] / row[f"that {when}"]
        rows.append(row)
    cols = [("case", "case")] + [(f"{n} {w}", f"{n} {w} ms") for n in roots for w in ("first", "again")]
    if args.against:
        cols += [("ratio first", "this / that, first"), ("ratio again", "this / that, again")]
    print(f"\n## Lowering.evaluate per call (median of {args.calls} blocks, median of {args.rounds} processes)\n")
    print(table(rows, cols))
    print("\n" + load_note())


if __name__ == "__main__":
    main()
