"""The exact bi-level split's two engines in fresh processes (not a test): numba against numpy.

    python bench/engine_bench.py [--repeat 3] [--smoke]

For each model, ``mdpdsl solve --bilevel`` with ``MDPDSL_BILEVEL_ENGINE=numba`` and ``=numpy`` (and flat
``--backend backward`` for reference), ``--repeat`` fresh processes each: the medians of the solve, the
controller's evaluation (``value_at_init``), the whole process's wall time and its peak memory, and the
value at the initial distribution (the same to the last digit from both engines, or the script fails).
``engine="auto"`` takes numpy up to 2^20 keys (mdpdsl/bilevel/engines.py): the models here are all below it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(__file__))
from common import EXAMPLES, cli_json, load_note, table  # noqa: E402

MODELS = [("helicopter.mdp", []), ("rover_visit.mdp", ["-p", "N=20"]), ("rover_visit.mdp", ["-p", "N=30"]),
          ("rover_measure.mdp", ["-p", "N=30", "-p", "T=60"]), ("rover_visit.mdp", ["-p", "N=40"]),
          ("rover_measure_drill.mdp", [])]
SMOKE = [("rover_visit.mdp", ["-p", "N=10"])]
RUNS = [("flat", ["--backend", "backward"], None), ("numba", ["--bilevel"], "numba"), ("numpy", ["--bilevel"], "numpy")]
COLUMNS = [("model", "model"), ("run", "run"), ("solve s", "solve s"), ("eval s", "controller evaluation s"),
           ("wall s", "process wall s"), ("peak MB", "peak MB"), ("value", "value at init")]


def measure(name: str, params: list, extra: list, engine, repeat: int) -> dict:
    old = os.environ.get("MDPDSL_BILEVEL_ENGINE")
    try:
        if engine:
            os.environ["MDPDSL_BILEVEL_ENGINE"] = engine
        runs = [cli_json("solve", EXAMPLES / name, *params, *extra) for _ in range(repeat)]
    finally:
        if old is None:
            os.environ.pop("MDPDSL_BILEVEL_ENGINE", None)
        else:
            os.environ["MDPDSL_BILEVEL_ENGINE"] = old
    if engine and any(r.get("engine") != engine for r in runs):
        raise SystemExit(f"{name}: asked for the {engine} engine, got {runs[0].get('engine')}")
    med = lambda k: statistics.median(float(r.get(k) or 0.0) for r in runs)  # noqa: E731
    return {"solve s": med("solve_seconds"), "eval s": med("evaluation_seconds"), "wall s": med("wall_seconds"),
            "peak MB": med("peak_memory_mb"), "value": runs[0]["value_at_init"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--smoke", action="store_true", help="one small model, one process each")
    args = ap.parse_args()
    repeat = 1 if args.smoke else args.repeat
    print(f"# bi-level engines ({load_note()}; medians of {repeat} fresh processes)")
    rows = []
    for name, params in SMOKE if args.smoke else MODELS:
        got = {run: measure(name, params, extra, engine, repeat) for run, extra, engine in RUNS}
        if got["numba"]["value"] != got["numpy"]["value"]:
            raise SystemExit(f"{name} {params}: the engines disagree: {got['numba']['value']!r} != {got['numpy']['value']!r}")
        for run, r in got.items():
            rows.append({"model": f"{name} {' '.join(params[1::2]) or 'defaults'}", "run": run, **r})
        a, b = got["numba"], got["numpy"]
        print(f"{name} {' '.join(params[1::2]) or 'defaults'}: numpy / numba wall {b['wall s'] / a['wall s']:.2f}x, "
              f"peak {b['peak MB'] / a['peak MB']:.2f}x; numpy / flat solve {b['solve s'] / max(got['flat']['solve s'], 1e-9):.2f}x, "
              f"peak {b['peak MB'] / got['flat']['peak MB']:.2f}x", flush=True)
    print()
    print(table(rows, COLUMNS))


if __name__ == "__main__":
    main()
