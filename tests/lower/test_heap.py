"""mdpdsl.lower.heap: the heap settings change how a solve's memory is served, never what it computes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc settings")

# A fresh process each: the settings are process-wide and the faults counted are the solve's first touches.
CHILD = r"""
import json, resource, sys
import numpy as np
import mdpdsl
from mdpdsl.bilevel import derive, exact
if sys.argv[1] == "default":
    exact.KEEP_FREED_MAX_ENTRIES = -1  # glibc's own thresholds for this split
bl = derive(mdpdsl.check_file(sys.argv[2], {}))
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
bl.solve()
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
from mdpdsl.lower import heap
codes = np.random.default_rng(3).integers(0, bl.codec.n_codes, 200)
print(json.dumps({"init": repr(bl.value_at_init()), "mode": heap._MODE, "faults": faults,
                  "values": bl.values(codes).tobytes().hex(), "high": bl.high_level_values(codes).tobytes().hex()}))
"""


def _solve(mode: str, model: str) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, mode, str(ROOT / "examples" / model)], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_a_small_split_on_a_kept_heap_solves_to_the_same_bits_with_fewer_page_faults():
    kept, default = _solve("kept", "helicopter.mdp"), _solve("default", "helicopter.mdp")
    assert kept["mode"] == "kept" and default["mode"] is None
    assert kept["init"] == default["init"] and kept["values"] == default["values"]
    assert kept["high"] == default["high"]
    assert kept["faults"] < default["faults"], (kept["faults"], default["faults"])


def test_the_modes_switch_both_ways_in_one_process():
    code = ("from mdpdsl.lower import heap\n"
            "out = [heap.keep_freed_blocks(), heap._MODE, heap.map_large_blocks(), heap._MODE,"
            " heap.keep_freed_blocks(), heap._MODE, heap.keep_freed_blocks(), heap.trim_heap() in (True, False)]\n"
            "print(out)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[True, 'kept', True, 'mapped', True, 'kept', True, True]"
