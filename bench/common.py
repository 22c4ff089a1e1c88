"""Shared helpers for the bench scripts (not tests): run the CLI, read load and memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def cli_json(*args, timeout=3600, cwd=None) -> dict:
    """Run ``mdpdsl ARGS --json`` in a fresh process (in ``cwd``, default the repository: ``python -m`` imports
    the mdpdsl found there); return its JSON plus ``wall_seconds``."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "mdpdsl", *map(str, args), "--json"], capture_output=True, text=True,
                         timeout=timeout, cwd=cwd or ROOT)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 3):
        raise RuntimeError(f"mdpdsl {' '.join(map(str, args))} failed:\n{out.stderr}")
    data = json.loads(out.stdout)
    data["wall_seconds"] = wall
    return data


def load_note() -> str:
    try:
        one, five, _ = os.getloadavg()
        return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"
    except OSError:  # pragma: no cover
        return "load average unknown"


def table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A markdown table from rows (dicts) and (key, header) columns."""
    head = "| " + " | ".join(h for _k, h in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    lines = [head, sep]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(k)) for k, _h in columns) + " |")
    return "\n".join(lines)


def _cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 1:
            return f"{v:.3f}"
        return f"{v:.4g}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def warm_kernels(model, params: dict, modes=("backup",)) -> float:
    """Compile (or load) a model's generated kernels in a fresh process, so that timed runs find them in the
    disk cache; returns the seconds it took (the one-time cost of a new model on a machine)."""
    code = (
        "import sys, json, numpy as np, mdpdsl\n"
        "from mdpdsl.lower import Lowering, jit\n"
        "mir = mdpdsl.check_file(sys.argv[1], json.loads(sys.argv[2]))\n"
        "low = Lowering(mir); k = jit.load(low); bad = jit.new_bad(1)[0]\n"
        "pol = np.empty(0, dtype=np.int8 if low.n_actions < 127 else np.int16)\n"
        "for mode in sys.argv[3].split(','):\n"
        "    if mode == 'backup': k.backup(0, 0, mir.discount, np.zeros(1), np.zeros(low.shape[0], np.int64), np.zeros(0), pol, bad)\n"
        "    if mode == 'sweep': k.sweep(0, 0, mir.discount, np.zeros(1), np.zeros(0), np.zeros(0, np.int64), bad)\n"
    )
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(model), json.dumps(params), ",".join(modes)], check=True,
                   capture_output=True, cwd=ROOT)
    return time.perf_counter() - t0
