"""What rounds of rollout over the exact controller buy and cost (not a test).

    python bench/rollout_bench.py [--audit 300] [--seed 7] [--rounds 0 1 2] [--only NAME ...]

For each mission, one fresh process of ``mdpdsl solve F --bilevel --audit N --seed S --rollout R --json``
per number of rounds ``R`` (0: the exact controller itself).  Prints the audit's figures, and the
evaluation time (at the initial distribution) plus the audit's time after its flat solve, as a ratio of
0 rounds' (the solve is the same: the rollout only changes how the controller is evaluated and run).
"""

from __future__ import annotations

import argparse
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, ROOT, cli_json, load_note, table  # noqa: E402

MISSIONS = ROOT / "tests" / "missions"
CASES = [
    (MISSIONS / "glider_vents.mdp", {"CURRENT": 0.4}),
    (MISSIONS / "rover12_band.mdp", {"BAND": 5}),
    (MISSIONS / "courier7.mdp", {}),
    (MISSIONS / "auv_vents.mdp", {"DRIFT": 0.3, "HOLD": 0.15}),
    (MISSIONS / "storm_drill.mdp", {}),
    (EXAMPLES / "helicopter.mdp", {}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 5}),
]
COLUMNS = [("model", "model"), ("params", "params"), ("controller", "rollout"), ("mean", "audit mean"),
           ("worst", "audit worst"), ("within", "within 1 %"), ("init", "init ratio"), ("eval", "evaluation s"),
           ("audit s", "audit s"), ("cost", "eval+audit / first")]


def _params_text(params: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items()) or "defaults"


def run(path, params, n: int, seed: int, rounds: int) -> dict:
    args = ["solve", path, "--bilevel", "--audit", n, "--seed", seed, "--rollout", rounds]
    for k, v in params.items():
        args += ["-p", f"{k}={v}"]
    data = cli_json(*args)
    a = data["audit"]
    return {"mean": f"{a['mean_ratio']:.6f}", "worst": f"{a['worst_ratio']:.6f}",
            "within": f"{100 * a['within_1pct']:.1f} %", "init": f"{a['init_ratio']:.6f}",
            "eval": f"{data['evaluation_seconds']:.2f}", "audit s": f"{a['audit_seconds']:.2f}",
            "_cost": data["evaluation_seconds"] + a["audit_seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--audit", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--rounds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--only", nargs="*", default=None, help="cases whose 'file params' text contains one of these")
    args = ap.parse_args()
    print(f"# rollout benchmark ({load_note()})")
    rows = []
    for path, params in CASES:
        label = f"{path.name} {_params_text(params)}"
        if args.only and not any(o in label for o in args.only):
            continue
        got = [(rounds, run(path, params, args.audit, args.seed, rounds)) for rounds in args.rounds]
        first = got[0][1]["_cost"]
        for rounds, r in got:
            rows.append({"model": path.name, "params": _params_text(params), "controller": f"{rounds} rounds", **r,
                         "cost": f"{r['_cost'] / max(first, 1e-9):.2f}x"})
        print(f"{label}: worst " + " -> ".join(r["worst"] for _n, r in got)
              + ", cost " + " -> ".join(row["cost"] for row in rows[-len(got):]), flush=True)
    print(table(rows, COLUMNS))


if __name__ == "__main__":
    main()
