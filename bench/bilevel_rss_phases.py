"""Where the resident memory of an exact bi-level solve peaks, phase by phase (not a test).

    python bench/bilevel_rss_phases.py examples/rover_targets.mdp TARGETS=5

Runs ``mdpdsl solve --bilevel --json`` in this process, with a thread sampling the resident set every
millisecond.  Prints, per phase (the exact fidelity's functions and the kernels' first loads, where they are
called), the resident set when it starts and the highest one sampled while it ran, and the process's peak
(``VmHWM``) at the end, which is what the command reports as ``peak_memory_mb``.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import sys
import threading
import time

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import load_note  # noqa: E402

import mdpdsl.bilevel.core as core  # noqa: E402
import mdpdsl.bilevel.exact as exact  # noqa: E402
from mdpdsl.cli import main as main_cli  # noqa: E402

PAGE = 4096
_phase = ["start"]
_high: dict = {}
_first: dict = {}
_order: list = []


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def _hwm() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _enter(name: str) -> str:
    """Start a new phase ``name`` (numbered: a function called twice is two phases); returns its label."""
    label = f"{len(_order):2d} {name}"
    _first[label] = _rss()
    _order.append(label)
    _phase[0] = label
    return label


def _sampler(stop: threading.Event) -> None:
    while not stop.is_set():
        r = _rss()
        p = _phase[0]
        if r > _high.get(p, 0):
            _high[p] = r
        time.sleep(0.001)


def _wrap(mod, name: str, label: str) -> None:
    f = getattr(mod, name)

    def g(*a, **k):
        before = _phase[0].split(" ", 1)[1].split(" (after")[0].lstrip("0123456789 ")
        _enter(label)
        try:
            return f(*a, **k)
        finally:
            _enter(f"{before} (after {label})")

    setattr(mod, name, staticmethod(g) if isinstance(inspect.getattr_static(mod, name), staticmethod) else g)


def main() -> None:
    path = sys.argv[1]
    pargs = [x for a in sys.argv[2:] for x in ("-p", a)]
    print(f"# resident memory by phase of the exact bi-level solve ({load_note()})")
    stop = threading.Event()
    th = threading.Thread(target=_sampler, args=(stop,), daemon=True)
    th.start()
    _enter("start")
    for name in ("flat_step", "solve_variants", "build_options"):
        _wrap(exact, name, name)
    _wrap(exact.ExactHighLevel, "_concatenate", "_concatenate")
    _wrap(exact.ExactHighLevel, "_load", "kernel load")
    _wrap(exact.ExactHighLevel, "ensure", "high level ensure")
    _wrap(core.BiLevel, "value_at_init", "value_at_init")
    _wrap(core.BiLevel, "hl_value_at_init", "hl_value_at_init")
    _wrap(core, "release_llvm_pages", "release")
    with contextlib.redirect_stdout(io.StringIO()):
        main_cli(["solve", path, *pargs, "--bilevel", "--json"])
    _enter("end")
    time.sleep(0.01)
    stop.set()
    th.join()
    for name in _order:
        print(f"{name:44s} at start {_first[name] / 2**20:7.1f} MB, highest {_high.get(name, 0) / 2**20:7.1f} MB")
    print(f"peak (VmHWM) {_hwm():.1f} MB")


if __name__ == "__main__":
    main()
