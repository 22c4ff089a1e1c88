"""Compiler throughput (not a test): states/s and transitions/s on the paper-sized rover models, and the
50x50 rover against a hand-written numpy program for it.

    python bench/compile_bench.py [--repeat 5] [--smoke]

"cold" is the median over three fresh processes of their first build, "warm"
the median of repeated builds in one process, both with the generated kernels
(the default for models this size); the numpy evaluator's warm time is shown
beside them.  Then, in one process and in turn (so that a change in the
machine's load hits every figure alike), the 50x50 visit rover is built and
solved by hand (bench/handwritten_rover.py) and by mdpdsl, the arrays are
checked to be identical, and the ratios are printed — issue 17's targets:
compile <= 0.6x the hand-written builder, compile + exact solve <= 0.6x the
builder + its backward induction.  ``--smoke`` runs everything small.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, __import__("os").path.dirname(__file__))
import handwritten_rover  # noqa: E402
from common import EXAMPLES, cli_json, load_note, table  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.lower import compile_ir  # noqa: E402
from mdpdsl.solvers import solve  # noqa: E402

CASES = [
    ("rover_visit.mdp", {"N": 50, "T": 100}),
    ("rover_measure.mdp", {"N": 30, "T": 60}),
    ("rover_measure.mdp", {"N": 50, "T": 100, "K": 3}),
]
SMOKE_CASES = [("rover_visit.mdp", {"N": 12}), ("rover_measure.mdp", {})]


def _times(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def throughput(cases, repeat: int) -> list[dict]:
    rows = []
    for name, params in cases:
        pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
        colds = [cli_json("compile", EXAMPLES / name, *pargs, "--max-states", "none") for _ in range(3)]
        cold = sorted(colds, key=lambda r: r["build_seconds"])[1]
        mir = mdpdsl.check_file(EXAMPLES / name, params)
        compile_ir(mir, max_states=None)  # load the kernels once
        warm = _times(lambda mir=mir: compile_ir(mir, max_states=None), repeat)
        numpy_warm = _times(lambda mir=mir: compile_ir(mir, max_states=None, kernels="never"), max(1, repeat // 2))
        w = statistics.median(warm)
        rows.append({
            "model": name, "params": " ".join(f"{k}={v}" for k, v in params.items()), "states": cold["states"],
            "transitions": cold["transitions"], "cold": cold["build_seconds"], "warm": w, "best": min(warm),
            "numpy": statistics.median(numpy_warm), "states/s": cold["states"] / w,
            "transitions/s": cold["transitions"] / w, "peak MiB": cold["peak_memory_mb"],
        })
        print(f"{name} {params}: {cold['states']:,} states, {cold['transitions']:,} transitions; cold {cold['build_seconds']:.3f} s, "
              f"warm median {w:.3f} s (best {min(warm):.3f}; numpy evaluator {rows[-1]['numpy']:.3f} s); "
              f"{cold['states'] / w / 1e6:.1f} M states/s", flush=True)
    return rows


def against_hand(N: int, repeat: int) -> None:
    """The N x N visit rover by hand and by mdpdsl, timed in turn in this process."""
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": N})
    hand = handwritten_rover.build(N)
    model = compile_ir(mir)
    for field in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(model.P, field), getattr(hand, field)), field
    assert np.array_equal(model.R, hand.R) and np.array_equal(model.mask, hand.mask)
    V, pol = handwritten_rover.backward(hand)
    ref = solve(model, "backward")
    assert np.array_equal(V, ref.values) and np.array_equal(pol, ref.actions)
    free = solve(mir, "matrixfree")
    assert np.array_equal(free.values, ref.values)
    steps = {
        "hand build": lambda: handwritten_rover.build(N),
        "hand backward": lambda: handwritten_rover.backward(hand),
        "mdpdsl compile": lambda: compile_ir(mir),
        "mdpdsl backward": lambda: solve(model, "backward"),
        "mdpdsl matrixfree": lambda: solve(mir, "matrixfree"),
    }
    got = {k: [] for k in steps}
    for _ in range(repeat):  # in turn: load changes hit all of them
        for k, fn in steps.items():
            got[k] += _times(fn, 1)
    med = {k: statistics.median(v) for k, v in got.items()}
    best = {k: min(v) for k, v in got.items()}
    print(f"\n## {N}x{N} rover: mdpdsl against the hand-written numpy program "
          f"({model.n_states:,} states, {model.n_transitions:,} transitions; identical arrays, values and actions; "
          f"median and best of {repeat}, in turn)\n")
    rows = [{"step": k, "median": med[k], "best": best[k]} for k in steps]
    print(table(rows, [("step", "step"), ("median", "median s"), ("best", "best s")]))
    ratios = [
        ("compile / hand build", med["mdpdsl compile"] / med["hand build"], best["mdpdsl compile"] / best["hand build"], 0.6),
        ("(compile + backward) / (hand build + hand backward)",
         (med["mdpdsl compile"] + med["mdpdsl backward"]) / (med["hand build"] + med["hand backward"]),
         (best["mdpdsl compile"] + best["mdpdsl backward"]) / (best["hand build"] + best["hand backward"]), 0.6),
        ("matrixfree solve from the text / (hand build + hand backward)",
         med["mdpdsl matrixfree"] / (med["hand build"] + med["hand backward"]),
         best["mdpdsl matrixfree"] / (best["hand build"] + best["hand backward"]), 0.6),
    ]
    print()
    print(table([{"ratio": r, "median": m, "best": b, "target": f"<= {t}", "verdict": "meets" if m <= t else "misses"}
                 for r, m, b, t in ratios],
                [("ratio", "ratio"), ("median", "from medians"), ("best", "from bests"), ("target", "target"),
                 ("verdict", "median")]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="small models, few repeats (the CI run)")
    args = ap.parse_args()
    repeat = 2 if args.smoke else args.repeat
    print(f"# compile benchmark ({load_note()})")
    rows = throughput(SMOKE_CASES if args.smoke else CASES, repeat)
    print()
    print(table(rows, [("model", "model"), ("params", "params"), ("states", "states"), ("transitions", "transitions"),
                       ("cold", "cold s"), ("warm", "warm s (median)"), ("best", "best s"),
                       ("numpy", "numpy evaluator s"), ("states/s", "states/s"), ("transitions/s", "transitions/s"),
                       ("peak MiB", "peak MiB")]))
    against_hand(12 if args.smoke else 50, 3 if args.smoke else max(args.repeat, 7))
    print(f"\n(load at the end: {load_note()})")


if __name__ == "__main__":
    main()
