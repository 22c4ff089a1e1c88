"""Where llvmlite's library pages go during a numba-engine ``solve --bilevel`` (not a test).

    python bench/llvm_pages_bench.py [--only helicopter]

For each case, a fresh process runs ``mdpdsl solve --bilevel`` and records,
at every call of :func:`mdpdsl.lower.llvmpages.release_llvm_pages` (after
numba's set-up and after each phase that loads cached kernels), the process's
resident set before and after it.  It prints the resident set numba's set-up
left (after the first release) and its peak so far, the most any phase's
cached loads mapped back in (the largest drop at a later release), and the
solve's peak.  These are the figures :data:`mdpdsl.bilevel.footprint.PROCESS_BASE_BYTES`
(set-up left + mapped back) and ``NUMBA_SETUP_PEAK_BYTES`` are set from.  They
depend on the page cache (how much of the library the kernel maps per fault);
run each case once beforehand for a warm numba cache.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import EXAMPLES, ROOT, load_note, table  # noqa: E402

CASES = [
    ("helicopter.mdp", {"TARGETS": 8, "T": 60, "B": 20}),
    ("rover_targets.mdp", {"TARGETS": 10, "T": 20}),
    ("rover_targets.mdp", {"TARGETS": 5}),
    ("rover_visit.mdp", {"N": 50}),
]
COLUMNS = [("model", "model"), ("params", "params"), ("setup peak", "numba set-up peak MB"),
           ("setup left", "after set-up and release MB"), ("mapped back", "most mapped back by a phase MB"),
           ("releases", "releases"), ("peak", "solve peak MB")]

PROBE = """
import json, resource, sys
import mdpdsl.bilevel.core as core
import mdpdsl.lower.jit as jit
from mdpdsl.lower import llvmpages

def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024

calls = []
release = llvmpages.release_llvm_pages

def recorded():
    before = rss_mb()
    n = release()
    calls.append([before, rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024])
    return n

jit.release_llvm_pages = core.release_llvm_pages = recorded
from mdpdsl.cli import main
import contextlib, io
out = io.StringIO()
with contextlib.redirect_stdout(out):
    main(sys.argv[1:])
print(json.dumps({"calls": calls, "peak": json.loads(out.getvalue())["peak_memory_mb"]}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", default=None, help="only the cases whose model name contains this")
    args = ap.parse_args()
    print(f"# llvmlite's pages in a numba-engine solve --bilevel ({load_note()})")
    rows = []
    for name, params in CASES:
        if args.only and args.only not in name:
            continue
        pargs = [x for k, v in params.items() for x in ("-p", f"{k}={v}")]
        command = [sys.executable, "-c", PROBE, "solve", str(EXAMPLES / name), *pargs, "--bilevel", "--json"]
        r = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=3600)
        if r.returncode != 0:
            raise RuntimeError(f"{name} failed:\n{r.stderr}")
        got = json.loads(r.stdout.strip().splitlines()[-1])
        calls = got["calls"]
        if not calls:
            print(f"{name}: numba was not used (or llvmlite not found)")
            continue
        row = {"model": name, "params": " ".join(f"{k}={v}" for k, v in params.items()),
               "setup peak": calls[0][2], "setup left": calls[0][1],
               "mapped back": max((b - a for b, a, _m in calls[1:]), default=0.0),
               "releases": len(calls), "peak": got["peak"]}
        rows.append(row)
        print(f"{name} {row['params']}: set-up peak {row['setup peak']:.0f} MB, {row['setup left']:.0f} MB after "
              f"its release, at most {row['mapped back']:.0f} MB mapped back by a phase, solve peak {row['peak']:.0f} MB",
              flush=True)
    print()
    print(table(rows, COLUMNS))


if __name__ == "__main__":
    main()
