"""Compiler throughput (not a test): states/s and transitions/s on the paper-sized rover models.

    python bench/compile_bench.py [--repeat 5] [--against /path/to/other/checkout]

"cold" is the median over three fresh processes of their first build, "warm"
the median of repeated builds in one process.  Target (issue #2): the 50x50 visit
model (2 M states, 8 M transitions) in under 0.3 s.  It also times the CLI's
start-up: a whole ``mdpdsl check`` process and a bare ``import mdpdsl.cli``
(best of five fresh processes each).

``--against OTHER`` also builds every case (and every example of this checkout
that the other one has too) with the other checkout's own ``.venv`` and code,
the two in turn in fresh processes, and prints the ratio this / other of their
best warm build times (1.00 = unchanged).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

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


# Run in a checkout's own interpreter (from its root, so its code is imported): best and median warm build.
_TIMER = """
import json, statistics, sys, time
import mdpdsl
from mdpdsl.lower import compile_ir
path, params, repeat = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
mir = mdpdsl.check_file(path, params)
compile_ir(mir, max_states=None)  # warm up (imports, caches)
times = []
for _ in range(repeat):
    t0 = time.perf_counter()
    compile_ir(mir, max_states=None)
    times.append(time.perf_counter() - t0)
print(json.dumps({"best": min(times), "median": statistics.median(times), "file": mdpdsl.__file__}))
"""


def _warm_in(root: Path, model: Path, params: dict, repeat: int) -> dict:
    out = subprocess.run([str(root / ".venv" / "bin" / "python"), "-c", _TIMER, str(model), json.dumps(params), str(repeat)],
                         check=True, capture_output=True, text=True, cwd=root)
    got = json.loads(out.stdout)
    assert Path(got["file"]).resolve().is_relative_to(root.resolve()), got["file"]  # its own code, not this one's
    return got


def compare(other: Path, repeat: int, rounds: int = 3) -> None:
    """This checkout against ``other``: best warm build of each case and example, in turn, with the ratio."""
    cases = [(EXAMPLES / name, params) for name, params in CASES]
    cases += [(p, {}) for p in sorted(EXAMPLES.glob("*.mdp")) if (other / "examples" / p.name).is_file()
              and p.name != "rover_targets.mdp"]  # its default has 2.6e8 states (streaming only)
    print(f"\n# this ({ROOT}) against {other}: best warm build of {rounds} x {repeat}, in turn")
    rows = []
    for model, params in cases:
        best = {"this": float("inf"), "other": float("inf")}
        for _ in range(rounds):
            for key, root in (("this", ROOT), ("other", other)):
                target = root / "examples" / model.name
                best[key] = min(best[key], _warm_in(root, target, params, repeat)["best"])
        ratio = best["this"] / best["other"]
        rows.append({"model": model.name, "params": " ".join(f"{k}={v}" for k, v in params.items()),
                     "this": best["this"], "other": best["other"], "ratio": ratio})
        print(f"{model.name} {params or ''}: this {best['this']:.4f} s, other {best['other']:.4f} s, ratio {ratio:.3f}",
              flush=True)
    print()
    print(table(rows, [("model", "model"), ("params", "params"), ("this", "this s"), ("other", "other s"),
                       ("ratio", "this / other")]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--against", type=Path, help="another checkout with its own .venv, to compare build times with")
    ap.add_argument("--only-compare", action="store_true", help="with --against: skip the throughput table")
    ap.add_argument("--rounds", type=int, default=3, help="with --against: rounds of the two checkouts in turn")
    args = ap.parse_args()
    if args.against is not None and args.only_compare:
        compare(args.against.resolve(), args.repeat, args.rounds)
        return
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
    if args.against is not None:
        compare(args.against.resolve(), args.repeat, args.rounds)


if __name__ == "__main__":
    main()
