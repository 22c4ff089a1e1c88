"""How good the bi-level controller is: its exact value against the flat optimum from random states.

The value at the initial distribution alone hides what the split loses: a
mission planned from its nominal start can be optimal there and still lose
much of the optimum from the states a contingency leads to.  The audit
therefore

1. solves the flat model exactly (streamed backward induction over the clock
   layers — it must fit in memory, else ``E601``), giving ``V*`` everywhere;
2. draws ``n`` states uniformly, without replacement, from the *audited
   set*: the non-terminal states of the full state product (every component
   over its whole domain, so off-nominal combinations are included) with
   ``V*(s) > min_value`` — states worth next to nothing make ratios
   meaningless (default ``min_value``: 1, the issue's "V* > 1", or 1 % of the
   largest ``V*`` when that is smaller — a mission worth little in all is
   audited on its states worth more than next to nothing);
3. computes the controller's exact expected return from each
   (:meth:`BiLevel.values`, not a simulation) and reports the ratios to
   ``V*``: mean, worst (with its state), the share within 1 %, and the ratio
   at the initial distribution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError

__all__ = ["AuditResult", "audit", "flat_optimum"]


@dataclass
class AuditResult:
    """The controller's exact value against the flat optimum at random states (see the module docstring)."""

    n: int
    seed: int
    min_value: float
    candidates: int  # states in the audited set
    codes: np.ndarray = field(repr=False)
    optimum: np.ndarray = field(repr=False)
    controller: np.ndarray = field(repr=False)
    high_level: np.ndarray = field(repr=False)  # the non-interrupting controller (the high level's value)
    init_optimum: float = 0.0
    init_controller: float = 0.0
    flat_seconds: float = 0.0
    audit_seconds: float = 0.0
    worst_state: dict = field(default_factory=dict)

    @property
    def ratios(self) -> np.ndarray:
        return self.controller / self.optimum

    @property
    def mean_ratio(self) -> float:
        return float(np.mean(self.ratios)) if self.n else float("nan")

    @property
    def worst_ratio(self) -> float:
        return float(np.min(self.ratios)) if self.n else float("nan")

    @property
    def within_1pct(self) -> float:
        """Share of audited states whose controller value is at least 99 % of the optimum."""
        return float(np.mean(self.ratios >= 0.99)) if self.n else float("nan")

    @property
    def init_ratio(self) -> float:
        return self.init_controller / self.init_optimum if self.init_optimum else float("nan")

    @property
    def high_level_mean_ratio(self) -> float:
        return float(np.mean(self.high_level / self.optimum)) if self.n else float("nan")

    def to_json(self) -> dict:
        i = int(np.argmin(self.ratios)) if self.n else None
        return {
            "n": self.n, "seed": self.seed, "min_value": self.min_value, "candidates": self.candidates,
            "mean_ratio": self.mean_ratio, "worst_ratio": self.worst_ratio, "within_1pct": self.within_1pct,
            "init_ratio": self.init_ratio, "init_optimum": self.init_optimum, "init_controller": self.init_controller,
            "high_level_mean_ratio": self.high_level_mean_ratio,
            "worst": None if i is None else {"state": self.worst_state, "optimum": float(self.optimum[i]),
                                             "controller": float(self.controller[i])},
            "flat_seconds": round(self.flat_seconds, 6), "audit_seconds": round(self.audit_seconds, 6),
        }

    def to_text(self) -> str:
        from ..values import format_state

        if not self.n:
            return f"audit: no non-terminal state has V* > {self.min_value:g}"
        i = int(np.argmin(self.ratios))
        return "\n".join([
            f"audit over {self.n} random non-terminal states with V* > {self.min_value:.4g} "
            f"(seed {self.seed}, {self.candidates:,} such states): controller / flat optimum",
            f"  mean {self.mean_ratio:.6f}, within 1 %: {100 * self.within_1pct:.1f} %, worst {self.worst_ratio:.6f}",
            f"  worst at {format_state(self.worst_state)}: optimum {self.optimum[i]:.6g}, controller {self.controller[i]:.6g}",
            f"  at the initial distribution: {self.init_ratio:.6f} ({self.init_controller:.8g} / {self.init_optimum:.8g})",
            f"  (re-deciding only where options stop: mean {self.high_level_mean_ratio:.6f})",
        ])


def flat_optimum(model_ir, max_memory: Optional[int] = None):
    """``V*`` of every state of the full product (exact, streamed backward induction), or ``E601``."""
    from ..parallel.memory import estimate, format_bytes, physical_memory
    from ..solvers.registry import solve

    limit = int(0.8 * physical_memory()) if max_memory is None else int(max_memory)
    from ..lower import Lowering

    S = Lowering(model_ir).n_codes
    need = estimate(model_ir, "backward-streamed").bytes + 8 * S
    if need > limit:
        raise MdpdslError(Diagnostic(
            "E601", f"the audit solves the flat model ({S:,} states) exactly, which needs about {format_bytes(need)}, "
                    f"more than the memory limit {format_bytes(limit)}",
            hint="audit a smaller instance of the model (fewer targets, a smaller grid), or raise --max-memory"))
    pol = solve(model_ir, "backward", keep_values="all")
    return np.asarray(pol.values, dtype=np.float64), pol


def audit(bl, n: int = 200, seed: int = 0, *, min_value: Optional[float] = None, max_memory: Optional[int] = None,
          flat=None) -> AuditResult:
    """Audit the solved controller ``bl`` at ``n`` random states (see the module docstring).

    Parameters
    ----------
    bl:
        A solved :class:`~mdpdsl.bilevel.BiLevel`.
    n:
        Number of audited states (fewer if the audited set is smaller).
    seed:
        Seed of the state sample.
    min_value:
        Audit only states with ``V* > min_value`` (default: 1, or 1 % of the largest ``V*`` if smaller).
    max_memory:
        Bytes the flat solve may use (default: 80 % of RAM); ``E601`` above.
    flat:
        ``V*`` over the full product if already known (an array indexed by flat code).
    """
    bl._require_solved()
    if n < 1:
        raise MdpdslError(Diagnostic("E804", f"--audit needs at least 1 state, not {n}"))
    t0 = time.perf_counter()
    if flat is None:
        V, _pol = flat_optimum(bl.ir, max_memory)
    else:
        V = np.asarray(flat, dtype=np.float64)
    t1 = time.perf_counter()
    if min_value is None:
        min_value = min(1.0, 0.01 * float(max(np.max(V), 0.0)))
    live = V > min_value
    live &= ~_terminal_codes(bl, np.flatnonzero(live), V.size)
    cand = np.flatnonzero(live)
    rng = np.random.default_rng(seed)
    codes = np.sort(rng.choice(cand, size=min(n, cand.size), replace=False)) if cand.size else cand
    codes = codes.astype(np.int64)
    ctrl = bl.values(codes) if codes.size else np.zeros(0)
    hl = bl.high_level_values(codes) if codes.size else np.zeros(0)
    roots = bl.roots()
    init_opt = float(np.mean(V[roots]))
    init_ctrl = bl.value_at_init()
    worst = {}
    if codes.size:
        worst = bl.codec.state(int(codes[int(np.argmin(ctrl / V[codes]))]))
    return AuditResult(int(codes.size), seed, float(min_value), int(cand.size), codes, V[codes], np.asarray(ctrl),
                       np.asarray(hl), init_opt, init_ctrl, t1 - t0, time.perf_counter() - t1, worst)


def _terminal_codes(bl, codes: np.ndarray, total: int) -> np.ndarray:
    """Mask over ``0..total-1``: the flat model is over at these codes (evaluated only at ``codes``)."""
    out = np.zeros(total, dtype=bool)
    term = bl.ir.terminal
    if term is None or codes.size == 0:
        return out
    chunk = 1 << 20
    for lo in range(0, codes.size, chunk):
        c = codes[lo:lo + chunk]
        block = bl.flat.batch_block(c)
        out[c] = block.flat(block.ev.value(term), np.bool_)
    return out
