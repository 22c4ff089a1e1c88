"""CLI start-up (not a test): whole-process wall time of ``mdpdsl`` commands, optionally against another checkout.

    python bench/startup_bench.py [--repeat 15] [--against /path/to/other/checkout] [--smoke]

Each checkout runs its own ``.venv/bin/mdpdsl`` console script (so the entry
point and every import are counted) from its own root, after one warm-up run
(Python's bytecode cache, mdpdsl's parse cache).  ``PYTHONDONTWRITEBYTECODE``
is unset for the runs — with it every process recompiles every module, which
no installed copy does.  The commands, a bare interpreter and ``import numpy``
(the floor of any process that uses numpy) are run in turn, ``--repeat``
times each, and the median and best of each are reported; with ``--against``
also the other checkout's, with the ratio of the medians (this / other).
Issue 17's targets: ``mdpdsl solve examples/rover_visit.mdp`` <= 0.4 s median,
``mdpdsl check`` <= 0.25 s.  Also printed: the heavy libraries each command
loads (none is the goal for these small runs) and where ``check`` spends its
imports (``python -X importtime``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import ROOT, load_note  # noqa: E402

COMMANDS = (("solve", ["solve", "examples/rover_visit.mdp"], 0.4), ("check", ["check", "examples/rover_visit.mdp"], 0.25),
            ("--help", ["--help"], None))
HEAVY = ("numba", "scipy", "lark", "matplotlib", "networkx", "gymnasium", "pygls", "distributed", "mpi4py")


def _env() -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.pop("MDPDSL_DEBUG", None)
    return env


def _wall(argv: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True, cwd=cwd, env=_env())
    return time.perf_counter() - t0


def _heavy(root: Path, args: list[str]) -> list[str]:
    code = ("import sys; from mdpdsl.cli import main; main(sys.argv[1:]); "
            f"sys.stderr.write(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([str(root / ".venv" / "bin" / "python"), "-c", code, *args], capture_output=True, text=True,
                         cwd=root, env=_env())
    return out.stderr.split()


def _importtime(root: Path, args: list[str], top: int = 8) -> list[tuple[int, str]]:
    """The largest top-level imports of a command (cumulative microseconds)."""
    out = subprocess.run([str(root / ".venv" / "bin" / "python"), "-X", "importtime", "-m", "mdpdsl", *args],
                         capture_output=True, text=True, cwd=root, env=_env())
    rows = []
    for line in out.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[2].startswith(" ") and not parts[2].startswith("  "):
            try:
                rows.append((int(parts[1]), parts[2].strip()))
            except ValueError:
                pass
    return sorted(rows, reverse=True)[:top]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", type=Path, default=None, help="another checkout (with its own .venv)")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--smoke", action="store_true", help="three runs each (the CI run)")
    args = ap.parse_args()
    repeat = 3 if args.smoke else args.repeat
    roots = {"this": ROOT} | ({"other": args.against.resolve()} if args.against else {})
    python = str(ROOT / ".venv" / "bin" / "python")
    runs = {("python", "bare"): [python, "-c", "pass"], ("python", "import numpy"): [python, "-c", "import numpy"]}
    for k, root in roots.items():
        for name, cmd, _target in COMMANDS:
            runs[(k, name)] = [str(root / ".venv" / "bin" / "mdpdsl"), *cmd]
    was = "set" if os.environ.get("PYTHONDONTWRITEBYTECODE") else "not set"
    print(f"# start-up benchmark ({load_note()}); {', '.join(f'{k} = {r}' for k, r in roots.items())}; "
          f"{repeat} runs each, in turn, after a warm-up (PYTHONDONTWRITEBYTECODE {was} here, unset for the runs)")
    times: dict = {key: [] for key in runs}
    for key, argv in runs.items():  # warm-up
        _wall(argv, roots.get(key[0], ROOT))
    for _ in range(repeat):
        for key, argv in runs.items():  # in turn, so that a change in machine load hits all of them
            times[key].append(_wall(argv, roots.get(key[0], ROOT)))
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}
    print(f"python -c pass: median {med[('python', 'bare')]:.3f} s (best {best[('python', 'bare')]:.3f}); "
          f"python -c 'import numpy': median {med[('python', 'import numpy')]:.3f} s "
          f"(best {best[('python', 'import numpy')]:.3f})")
    for name, cmd, target in COMMANDS:
        line = f"mdpdsl {' '.join(cmd)}: this median {med[('this', name)]:.3f} s (best {best[('this', name)]:.3f})"
        if target is not None:
            line += f" — {'meets' if med[('this', name)] <= target else 'misses'} the {target} s target"
        if "other" in roots:
            line += (f"; other median {med[('other', name)]:.3f} s (best {best[('other', name)]:.3f}), "
                     f"ratio {med[('this', name)] / med[('other', name)]:.3f}")
        print(line)
    for k, root in roots.items():
        for _name, cmd, _target in COMMANDS[:2]:
            print(f"heavy modules after 'mdpdsl {' '.join(cmd)}' ({k}): {', '.join(_heavy(root, cmd)) or 'none'}")
    print("largest imports of 'mdpdsl check' (this, cumulative): "
          + ", ".join(f"{name} {us / 1000:.0f} ms" for us, name in _importtime(ROOT, list(COMMANDS[1][1]))))
    print(f"(load at the end: {load_note()})")


if __name__ == "__main__":
    main()
