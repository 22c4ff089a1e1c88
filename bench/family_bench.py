"""Outcome families (not a test): compile bench/family_441.mdp, a 441-outcome family on 441 states x 6 actions.

    python bench/family_bench.py [--repeat 5]

Prints the best and median build time (lowering only, warm) and the whole
compile in a fresh process (parse, resolve, lower; ``mdpdsl compile --json``),
with the number of outcomes each build evaluates.  Target (issue 14): under 1 s.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import ROOT, cli_json, load_note  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.lower import compile_ir  # noqa: E402

MODEL = ROOT / "bench" / "family_441.mdp"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"# outcome family benchmark ({load_note()})")
    t0 = time.perf_counter()
    mir = mdpdsl.check_file(MODEL)
    resolve = time.perf_counter() - t0
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        m = compile_ir(mir)
        times.append(time.perf_counter() - t0)
    outcomes = m.n_states * m.n_actions * 441
    cold = cli_json("compile", MODEL)
    print(f"{MODEL.name}: {m.n_states} states x {m.n_actions} actions x 441 outcomes = {outcomes:,} evaluated, "
          f"{m.n_transitions:,} transitions after merging")
    print(f"resolve {resolve:.3f} s; lowering warm best {min(times):.3f} s, median {statistics.median(times):.3f} s; "
          f"fresh 'mdpdsl compile' build {cold['build_seconds']:.3f} s, whole process {cold['wall_seconds']:.3f} s")
    verdict = "meets" if cold["wall_seconds"] < 1.0 else "misses"
    print(f"{verdict} the 1 s target for the whole compile ({cold['wall_seconds']:.3f} s) "
          f"— the build alone takes {cold['build_seconds'] / 1.0:.0%} of it")


if __name__ == "__main__":
    main()
