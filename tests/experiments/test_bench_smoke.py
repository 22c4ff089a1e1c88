"""Smoke runs of the benchmark scripts (``--smoke``: small models, few repeats): they run and print
their tables.  Nothing here looks at a time; the full runs are in docs/performance.md."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from support.paths import ROOT


def run_bench(script: str, *args: str) -> str:
    env = dict(os.environ)
    env.pop("MDPDSL_DEBUG", None)
    out = subprocess.run([sys.executable, str(ROOT / "bench" / script), *args], capture_output=True, text=True,
                         cwd=ROOT, timeout=900, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_compile_bench_smoke():
    out = run_bench("compile_bench.py", "--smoke")
    assert "against the hand-written numpy program" in out and "identical arrays" in out
    assert "| compile / hand build |" in out


def test_solve_bench_smoke():
    out = run_bench("solve_bench.py", "--smoke", "--skip-storm")
    assert "| backward |" in out and "| matrixfree (from the text, no P) |" in out


def test_scale_bench_smoke():
    out = run_bench("scale_bench.py", "--smoke")
    assert "same value: True" in out and "| 3 | 28,800 |" in out


@pytest.mark.skipif(not (ROOT / ".venv" / "bin" / "mdpdsl").is_file(), reason="needs the checkout's .venv")
def test_startup_bench_smoke():
    out = run_bench("startup_bench.py", "--smoke")
    assert "mdpdsl solve examples/rover_visit.mdp: this median" in out
    assert "heavy modules after 'mdpdsl solve examples/rover_visit.mdp' (this): none" in out


def test_engine_bench_smoke():
    out = run_bench("engine_bench.py", "--smoke")
    assert "numpy / numba wall" in out and "| rover_visit.mdp N=10 | numpy |" in out
