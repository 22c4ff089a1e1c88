"""Outcome families in the generated kernels (not a test): tests/missions/dust_rover.mdp solved three ways.

    python bench/family_kernel_bench.py [--repeat 3] [--against DIR]

Fresh processes (``mdpdsl solve ... --json``): the flat model with the default backend (matrix-free, on the
generated kernels where the generator translates the model), with ``--backend backward`` (backward
induction streamed over clock layers, each evaluated by the numpy evaluator), and the bi-level split on the
numba engine (``MDPDSL_BILEVEL_ENGINE=numba solve --bilevel``, whose flat step is the generated step kernel).
Prints the median ``solve_seconds`` and whole process ``wall_seconds`` of ``--repeat`` runs and the value at
the initial distribution; then the bi-level flat step alone (``flat_step``, warm, the median of five calls in
one fresh process per run).

``--against DIR``: a checkout of another commit (``git archive <commit> | tar -x -C DIR``), run with the same
interpreter from that directory, alternately with this tree's runs (the same minutes, the same load), and the
ratios this tree / that one.  One untimed run of each command first fills the kernel cache
(``$MDPDSL_CACHE_DIR``), so compiling is not timed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
from common import ROOT, load_note  # noqa: E402

MODEL = ROOT / "tests" / "missions" / "dust_rover.mdp"
COMMANDS = {
    "flat default": ((), {}),
    "flat backward": (("--backend", "backward"), {}),
    "bi-level numba": (("--bilevel",), {"MDPDSL_BILEVEL_ENGINE": "numba"}),
}


def run(tree: Path, args, env_extra) -> dict:
    """``mdpdsl solve MODEL ARGS --json`` in a fresh process of the package in ``tree``."""
    env = {**os.environ, **env_extra}
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "mdpdsl", "solve", str(MODEL), *args, "--json"], capture_output=True,
                         text=True, cwd=tree, env=env, timeout=3600)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"mdpdsl solve {' '.join(args)} failed in {tree}:\n{out.stderr}")
    data = json.loads(out.stdout)
    data["wall_seconds"] = wall
    return data


#: The bi-level flat step alone (the generated step kernel on the numba engine), warm, in one process.
FLAT_STEP = """
import statistics, sys, time
import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.bilevel.exact import flat_step
ir = mdpdsl.check_file(sys.argv[1])
flat_step(derive(ir, engine="numba"))  # loads (or compiles) the kernels
times = []
for _ in range(5):
    bl = derive(ir, engine="numba")
    t0 = time.perf_counter()
    flat_step(bl)
    times.append(time.perf_counter() - t0)
print(statistics.median(times))
"""


def flat_step_seconds(tree: Path) -> float:
    """The median of five warm :func:`~mdpdsl.bilevel.exact.flat_step` calls in a fresh process of ``tree``."""
    out = subprocess.run([sys.executable, "-c", FLAT_STEP, str(MODEL)], capture_output=True, text=True, cwd=tree,
                         timeout=3600, check=True)
    return float(out.stdout.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--against", type=Path, help="a checkout of another commit to compare with")
    args = ap.parse_args()
    trees = {"this": ROOT} | ({"against": args.against.resolve()} if args.against else {})
    print(f"# outcome families in the kernels: {MODEL.name} ({load_note()})")
    for name, (cargs, env) in COMMANDS.items():
        for tree in trees.values():
            run(tree, cargs, env)  # fills the kernel cache
        got = {label: [] for label in trees}
        for _ in range(args.repeat):
            for label, tree in trees.items():
                got[label].append(run(tree, cargs, env))
        line = [name + ":"]
        med = {}
        for label, runs in got.items():
            solve = statistics.median(r["solve_seconds"] for r in runs)
            wall = statistics.median(r["wall_seconds"] for r in runs)
            values = {r["value_at_init"] for r in runs}
            med[label] = (solve, wall)
            line.append(f"{label} solve {solve:.3f} s, wall {wall:.3f} s, value {', '.join(map(repr, sorted(values)))};")
        if "against" in med:
            (s1, w1), (s0, w0) = med["this"], med["against"]
            line.append(f"this / against: solve {s1 / s0:.3f}x, wall {w1 / w0:.3f}x")
        print(" ".join(line))
    got = {label: [] for label in trees}
    for _ in range(args.repeat):
        for label, tree in trees.items():
            got[label].append(flat_step_seconds(tree))
    med = {label: statistics.median(v) for label, v in got.items()}
    line = "bi-level flat step (warm, in one process, median of 5): " + "; ".join(
        f"{label} {m:.4f} s" for label, m in med.items())
    if "against" in med:
        line += f"; this / against {med['this'] / med['against']:.3f}x"
    print(line)
    print(f"# done ({load_note()})")


if __name__ == "__main__":
    main()
