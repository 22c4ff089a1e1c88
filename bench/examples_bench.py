"""Check and compile time of every example, this checkout against another (not a test), and the same numbers.

    python bench/examples_bench.py --against /work/wt/base2 [--repeat 5]

For each example (default parameters, plus the paper-sized rover), each
checkout's own ``.venv/bin/python`` times, in one process, ``check_file``
(parse + resolve) and ``compile_ir`` (the full build): the least CPU time
of ``--repeat`` runs after one warm-up.  The checkouts run in turn,
``--rounds`` times, so a change in machine load hits both; the best of the
rounds is reported.  It prints both times and their ratio
(this / other), and a digest of each compiled model's matrices (P, R, mask,
terminal, initial distribution; integers hashed as int64 and reals as float64,
so a narrower index type is still the same numbers): the digests must agree.
An example the other checkout does not have is timed here only and left out
of the ratios.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import ROOT, load_note  # noqa: E402

#: Every example at its default parameters (rover_targets, 2.6e8 states by default, at a size that fits in memory),
#: and the paper-sized rover.
CASES = [(p.name, {"N": 20, "TARGETS": 3} if p.name == "rover_targets.mdp" else {})
         for p in sorted((ROOT / "examples").glob("*.mdp"))] + [("rover_visit.mdp", {"N": 50, "T": 100})]

_PROBE = r"""
import hashlib, json, sys, time
import numpy as np
import mdpdsl
from mdpdsl.lower import compile_ir

name, params, repeat = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
path = "examples/" + name

def timed(fn):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.process_time()  # CPU time: less disturbed than wall time by other processes on the machine
        out = fn()
        times.append(time.process_time() - t0)
    return min(times), out

check, mir = timed(lambda: mdpdsl.check_file(path, params))
build, m = timed(lambda: compile_ir(mir, max_states=None))
h = hashlib.sha256()
for a in (m.P.indptr, m.P.indices, m.P.data, m.R, m.mask, m.terminal, m.init_index, m.init_prob):
    a = np.asarray(a)
    a = np.ascontiguousarray(a.astype({"i": np.int64, "u": np.int64, "f": np.float64}.get(a.dtype.kind, a.dtype)))
    h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
print(json.dumps({"check": check, "compile": build, "states": m.n_states, "digest": h.hexdigest()}))
"""


def _run(root: Path, name: str, params: dict, repeat: int) -> dict:
    out = subprocess.run([str(root / ".venv" / "bin" / "python"), "-c", _PROBE, name, json.dumps(params), str(repeat)],
                         check=True, capture_output=True, text=True, cwd=root)
    return json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", type=Path, required=True, help="the other checkout (with its own .venv)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    roots = {"this": ROOT, "other": args.against.resolve()}
    print(f"# examples: check and compile, this = {roots['this']}, other = {roots['other']} ({load_note()}); "
          f"best CPU time of {args.repeat} runs x {args.rounds} rounds")
    print("| example | params | states | check this / other (s) | ratio | compile this / other (s) | ratio | same matrices |")
    print("|---|---|---|---|---|---|---|---|")
    ratios = {"check": [], "compile": []}
    same = True
    for name, params in CASES:
        here = {k: root for k, root in roots.items() if (root / "examples" / name).is_file()}
        got: dict = {}
        for _ in range(args.rounds):
            for k, root in here.items():
                run = _run(root, name, params, args.repeat)
                best = got.setdefault(k, run)
                for key in ("check", "compile"):
                    best[key] = min(best[key], run[key])
        t, o = got["this"], got.get("other")
        if o is None:
            print(f"| {name} | {' '.join(f'{k}={v}' for k, v in params.items())} | {t['states']:,} "
                  f"| {t['check']:.4f} / — | — | {t['compile']:.4f} / — | — | not in other |", flush=True)
            continue
        for key in ratios:
            ratios[key].append(t[key] / o[key])
        same &= t["digest"] == o["digest"]
        print(f"| {name} | {' '.join(f'{k}={v}' for k, v in params.items())} | {t['states']:,} "
              f"| {t['check']:.4f} / {o['check']:.4f} | {t['check'] / o['check']:.2f} "
              f"| {t['compile']:.4f} / {o['compile']:.4f} | {t['compile'] / o['compile']:.2f} "
              f"| {'yes' if t['digest'] == o['digest'] else 'NO'} |", flush=True)
    for key, rs in ratios.items():
        rs = sorted(rs)
        print(f"{key}: median ratio this / other {rs[len(rs) // 2]:.3f} (range {rs[0]:.3f} .. {rs[-1]:.3f})")
    print("every example's matrices are the same" if same else "SOME MATRICES DIFFER")


if __name__ == "__main__":
    main()
