"""Scale (not a test): exact flat solves of the many-target rover, matrix-free, against the bi-level split.

    python bench/scale_bench.py [--ks 3,5,8,10] [--flat-only 12] [--bilevel-only 15] [--backward 3,5] [--smoke]

Each run is a fresh ``mdpdsl solve`` process (so "peak" is that process's
peak resident memory).  Flat: ``--backend matrixfree`` (the default) solves
clock layer by layer without building P, evaluating the model's generated
kernels on the fly and keeping the initial layer's values and int8 actions;
``--backward`` also runs the streamed ``backward`` (numpy-built layers) for
the listed K.  Bi-level: ``--bilevel`` (exact fidelity); its value is the
controller's exact expected return on the flat model.  Targets (issue #6,
N=50, T=100): K=10 flat exact in under 60 s with peak memory under 8 GB;
bi-level at K=10 within 95 % of that optimum in under 10 s; K=15 bi-level in
under 30 s.  Issue 17: K=10 flat exact under 5 s and 3 GB; K=12 flat works.

Also printed: what dropping the flags of targets whose window has closed
would save (the fraction of backups on states that differ only in such flags).
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, cli_json, load_note, table, warm_kernels  # noqa: E402

import mdpdsl  # noqa: E402

MODEL = EXAMPLES / "rover_targets.mdp"


def dead_flag_saving(k: int) -> float:
    m = mdpdsl.check_file(MODEL, {"TARGETS": k})
    tf = m.tables["tf"].array
    T = m.params["T"]
    saved = sum(1 - 2.0 ** (-int((t > tf).sum())) for t in range(1, T + 2))
    return saved / (T + 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ks", default="3,5,8,10")
    ap.add_argument("--flat-only", default="12")
    ap.add_argument("--bilevel-only", default="15")
    ap.add_argument("--backward", default="", help="also time the streamed backward backend for these K")
    ap.add_argument("--smoke", action="store_true", help="a 12x12 grid, K = 3 (the CI run)")
    args = ap.parse_args()
    extra = ("-p", "N=12") if args.smoke else ()
    if args.smoke:
        args.ks, args.flat_only, args.bilevel_only, args.backward = "3", "", "", "3"
    print(f"# scale benchmark, rover_targets {'N=12' if args.smoke else 'N=50 T=100'} ({load_note()})")
    flat_cmd = ("solve", MODEL, *extra, "--backend", "matrixfree", "--keep-values", "initial")
    # A new model's kernels are compiled once per machine (then loaded from the disk cache): do that first.
    params = {"N": 12} if args.smoke else {}
    for k in sorted({int(x) for x in ",".join([args.ks, args.flat_only, args.backward]).split(",") if x}):
        print(f"K={k}: kernels compiled (or loaded) in {warm_kernels(MODEL, {**params, 'TARGETS': k}):.1f} s, once",
              flush=True)
    for k in [int(x) for x in args.backward.split(",") if x]:
        old = cli_json("solve", MODEL, *extra, "-p", f"TARGETS={k}", "--backend", "backward", "--keep-values", "initial")
        new = cli_json(*flat_cmd, "-p", f"TARGETS={k}")
        print(f"K={k}: streamed backward {old['solve_seconds']:.2f} s (peak {old['peak_memory_mb']:.0f} MiB), "
              f"matrixfree {new['solve_seconds']:.2f} s (peak {new['peak_memory_mb']:.0f} MiB); same value: "
              f"{old['value_at_init'] == new['value_at_init']}", flush=True)
    rows = []
    for k in [int(x) for x in args.ks.split(",") if x]:
        flat = cli_json(*flat_cmd, "-p", f"TARGETS={k}")
        bl = cli_json("solve", MODEL, *extra, "-p", f"TARGETS={k}", "--bilevel")
        rows.append({"K": k, "states": flat["states"], "flat s": flat["solve_seconds"], "flat peak MiB": flat["peak_memory_mb"],
                     "flat value": flat["value_at_init"], "bilevel s": bl["solve_seconds"],
                     "bilevel peak MiB": bl["peak_memory_mb"], "bilevel value": bl["value_at_init"],
                     "fraction": bl["value_at_init"] / flat["value_at_init"], "HL states": bl["high_level_states"],
                     "dead-flag saving": dead_flag_saving(k)})
        r = rows[-1]
        print(f"K={k}: flat {r['states']:,} states in {r['flat s']:.2f} s (peak {r['flat peak MiB']:.0f} MiB), "
              f"value {r['flat value']:.10g}; bi-level {r['bilevel s']:.2f} s (peak {r['bilevel peak MiB']:.0f} MiB), "
              f"value {r['bilevel value']:.10g} = {100 * r['fraction']:.4f} % of the optimum", flush=True)
    for k in [int(x) for x in args.flat_only.split(",") if x]:
        flat = cli_json(*flat_cmd, "-p", f"TARGETS={k}")
        rows.append({"K": k, "states": flat["states"], "flat s": flat["solve_seconds"], "flat peak MiB": flat["peak_memory_mb"],
                     "flat value": flat["value_at_init"], "dead-flag saving": dead_flag_saving(k)})
        print(f"K={k}: flat {flat['states']:,} states in {flat['solve_seconds']:.2f} s (peak {flat['peak_memory_mb']:.0f} MiB), "
              f"value {flat['value_at_init']:.10g} (whole process {flat['wall_seconds']:.2f} s)", flush=True)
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
