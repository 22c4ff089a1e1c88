"""The controller's evaluation in whole ``mdpdsl solve --bilevel`` processes (not a test), optionally against
another checkout of mdpdsl, alternating the two.

    python bench/controller_bench.py [--repeat 3] [--against DIR] [--only TEXT] [--engine numba|numpy]

For each case, ``--repeat`` fresh processes of ``mdpdsl solve MODEL --bilevel --json``: the medians of the
whole process's wall time, the controller's evaluation (``evaluation_seconds``: ``value_at_init``) and the
solve, and the value at the initial distribution.  With ``--against DIR`` (a source tree of another commit,
e.g. ``git archive <commit> | tar -x -C DIR``) the same runs of that tree (run in DIR) alternate with
this one's, the ratios are printed, and the script fails if a value differs in any digit.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(__file__))
from common import ROOT, cli_json, load_note, table  # noqa: E402

CASES = [("examples/helicopter.mdp", []), ("examples/rover_targets.mdp", ["-p", "TARGETS=3"]),
         ("examples/rover_targets.mdp", ["-p", "TARGETS=5"]), ("tests/missions/courier7.mdp", []),
         ("tests/missions/glider_vents.mdp", [])]
COLUMNS = [("case", "case"), ("run", "run"), ("wall s", "process wall s"), ("eval s", "evaluation s"),
           ("solve s", "solve s"), ("peak MB", "peak MB"), ("value", "value at init")]


def run(path: str, params: list, tree, engine) -> dict:
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "MDPDSL_BILEVEL_ENGINE")}
    try:
        if tree:
            os.environ["PYTHONPATH"] = str(tree)
        else:
            os.environ.pop("PYTHONPATH", None)
        if engine:
            os.environ["MDPDSL_BILEVEL_ENGINE"] = engine
        return cli_json("solve", ROOT / path, *params, "--bilevel", cwd=tree)  # python -m imports cwd's mdpdsl
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--against", help="another mdpdsl source tree, run alternately with this one")
    ap.add_argument("--only", action="append", help="only the cases whose name contains this text")
    ap.add_argument("--engine", choices=("numba", "numpy"), help="force an engine (default: the split's own)")
    args = ap.parse_args()
    cases = [c for c in CASES if not args.only or any(o in f"{c[0]} {' '.join(c[1])}" for o in args.only)]
    trees = [("this", None)] + ([("against", os.path.abspath(args.against))] if args.against else [])
    print(f"# controller evaluation ({load_note()}; medians of {args.repeat} fresh processes"
          f"{', alternating with ' + args.against if args.against else ''})", flush=True)
    rows, failed = [], False
    for path, params in cases:
        name = f"{os.path.basename(path)} {' '.join(params[1::2]) or 'defaults'}"
        got = {label: [] for label, _t in trees}
        for _ in range(args.repeat):
            for label, tree in trees:
                got[label].append(run(path, params, tree, args.engine))
        med = {label: {k: statistics.median(float(r[key]) for r in runs)
                       for k, key in (("wall s", "wall_seconds"), ("eval s", "evaluation_seconds"),
                                      ("solve s", "solve_seconds"), ("peak MB", "peak_memory_mb"))}
               for label, runs in got.items()}
        for label, runs in got.items():
            values = {repr(r["value_at_init"]) for r in runs}
            rows.append({"case": name, "run": f"{label} ({runs[0].get('engine')})", **med[label],
                         "value": ", ".join(sorted(values))})
        if args.against:
            a, b = med["this"], med["against"]
            same = {repr(r["value_at_init"]) for r in got["this"]} == {repr(r["value_at_init"]) for r in got["against"]}
            failed |= not same
            print(f"{name}: this / against wall {a['wall s'] / b['wall s']:.2f}x, evaluation "
                  f"{a['eval s'] / max(b['eval s'], 1e-9):.2f}x; values {'identical' if same else 'DIFFER'}", flush=True)
    print()
    print(table(rows, COLUMNS))
    print(f"# {load_note()}")
    if failed:
        raise SystemExit("the values differ")


if __name__ == "__main__":
    main()
