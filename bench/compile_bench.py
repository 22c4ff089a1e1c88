"""Compiler throughput (not a test): states/s and transitions/s on the paper-sized rover models.

    python bench/compile_bench.py [--repeat 5]

"cold" is the median over three fresh processes of their first build, "warm"
the median of repeated builds in one process.  Target (issue #2): the 50x50 visit
model (2 M states, 8 M transitions) in under 0.3 s.  It also times the CLI's
start-up: a whole ``mdpdsl check`` process and a bare ``import mdpdsl.cli``
(best of five fresh processes each).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, ROOT, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.lower import compile_ir  # noqa: E402

CASES = [
    ("rover_visit.mdp", {"N": 50, "T": 100}),
    ("rover_measure.mdp", {"N": 30, "T": 60}),
    ("rover_measure.mdp", {"N": 50, "T": 100, "K": 3}),
]


def _best_wall(cmd: list[str], n: int = 5) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"# compile benchmark ({load_note()})")
    rows = []
    for name, params in CASES:
        pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
        colds = [cli_json("compile", EXAMPLES / name, *pargs, "--max-states", "none") for _ in range(3)]
        cold = sorted(colds, key=lambda r: r["build_seconds"])[1]
        mir = mdpdsl.check_file(EXAMPLES / name, params)
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            m = compile_ir(mir, max_states=None)
            times.append(time.perf_counter() - t0)
            del m
        warm = statistics.median(times)
        rows.append({
            "model": name, "params": " ".join(f"{k}={v}" for k, v in params.items()), "states": cold["states"],
            "transitions": cold["transitions"], "cold": cold["build_seconds"], "warm": warm, "best": min(times),
            "states/s": cold["states"] / warm, "transitions/s": cold["transitions"] / warm,
            "peak MiB": cold["peak_memory_mb"],
        })
        print(f"{name} {params}: {cold['states']:,} states, {cold['transitions']:,} transitions; cold {cold['build_seconds']:.3f} s, "
              f"warm median {warm:.3f} s (best {min(times):.3f}); {cold['states'] / warm / 1e6:.1f} M states/s, "
              f"{cold['transitions'] / warm / 1e6:.1f} M transitions/s", flush=True)
    print()
    print(table(rows, [("model", "model"), ("params", "params"), ("states", "states"), ("transitions", "transitions"),
                       ("cold", "cold s"), ("warm", "warm s (median)"), ("best", "best s"), ("states/s", "states/s"),
                       ("transitions/s", "transitions/s"), ("peak MiB", "peak MiB")]))
    visit = rows[0]
    verdict = "meets" if visit["warm"] < 0.3 else "misses"
    check = _best_wall([sys.executable, "-m", "mdpdsl", "check", str(EXAMPLES / "rover_visit.mdp")])
    bare = _best_wall([sys.executable, "-c", "pass"])
    imports = _best_wall([sys.executable, "-c", "import mdpdsl.cli"])
    print(f"\nstart-up: 'mdpdsl check examples/rover_visit.mdp' {check:.3f} s as a whole process; "
          f"'import mdpdsl.cli' {imports - bare:.3f} s above a bare interpreter ({bare:.3f} s)")
    print(f"\n50x50 visit model: warm {visit['warm']:.3f} s, cold {visit['cold']:.3f} s — {verdict} the 0.3 s target (warm)")


if __name__ == "__main__":
    main()
