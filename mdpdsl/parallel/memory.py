"""A memory model: estimate a solve's peak memory before allocating anything.

The estimates count the arrays each path allocates (CSR transitions with
``int32``/``int64`` indices, rewards, masks, value and policy vectors, the
per-block build buffers) from the state count, the number of actions and the
outcomes per action — all known from the IR before lowering.  They are upper
bounds for the transition arrays (every action counted as available) and
leave out the Python interpreter and imported libraries (~80 MB), except
the bi-level estimate (:mod:`mdpdsl.bilevel.footprint`), which counts the
process as a whole (numba and its LLVM: ~50-100 MB at a solve's peak, up to
~150 MB while numba is set up).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from ..errors import Diagnostic, MdpdslError
from ..ir import ModelIR, outcome_slots

__all__ = ["Estimate", "estimate", "estimate_built", "physical_memory", "check_memory", "parse_size", "format_bytes"]

_BLOCK_ENTRIES = 1 << 23


@dataclass
class Estimate:
    """Estimated peak bytes of one way of solving, with its parts."""

    backend: str
    bytes: int
    parts: dict = field(default_factory=dict)

    def text(self) -> str:
        return f"{format_bytes(self.bytes)} ({', '.join(f'{k} {format_bytes(v)}' for k, v in self.parts.items() if v)})"


def format_bytes(n: float) -> str:
    """A byte count for people: ``512 B``, ``1.5 GB``."""
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1024 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TB"  # pragma: no cover


def parse_size(text: str) -> int:
    """'8G', '512MB', '2e9' -> bytes."""
    s = str(text).strip().upper().replace("IB", "").rstrip("B")
    mult = 1
    for suffix, m in (("K", 1 << 10), ("M", 1 << 20), ("G", 1 << 30), ("T", 1 << 40)):
        if s.endswith(suffix):
            s, mult = s[:-1], m
            break
    try:
        return int(float(s) * mult)
    except ValueError:
        raise MdpdslError(Diagnostic("E804", f"'{text}' is not a memory size (e.g. 8G, 512M)")) from None


def physical_memory() -> int:
    """Bytes of RAM on this machine (from /proc/meminfo or sysconf)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 8 << 30


def _sizes(m: ModelIR):
    S = 1
    for c in m.components:
        S *= c.size
    A = len(m.actions)
    outs = sum(outcome_slots(a) for a in m.actions)  # an outcome family counts its members
    O = max((outcome_slots(a) for a in m.actions), default=1)
    clock = m.clock
    layers = clock.size if clock is not None else 1
    return S, A, outs, O, layers


def estimate(m: ModelIR, backend: str, reachable: bool = False) -> Estimate:
    """Estimated peak memory of solving ``m`` flat with ``backend`` (``"bilevel"`` for the split)."""
    S, A, outs, O, n_layers = _sizes(m)
    idx = 4 if S * A * O < 2**31 - 1 else 8
    nnz = S * outs
    block = min(S * A * O, _BLOCK_ENTRIES) * (idx + 8 + 1 + 8) + min(S * A, _BLOCK_ENTRIES) * (8 + 1)
    if backend == "bilevel":
        from ..bilevel.footprint import estimate_bilevel
        from ..bilevel.structure import derive_structure

        parts = estimate_bilevel(derive_structure(m), workers=os.cpu_count() or 1)
        return Estimate("bilevel", int(sum(parts.values())), parts)
    if backend == "matrixfree":
        L = max(S // max(n_layers, 1), 1)
        if m.clock is None:
            parts = {"values": 2 * S * 8, "policy": S * 8}
        else:
            # keep_values "auto": every state's value up to 50 M states, else the live layers only.
            parts = {"values": S * 8 if S <= 50_000_000 else 4 * L * 8, "actions": S * 1}
        return Estimate(backend, int(sum(parts.values())), parts)
    if backend == "backward-streamed":
        L = max(S // max(n_layers, 1), 1)
        per_block = L * max(1, _BLOCK_ENTRIES // max(L * A * O, 1))  # block_ranges() joins small layers
        parts = {
            "layer build": min(S, per_block) * (A * O * (idx + 8 + 1) + A * (8 + 1) + (A + 1) * idx) * 2,
            "live values": 3 * L * 8,
            "actions": S * 1,
            "kept values": L * 8,
        }
        return Estimate(backend, int(sum(parts.values())), parts)
    parts = {
        "transitions": (S * A + 1) * idx + nnz * (idx + 8),
        "rewards and mask": S * A * (8 + 1) + S,
        "build buffers": block,
    }
    # While assembling, the per-block pieces and the joined arrays coexist.
    parts["assembly copy"] = nnz * (idx + 8)
    if backend == "vi":
        parts["solver"] = S * A * 8 * 3 + S * 8 * 3
    elif backend in ("gs", "numba", "backward"):
        parts["solver"] = S * 8 * 3
    elif backend == "pi":
        parts["solver"] = S * A * 8 * 2 + nnz * 8 * 10  # the LU factor: a rough allowance
    elif backend in ("qlearning", "sarsa"):
        parts["solver"] = S * A * 8 + S * 8
    else:
        parts["solver"] = S * 8 * 3
    return Estimate(backend, int(sum(parts.values())), parts)


def _solver_bytes(backend: str, S: int, A: int, nnz: int) -> int:
    """What a backend allocates beyond the model's arrays (values, policy, Q tables, factorisations)."""
    if backend == "vi":
        return S * A * 8 * 3 + S * 8 * 3
    if backend == "pi":
        return S * A * 8 * 2 + nnz * 8 * 10  # the LU factor: a rough allowance
    if backend in ("qlearning", "sarsa"):
        return S * A * 8 + S * 8
    return S * 8 * 3


def estimate_built(model, backend: str) -> Estimate:
    """Estimated peak memory of solving an already built model (e.g. a reachable-only build) with ``backend``.

    Counts the model's arrays as they are (its transitions, rewards and
    mask) and what the backend allocates for the states the model really has.
    """
    P = model.P
    parts = {
        "model (built)": int(P.data.nbytes + P.indices.nbytes + P.indptr.nbytes + model.R.nbytes + model.mask.nbytes
                             + model.terminal.nbytes),
        "solver": _solver_bytes(backend, model.n_states, model.n_actions, int(P.nnz)),
    }
    return Estimate(backend, int(sum(parts.values())), parts)


def check_memory(est: Estimate, limit: int, suggestions: str) -> None:
    """Raise ``E601`` when the estimate exceeds the limit."""
    if est.bytes <= limit:
        return
    raise MdpdslError(Diagnostic(
        "E601", f"solving this way needs about {format_bytes(est.bytes)}, more than --max-memory {format_bytes(limit)}",
        notes=(f"estimate for '{est.backend}': {est.text()}",), hint=suggestions))
