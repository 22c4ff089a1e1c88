"""Monte-Carlo scoring on the flat model, vectorised over episodes.

Every method — flat policies, model-free learners, the bi-level controller —
is scored by this one simulator, with the same seeds, so returns are
comparable.  The return of an episode is ``sum_k gamma^k r_k`` from γ⁰,
accumulated as ``ret += disc * r; disc *= gamma`` (the reference's order, so
a deterministic path gives bit-identical numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Protocol

import numpy as np

from .errors import Diagnostic, MdpdslError
from .lower.assembly import canonical_outcomes
from .model import CompiledModel

__all__ = ["simulate", "SimulationResult", "Controller", "PolicyController", "default_horizon", "step"]


class Controller(Protocol):
    """Chooses actions for a batch of episodes; may keep per-episode memory."""

    def reset(self, states: np.ndarray) -> object: ...

    def act(self, states: np.ndarray, memory: object, alive: np.ndarray) -> tuple[np.ndarray, object]: ...


class PolicyController:
    """A stationary policy as a controller (``actions[state]``)."""

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions)

    def reset(self, states):
        return None

    def act(self, states, memory, alive):
        return self.actions[states].astype(np.int64), memory


@dataclass
class SimulationResult:
    """Discounted returns of ``n`` episodes and their statistics.

    ``std`` (the sample standard deviation) and ``stderr`` are NaN for a
    single episode, where they are undefined; :meth:`summary` gives ``None``.
    """

    returns: np.ndarray
    mean: float
    std: float
    stderr: float
    n: int
    seed: int
    steps: np.ndarray

    def summary(self) -> dict:
        """``mean``, ``std``, ``stderr`` (``None`` where undefined), ``n`` and ``seed``."""
        return {"mean": self.mean, "std": _defined(self.std), "stderr": _defined(self.stderr), "n": self.n,
                "seed": self.seed}


def _defined(v: float) -> Optional[float]:
    return v if math.isfinite(v) else None


def default_horizon(model: CompiledModel) -> int:
    """Steps after which no run continues (clock) or γ^k < 1e-12."""
    if model.layers is not None:
        return int(model.layers.size)
    if model.discount < 1.0:
        return int(min(1_000_000, math.ceil(math.log(1e-12) / math.log(model.discount))))
    return 1_000_000


def _pick(probs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF choice in rows of probabilities (valid entries first, zeros after)."""
    cum = np.cumsum(probs, axis=1)
    width = (probs > 0).sum(axis=1)
    target = u * cum[np.arange(probs.shape[0]), np.maximum(width - 1, 0)]
    return np.minimum((cum <= target[:, None]).sum(axis=1), np.maximum(width - 1, 0))


def step(model: CompiledModel, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sample successors of ``(states, actions)`` from the model's transition rows.

    One uniform draw per row with more than one successor, in state order;
    the choice uses the row's own cumulative probabilities (so sampling from
    the model text, :class:`_MatrixFree`, picks the same successors).
    """
    A = model.n_actions
    P = model.P
    rows = states.astype(np.int64) * A + actions
    start = P.indptr[rows].astype(np.int64)
    stop = P.indptr[rows + 1].astype(np.int64)
    width = stop - start
    if np.any(width <= 0):
        bad = int(states[np.flatnonzero(width <= 0)[0]])
        raise MdpdslError(Diagnostic("E802", f"the controller chose an unavailable action in state {model.codec.format(bad)}"))
    nxt = P.indices[start].astype(np.int64)
    multi = np.flatnonzero(width > 1)
    if multi.size:
        W = int(width[multi].max())
        idx = start[multi, None] + np.arange(W)[None, :]
        valid = np.arange(W)[None, :] < width[multi, None]
        idx = np.where(valid, idx, start[multi, None])
        probs = np.where(valid, P.data[idx], 0.0)
        pick = _pick(probs, rng.random(multi.size))
        nxt[multi] = P.indices[idx[np.arange(multi.size), pick]]
    return nxt


class _Matrix:
    """Episodes on a compiled model's matrices (states are indices)."""

    def __init__(self, model: CompiledModel):
        self.model = model
        self.gamma = model.discount
        self.init_index = np.asarray(model.init_index, dtype=np.int64)
        self.init_prob = model.init_prob
        self.horizon = default_horizon(model)

    def terminal(self, s):
        return self.model.terminal[s]

    def reward_and_step(self, s, a, rng):
        return self.model.R[s, a], step(self.model, s, a, rng)


class _MatrixFree:
    """Episodes on a model's IR, evaluated only at the states visited (states are codes)."""

    def __init__(self, model_ir):
        from .lower import Lowering

        self.low = Lowering(model_ir)
        self.gamma = model_ir.discount
        self.init_index = self.low.initial_codes()
        self.init_prob = np.full(self.init_index.size, 1.0 / self.init_index.size)
        clock = model_ir.clock
        self.horizon = clock.size if clock is not None else (
            int(min(1_000_000, math.ceil(math.log(1e-12) / math.log(self.gamma)))) if self.gamma < 1 else 1_000_000)
        self.ir = model_ir

    def terminal(self, s):
        if self.ir.terminal is None:
            return np.zeros(np.asarray(s).size, dtype=bool)
        block = self.low.batch_block(np.asarray(s, dtype=np.int64))
        return block.flat(block.ev.value(self.ir.terminal), np.bool_).copy()

    def reward_and_step(self, s, a, rng):
        block = self.low.batch_block(np.asarray(s, dtype=np.int64))
        res = self.low.evaluate(block, want_parts=False)
        rows = np.arange(s.size)
        if not res.mask[rows, a].all():
            bad = int(s[np.flatnonzero(~res.mask[rows, a])[0]])
            raise MdpdslError(Diagnostic("E802", f"the controller chose an unavailable action in state {self.low.codec.format(bad)}"))
        e = res.entries[rows, a]
        probs = np.ones(e.shape) if res.probs is None else res.probs[rows, a]
        # The same canonical rows as the compiled matrix: successors sorted, duplicates merged.
        c, p, keep = canonical_outcomes(res.cols[rows, a], probs, e)
        # Compress each row's successors to the front, in order (the compiled row's layout).
        order = np.argsort(~keep, axis=1, kind="stable")
        c = np.take_along_axis(c, order, axis=1)
        p = np.take_along_axis(np.where(keep, p, 0.0), order, axis=1)
        width = keep.sum(axis=1)
        nxt = c[:, 0].copy()
        multi = np.flatnonzero(width > 1)
        if multi.size:
            pick = _pick(p[multi], rng.random(multi.size))
            nxt[multi] = c[multi, pick]
        return res.R[rows, a], nxt


def simulate(model, policy, n: int = 500, seed: int = 0, *, max_steps: Optional[int] = None,
             start: Optional[np.ndarray] = None, progress=None) -> SimulationResult:
    """Roll out ``n`` episodes and return their discounted returns.

    Parameters
    ----------
    model:
        The flat compiled model — or its :class:`~mdpdsl.ir.ModelIR`, to simulate
        without building the flat matrices (states are then mixed-radix codes;
        with the same seed the episodes are the same as on the matrices).
    policy:
        A :class:`~mdpdsl.policy.Policy`, an ``(S,)`` array of action indices,
        or a :class:`Controller` (e.g. the bi-level controller).
    n:
        Number of episodes (at least 1).
    seed:
        Seed of the episode RNG (start states and stochastic outcomes), a whole number >= 0.
    max_steps:
        Episode length cap, at least 1 (default: :func:`default_horizon`).
    start:
        Start states (indices, or codes for an IR; length ``n``) instead of sampling the initial distribution.
    """
    _check_counts(n, seed, max_steps)
    dyn = _Matrix(model) if isinstance(model, CompiledModel) else _MatrixFree(model)
    if hasattr(policy, "act") and hasattr(policy, "reset"):
        ctrl = policy
    else:
        if not isinstance(model, CompiledModel):
            raise MdpdslError(Diagnostic("E804", "a stationary policy is simulated on the compiled model, not its IR"))
        actions = policy.actions if hasattr(policy, "actions") else np.asarray(policy)
        if actions.shape[0] != model.n_states:
            raise MdpdslError(Diagnostic("E802", f"the policy has {actions.shape[0]} states but the model has {model.n_states}",
                                         hint="solve the same model (same parameters and build mode) the policy was made for"))
        ctrl = PolicyController(actions)
    rng = np.random.default_rng(seed)
    if start is None:
        s = rng.choice(dyn.init_index, size=n, p=dyn.init_prob)
    else:
        s = np.array(start, dtype=np.int64)  # a copy: the rollout advances it in place
        n = s.size
    horizon = dyn.horizon if max_steps is None else int(max_steps)
    ret = np.zeros(n)
    disc = np.ones(n)
    steps = np.zeros(n, dtype=np.int64)
    alive = ~dyn.terminal(s)
    memory = ctrl.reset(s)
    gamma = dyn.gamma
    for k in range(horizon):
        if not alive.any():
            break
        a, memory = ctrl.act(s, memory, alive)
        idx = np.flatnonzero(alive)
        si, ai = s[idx], a[idx]
        r, nxt = dyn.reward_and_step(si, ai, rng)
        ret[idx] += disc[idx] * r
        disc[idx] *= gamma
        steps[idx] += 1
        s[idx] = nxt
        alive[idx] = ~dyn.terminal(nxt)
        if progress is not None:
            progress(k + 1, horizon)
    mean = float(ret.mean())
    std = float(ret.std(ddof=1)) if n > 1 else math.nan  # one episode says nothing about the spread
    return SimulationResult(ret, mean, std, std / math.sqrt(n), n, seed, steps)


def _check_counts(n, seed, max_steps) -> None:
    """``E804`` unless ``n`` >= 1, ``seed`` >= 0 and ``max_steps`` (if given) >= 1 are whole numbers."""
    for name, value, least in (("n", n, 1), ("seed", seed, 0), ("max_steps", max_steps, 1)):
        if value is None and name == "max_steps":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise MdpdslError(Diagnostic("E804", f"{name} must be a whole number >= {least}, not {value!r}"))
