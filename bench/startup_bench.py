"""CLI start-up (not a test): whole-process wall time of ``mdpdsl`` commands, this checkout against another.

    python bench/startup_bench.py --against /work/wt/baseline [--repeat 10]

Each checkout runs its own ``.venv/bin/mdpdsl`` console script (so the entry
point and every import are counted) from its own root.  The two are run in
turn, ``--repeat`` times each, and the best time of each is reported with their
ratio (this / other).  Also lists the heavy libraries that importing the CLI
and building its parser loads (none is the goal).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import ROOT, load_note  # noqa: E402

COMMANDS = (["check", "examples/rover_visit.mdp"], ["--help"])
HEAVY = ("numba", "scipy", "matplotlib", "networkx", "gymnasium", "pygls", "distributed", "mpi4py")


def _wall(root: Path, args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([str(root / ".venv" / "bin" / "mdpdsl"), *args], check=True, capture_output=True, cwd=root)
    return time.perf_counter() - t0


def _heavy_imports(root: Path) -> list[str]:
    code = ("import sys, mdpdsl.cli; mdpdsl.cli.build_parser(); "
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([str(root / ".venv" / "bin" / "python"), "-c", code], check=True, capture_output=True,
                         text=True, cwd=root)
    return out.stdout.split()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", type=Path, required=True, help="the other checkout (with its own .venv)")
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args()
    roots = {"this": ROOT, "other": args.against.resolve()}
    print(f"# start-up benchmark ({load_note()}); this = {roots['this']}, other = {roots['other']}; "
          f"best of {args.repeat}")
    for cmd in COMMANDS:
        best = {k: float("inf") for k in roots}
        for _ in range(args.repeat):
            for k, root in roots.items():  # in turn, so that a change in machine load hits both
                best[k] = min(best[k], _wall(root, cmd))
        print(f"mdpdsl {' '.join(cmd)}: this {best['this']:.3f} s, other {best['other']:.3f} s, "
              f"ratio {best['this'] / best['other']:.3f}")
    for k, root in roots.items():
        heavy = _heavy_imports(root)
        print(f"heavy modules after 'import mdpdsl.cli' + build_parser() ({k}): {', '.join(heavy) or 'none'}")


if __name__ == "__main__":
    main()
