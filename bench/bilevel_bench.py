"""Bi-level quality, speed and memory (not a test): the exact fidelity against the flat optimum.

    python bench/bilevel_bench.py [--write docs/bilevel.md] [--audit 200] [--only helicopter]
    python bench/bilevel_bench.py --audit 0 --only "rover_visit.mdp N=50" --only "helicopter.mdp defaults"

For every example with a bi-level structure and the Experiment 3 ladder
(rover_visit N = 10..50, T = 2N), three fresh processes each: the flat model
solved by exact backward induction (``solve --backend backward``: solve time
and the process's peak memory), the exact bi-level split (``solve --bilevel``:
the same two figures), and ``solve --bilevel --audit N`` — the controller's
exact value against the flat optimum from N random non-terminal states (mean
and worst ratio, share within 1 %) and at the initial distribution.  The time
and memory ratios compare the first two runs, made one after the other on the
same machine (the load average is printed); each process's wall time (start-up,
compile, solve, report) is printed too, not tabled.
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, ROOT, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.bilevel import derive  # noqa: E402
from mdpdsl.files import atomic_write  # noqa: E402

AUDIT_MAX_STATES = 60_000_000  # the audit keeps V* of every state of the product (8 bytes each)
CASES = [("rover_visit.mdp", {"N": n}) for n in (10, 20, 30, 40, 50)] + [
    ("rover_measure.mdp", {}),
    ("rover_measure.mdp", {"N": 30, "T": 60}),
    ("rover_measure_drill.mdp", {}),
    ("rover_targets.mdp", {"TARGETS": 3}),
    ("rover_targets.mdp", {"TARGETS": 5}),
    ("rover_targets.mdp", {"TARGETS": 10, "T": 20}),
    ("helicopter.mdp", {}),
    ("helicopter.mdp", {"TARGETS": 8, "T": 60, "B": 20}),
]
COLUMNS = [("model", "model"), ("params", "params"), ("K", "K"), ("flat states", "flat states"), ("engine", "engine"),
           ("flat s", "flat s"), ("bi-level s", "bi-level s"), ("time fraction", "time / flat"),
           ("flat MB", "flat peak MB"), ("bi-level MB", "bi-level peak MB"), ("memory fraction", "memory / flat"),
           ("init ratio", "value / optimum at init"), ("mean", "audit mean"), ("worst", "audit worst"),
           ("within", "audit within 1 %")]


def _params_text(params: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items()) or "defaults"


def run_case(name: str, params: dict, n_audit: int) -> dict:
    """One row: flat and bi-level solves in separate processes, then the audit."""
    pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
    flat = cli_json("solve", EXAMPLES / name, *pargs, "--backend", "backward")
    bl = cli_json("solve", EXAMPLES / name, *pargs, "--bilevel")
    row = {"model": name, "params": _params_text(params),
           "K": None, "flat states": flat["states"], "engine": bl.get("engine", ""), "flat optimum": flat["value_at_init"],
           "flat s": flat["solve_seconds"], "bi-level s": bl["solve_seconds"],
           "time fraction": bl["solve_seconds"] / flat["solve_seconds"],
           "flat MB": flat["peak_memory_mb"], "bi-level MB": bl["peak_memory_mb"],
           "flat wall s": flat["wall_seconds"], "bi-level wall s": bl["wall_seconds"],
           "memory fraction": bl["peak_memory_mb"] / flat["peak_memory_mb"],
           "bi-level value": bl["value_at_init"], "init ratio": bl["value_at_init"] / flat["value_at_init"]}
    if n_audit and flat["states"] <= AUDIT_MAX_STATES:
        a = cli_json("solve", EXAMPLES / name, *pargs, "--bilevel", "--audit", n_audit)["audit"]
        row.update(mean=a["mean_ratio"], worst=a["worst_ratio"], within=a["within_1pct"], audited=a["n"])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", metavar="MD", help="also write the table to this markdown file")
    ap.add_argument("--audit", type=int, default=200, help="audited states per case (0: no audit)")
    ap.add_argument("--only", action="append", default=None,
                    help="only the cases whose 'model params' text contains this, e.g. 'helicopter' or "
                         "'rover_targets.mdp TARGETS=5' ('defaults' for no parameters); may be repeated")
    args = ap.parse_args()
    note = load_note()
    print(f"# bi-level benchmark ({note})")
    rows = []
    for name, params in CASES:
        if args.only and not any(o in f"{name} {_params_text(params)}" for o in args.only):
            continue
        r = run_case(name, params, args.audit)
        r["K"] = derive(mdpdsl.check_file(EXAMPLES / name, params)).n_targets
        rows.append(r)
        audit = (f"; audit mean {r['mean']:.6f}, worst {r['worst']:.6f}, within 1 % {100 * r['within']:.1f} %"
                 if "mean" in r else "")
        print(f"{name} {r['params']} ({r['engine']} engine): flat {r['flat s']:.3f} s {r['flat MB']:.0f} MB; bi-level {r['bi-level s']:.3f} s "
              f"{r['bi-level MB']:.0f} MB (time {r['time fraction']:.3f}x, memory {r['memory fraction']:.3f}x; whole "
              f"processes {r['flat wall s']:.2f} s and {r['bi-level wall s']:.2f} s); "
              f"init {r['bi-level value']:.8g} / {r['flat optimum']:.8g} = {r['init ratio']:.6f}{audit}", flush=True)
    for r in rows:  # ratios to six places: "1.000" would hide a loss of 0.04 %
        for key in ("init ratio", "mean", "worst", "within"):
            if r.get(key) is not None:
                r[key] = f"{r[key]:.6f}"
    md = table(rows, COLUMNS)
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
