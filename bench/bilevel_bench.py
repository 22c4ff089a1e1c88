"""Bi-level quality and speed (not a test): the exact fidelity against the flat optimum.

    python bench/bilevel_bench.py [--write docs/bilevel_results.md]

On the Experiment 3 ladder (rover_visit N = 10..50, T = 2N) and the
measurement rovers: the flat optimum (exact backward induction) and its
solve time, the bi-level controller's exact value (its expected return on the
flat model, not a sample) and solve time, per fidelity.  Issue #4 asks for at
least 95 % of the flat optimum (the paper reports 78 %) at a fraction of the
flat solve time.  The flat time is given twice: exact backward induction
(this project's default for clocked models, one pass) and value iteration
(`vi`, the flat solver the paper compares against), measured in the same run.
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, ROOT, cli_json, load_note, table  # noqa: E402

from mdpdsl.files import atomic_write  # noqa: E402

VI_MAX_STATES = 3_000_000  # in-memory flat value iteration beyond this takes minutes
CASES = [("rover_visit.mdp", {"N": n}) for n in (10, 20, 30, 40, 50)] + [
    ("rover_measure.mdp", {}),
    ("rover_measure.mdp", {"N": 30, "T": 60}),
    ("rover_measure_drill.mdp", {}),
    ("rover_targets.mdp", {"TARGETS": 5}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", metavar="MD", help="also write the table to this markdown file")
    ap.add_argument("--fidelities", default="exact,optimistic,declared")
    ap.add_argument("--no-vi", action="store_true", help="skip the flat value-iteration timings")
    args = ap.parse_args()
    note = load_note()
    print(f"# bi-level benchmark ({note})")
    rows = []
    for name, params in CASES:
        pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
        flat = cli_json("solve", EXAMPLES / name, *pargs, "--backend", "backward")
        flat_vi = None
        if not args.no_vi and flat["states"] <= VI_MAX_STATES:
            flat_vi = cli_json("solve", EXAMPLES / name, *pargs, "--backend", "vi")
        for fid in args.fidelities.split(","):
            try:
                bl = cli_json("solve", EXAMPLES / name, *pargs, "--bilevel", "--fidelity", fid)
            except RuntimeError as exc:
                if "E703" in str(exc):
                    continue  # e.g. no heuristic declared for 'declared'
                raise
            rows.append({"model": name, "params": " ".join(f"{k}={v}" for k, v in params.items()) or "defaults",
                         "fidelity": fid, "flat states": flat["states"], "flat optimum": flat["value_at_init"],
                         "flat s": flat["solve_seconds"], "bi-level value": bl["value_at_init"],
                         "fraction": bl["value_at_init"] / flat["value_at_init"], "bi-level s": bl["solve_seconds"],
                         "time fraction": bl["solve_seconds"] / flat["solve_seconds"],
                         "decision points": bl["high_level_states"],
                         "flat vi s": flat_vi["solve_seconds"] if flat_vi else None,
                         "vi fraction": bl["solve_seconds"] / flat_vi["solve_seconds"] if flat_vi else None})
            r = rows[-1]
            print(f"{name} {r['params']} [{fid}]: flat {r['flat optimum']:.8g} in {r['flat s']:.3f} s; bi-level "
                  f"{r['bi-level value']:.8g} ({100 * r['fraction']:.3f} %) in {r['bi-level s']:.3f} s "
                  f"({100 * r['time fraction']:.1f} % of the flat time)", flush=True)
    md = table(rows, [("model", "model"), ("params", "params"), ("fidelity", "fidelity"), ("flat states", "flat states"),
                      ("flat optimum", "flat optimum"), ("flat s", "flat s"), ("bi-level value", "bi-level value"),
                      ("fraction", "value / optimum"), ("bi-level s", "bi-level s"), ("time fraction", "time / flat time"),
                      ("flat vi s", "flat vi s"), ("vi fraction", "time / flat vi time"),
                      ("decision points", "decision points")])
    print()
    print(md)
    if args.write:
        out = ROOT / args.write
        text = out.read_text() if out.exists() else ""
        start, end = "<!-- bilevel_bench:start -->", "<!-- bilevel_bench:end -->"
        block = f"{start}\n\nMeasured by `python bench/bilevel_bench.py --write {args.write}` ({note}).\n\n{md}\n\n{end}"
        if start in text and end in text:
            text = text[:text.index(start)] + block + text[text.index(end) + len(end):]
        else:
            text = text.rstrip() + "\n\n" + block + "\n"
        atomic_write(out, lambda f: f.write(text), mode="w")
        print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
