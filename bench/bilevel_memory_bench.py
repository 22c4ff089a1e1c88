"""The bi-level memory estimate against the measured peak (not a test).

    python bench/bilevel_memory_bench.py [--only helicopter]

For each case, the estimate ``E601`` uses for ``solve --bilevel``
(:func:`mdpdsl.parallel.memory.estimate`, ``"bilevel"``: see
:mod:`mdpdsl.bilevel.footprint`) and the peak resident memory of a fresh
``mdpdsl solve --bilevel`` process.  Target (issue 13): the estimate at least
the peak and within 1.5x of it.  Run it once beforehand, or after a change
to the kernels: a cold numba cache compiles them and that run peaks higher.
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.parallel.memory import estimate  # noqa: E402

CASES = [
    ("rover_visit.mdp", {"N": 10}), ("rover_visit.mdp", {"N": 20}), ("rover_visit.mdp", {"N": 50}),
    ("rover_measure.mdp", {"N": 30, "T": 60}), ("rover_measure_drill.mdp", {}),
    ("rover_targets.mdp", {"TARGETS": 3}), ("rover_targets.mdp", {"TARGETS": 5}),
    ("rover_targets.mdp", {"TARGETS": 10, "T": 20}),
    ("helicopter.mdp", {}), ("helicopter.mdp", {"TARGETS": 8, "T": 60, "B": 20}),
    ("helicopter.mdp", {"TARGETS": 8, "T": 100, "B": 30}),
]
COLUMNS = [("model", "model"), ("params", "params"), ("estimate MB", "estimate MB"), ("peak MB", "measured peak MB"),
           ("ratio", "estimate / peak")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", default=None, help="only the cases whose model name contains this")
    args = ap.parse_args()
    print(f"# bi-level memory estimate ({load_note()})")
    rows = []
    for name, params in CASES:
        if args.only and args.only not in name:
            continue
        est = estimate(mdpdsl.check_file(EXAMPLES / name, params), "bilevel")
        pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
        peak = cli_json("solve", EXAMPLES / name, *pargs, "--bilevel")["peak_memory_mb"]
        mb = est.bytes / 2**20
        row = {"model": name, "params": " ".join(f"{k}={v}" for k, v in params.items()) or "defaults",
               "estimate MB": mb, "peak MB": peak, "ratio": mb / peak}
        rows.append(row)
        print(f"{name} {row['params']}: estimate {mb:.0f} MB, measured peak {peak:.0f} MB, ratio {mb / peak:.2f} "
              f"({est.text()})", flush=True)
    print()
    print(table(rows, COLUMNS))
    within = all(1.0 <= r["ratio"] <= 1.5 for r in rows)
    print(f"\nevery estimate within 1.0-1.5x of the peak: {'yes' if within else 'no'}")


if __name__ == "__main__":
    main()
