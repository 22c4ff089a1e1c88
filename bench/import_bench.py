"""``import mdpdsl`` (not a test): this checkout against a git revision of it, in fresh interpreters.

    python bench/import_bench.py --against HEAD~1 [--repeat 30]

The revision is extracted with ``git archive`` into a temporary directory and
imported from there (``PYTHONPATH``) by the same interpreter, so only the
package's code differs.  Each is imported ``--repeat`` times in turn; the best
wall time of each, their ratio (this / other) and the number of modules the
import loads are printed, and whether it imported Gymnasium (it must not).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import ROOT, load_note  # noqa: E402

CODE = "import sys, mdpdsl; print(len(sys.modules), 'gymnasium' in sys.modules)"


def _run(src: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CODE], check=True, capture_output=True, text=True, cwd=src,
                         env={"PYTHONPATH": str(src), "PATH": ""})
    return time.perf_counter() - t0, out.stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", required=True, help="a git revision of this repository (e.g. HEAD~1)")
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.against, "mdpdsl", "grammars"],
                                 check=True, capture_output=True).stdout
        archive_path = other / "src.tar"
        archive_path.write_bytes(archive)
        with tarfile.open(archive_path) as tar:
            tar.extractall(other, filter="data")
        roots = {"this": ROOT, "other": other}
        print(f"# import mdpdsl ({load_note()}); this = {ROOT}, other = {args.against}; best of {args.repeat}")
        best = {k: float("inf") for k in roots}
        info = {}
        for _ in range(args.repeat):
            for k, root in roots.items():  # in turn, so that a change in machine load hits both
                t, info[k] = _run(root)
                best[k] = min(best[k], t)
        for k in roots:
            modules, gym = info[k].split()
            print(f"{k}: {best[k]:.3f} s, {modules} modules, gymnasium imported: {gym}")
        print(f"ratio this / other: {best['this'] / best['other']:.3f}")


if __name__ == "__main__":
    main()
