"""Scale (not a test): exact flat solves of the many-target rover, streamed, against the bi-level split.

    python bench/scale_bench.py [--ks 3,5,8,10] [--bilevel-only 15]

Each run is a fresh ``mdpdsl solve`` process (so "peak" is that process's
peak resident memory).  Flat: ``--backend backward`` builds and solves clock
layer by layer, keeping the initial layer's values and int8 actions.
Bi-level: ``--bilevel`` (exact fidelity); its value is the controller's exact
expected return on the flat model.  Targets (issue #6, N=50, T=100): K=10
flat exact in under 60 s with peak memory under 8 GB; bi-level at K=10 within
95 % of that optimum in under 10 s; K=15 bi-level in under 30 s.

Also printed: what dropping the flags of targets whose window has closed
would save (the fraction of backups on states that differ only in such flags).
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402

MODEL = EXAMPLES / "rover_targets.mdp"


def dead_flag_saving(k: int) -> float:
    m = mdpdsl.check_file(MODEL, {"TARGETS": k})
    tf = m.tables["tf"].array
    T = m.params["T"]
    saved = sum(1 - 2.0 ** (-int((t > tf).sum())) for t in range(1, T + 2))
    return saved / (T + 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ks", default="3,5,8,10")
    ap.add_argument("--bilevel-only", default="15")
    args = ap.parse_args()
    print(f"# scale benchmark, rover_targets N=50 T=100 ({load_note()})")
    rows = []
    for k in [int(x) for x in args.ks.split(",") if x]:
        flat = cli_json("solve", MODEL, "-p", f"TARGETS={k}", "--backend", "backward", "--keep-values", "initial")
        bl = cli_json("solve", MODEL, "-p", f"TARGETS={k}", "--bilevel")
        rows.append({"K": k, "states": flat["states"], "flat s": flat["solve_seconds"], "flat peak MiB": flat["peak_memory_mb"],
                     "flat value": flat["value_at_init"], "bilevel s": bl["solve_seconds"],
                     "bilevel peak MiB": bl["peak_memory_mb"], "bilevel value": bl["value_at_init"],
                     "fraction": bl["value_at_init"] / flat["value_at_init"], "HL states": bl["high_level_states"],
                     "dead-flag saving": dead_flag_saving(k)})
        r = rows[-1]
        print(f"K={k}: flat {r['states']:,} states in {r['flat s']:.2f} s (peak {r['flat peak MiB']:.0f} MiB), "
              f"value {r['flat value']:.10g}; bi-level {r['bilevel s']:.2f} s (peak {r['bilevel peak MiB']:.0f} MiB), "
              f"value {r['bilevel value']:.10g} = {100 * r['fraction']:.4f} % of the optimum", flush=True)
    for k in [int(x) for x in args.bilevel_only.split(",") if x]:
        bl = cli_json("solve", MODEL, "-p", f"TARGETS={k}", "--bilevel")
        flat_states = bl["flat_states"]
        rows.append({"K": k, "states": flat_states, "bilevel s": bl["solve_seconds"],
                     "bilevel peak MiB": bl["peak_memory_mb"], "bilevel value": bl["value_at_init"],
                     "HL states": bl["high_level_states"], "dead-flag saving": dead_flag_saving(k)})
        print(f"K={k}: flat {flat_states:,} states (not built); bi-level {bl['solve_seconds']:.2f} s "
              f"(peak {bl['peak_memory_mb']:.0f} MiB), value {bl['value_at_init']:.10g}", flush=True)
    print()
    print(table(rows, [("K", "targets"), ("states", "flat states"), ("flat s", "flat exact s"),
                       ("flat peak MiB", "flat peak MiB"), ("flat value", "flat optimum"), ("bilevel s", "bi-level s"),
                       ("bilevel peak MiB", "bi-level peak MiB"), ("bilevel value", "bi-level value"),
                       ("fraction", "bi-level / optimum"), ("HL states", "decision points"),
                       ("dead-flag saving", "closed-window flags could save")]))


if __name__ == "__main__":
    main()
