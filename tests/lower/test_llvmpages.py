"""llvmpages.release_llvm_pages: llvmlite's clean library pages leave the resident set, and numba still works.

Each case runs in a fresh interpreter, so what is resident does not depend on
what the test session ran before.  The resident size is read from
``/proc/self/smaps`` independently of the module under test: the ``Rss`` of
every mapping of ``libllvmlite``, the written (relocated) ones included.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
from support.paths import ROOT

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/smaps")

PROBE = textwrap.dedent("""
    import json, os, sys
    import numpy as np

    def library_kb(field):
        total, inside = 0, False
        with open("/proc/self/smaps") as f:
            for line in f:
                head = line.split(" ", 1)[0]
                if "-" in head and not head.endswith(":"):
                    parts = line.split(maxsplit=5)
                    inside = len(parts) > 5 and os.path.basename(parts[5].strip()).startswith("libllvmlite")
                elif inside and line.startswith(field + ":"):
                    total += int(line.split()[1])
        return total

    from numba import njit

    from mdpdsl.lower import llvmpages

    @njit
    def weighted(x, w):
        out = 0.0
        for i in range(x.size):
            out += x[i] * w[i]
        return out

    x, w = np.arange(1000.0), np.linspace(0.0, 1.0, 1000)
    before_call = weighted(x, w)
    resident_before = library_kb("Rss")
    released = llvmpages.release_llvm_pages()
    resident_after = library_kb("Rss")
    after_call = weighted(x, w)  # the same machine code, run again

    @njit
    def cumulative(x):  # compiled after the release: LLVM's code is mapped back as it runs
        out = np.empty_like(x)
        acc = 0.0
        for i in range(x.size):
            acc += x[i]
            out[i] = acc
        return out

    print(json.dumps({"size_kb": library_kb("Size"), "before": resident_before, "after": resident_after,
                      "released": released, "before_call": before_call, "after_call": after_call,
                      "cumulative": cumulative(x).tolist(),
                      "ranges": [[s, n] for s, n in llvmpages.library_mappings()],
                      "smaps": open("/proc/self/smaps").read()}))
""")


def _probe(script: str) -> dict:
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def probed() -> dict:
    got = _probe(PROBE)
    if got["size_kb"] == 0:
        pytest.skip("libllvmlite's mappings were not found in /proc/self/smaps")
    return got


def _writable_or_written(smaps: str) -> set[int]:
    """Start addresses of libllvmlite's mappings that are writable or hold anonymous pages."""
    out, start, inside = set(), None, False
    for line in smaps.splitlines():
        head = line.split(" ", 1)[0]
        if "-" in head and not head.endswith(":"):
            parts = line.split(maxsplit=5)
            inside = len(parts) > 5 and parts[5].strip().rsplit("/", 1)[-1].startswith("libllvmlite")
            start = int(head.split("-")[0], 16)
            if inside and "w" in parts[1]:
                out.add(start)
        elif inside and line.startswith("Anonymous:") and int(line.split()[1]) != 0:
            out.add(start)
    return out


def test_release_lowers_the_resident_size_of_llvmlite_and_numba_still_runs(probed):
    got = probed
    assert got["released"] > 0
    assert got["after"] < got["before"] / 2, got["before"]  # most of what LLVM's set-up made resident
    assert got["after_call"] == got["before_call"]
    expected = 0.0
    for i in range(1000):
        expected += float(i) * (i / 999.0)
    assert got["before_call"] == pytest.approx(expected, rel=1e-12)
    cumulative = got["cumulative"]
    assert cumulative[:4] == [0.0, 1.0, 3.0, 6.0] and cumulative[-1] == sum(range(1000))


def test_only_read_only_mappings_without_written_pages_are_released(probed):
    got = probed
    starts = {s for s, _n in got["ranges"]}
    assert starts  # the library's code and read-only data
    assert not starts & _writable_or_written(got["smaps"])  # relocated data keeps its pages
    assert _writable_or_written(got["smaps"])  # (which the library has: its data and relocated tables)


def test_a_no_op_without_numba():
    got = _probe("import json, sys\nfrom mdpdsl.lower import llvmpages\n"
                 "print(json.dumps({'released': llvmpages.release_llvm_pages(), 'llvmlite': 'llvmlite' in sys.modules}))")
    assert got == {"released": 0, "llvmlite": False}
