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
    """Discounted returns of ``n`` episodes and their statistics."""

    returns: np.ndarray
    mean: float
    std: float
    stderr: float
    n: int
    seed: int
    steps: np.ndarray

    def summary(self) -> dict:
        return {"mean": self.mean, "std": self.std, "stderr": self.stderr, "n": self.n, "seed": self.seed}


def default_horizon(model: CompiledModel) -> int:
    """Steps after which no run continues (clock) or γ^k < 1e-12."""
    if model.layers is not None:
        return int(model.layers.size)
    if model.discount < 1.0:
        return int(min(1_000_000, math.ceil(math.log(1e-12) / math.log(model.discount))))
    return 1_000_000


def step(model: CompiledModel, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sample successors of ``(states, actions)`` from the model's transition rows."""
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
    multi = width > 1
    if multi.any():
        idx = np.flatnonzero(multi)
        u = rng.random(idx.size)
        cum = _row_cumsum(model)
        base = np.where(start[idx] > 0, cum[start[idx] - 1], 0.0)
        total = cum[stop[idx] - 1] - base
        target = base + u * total
        pos = np.searchsorted(cum, target, side="right")
        pos = np.clip(pos, start[idx], stop[idx] - 1)
        nxt[idx] = P.indices[pos]
    return nxt


def _row_cumsum(model: CompiledModel) -> np.ndarray:
    cached = getattr(model, "_row_cum", None)
    if cached is None:
        cached = np.cumsum(model.P.data)
        object.__setattr__(model, "_row_cum", cached)
    return cached


def simulate(model: CompiledModel, policy, n: int = 500, seed: int = 0, *, max_steps: Optional[int] = None,
             start: Optional[np.ndarray] = None, progress=None) -> SimulationResult:
    """Roll out ``n`` episodes and return their discounted returns.

    Parameters
    ----------
    model:
        The flat compiled model.
    policy:
        A :class:`~mdpdsl.policy.Policy`, an ``(S,)`` array of action indices,
        or a :class:`Controller` (e.g. the bi-level controller).
    n:
        Number of episodes.
    seed:
        Seed of the episode RNG (start states and stochastic outcomes).
    max_steps:
        Episode length cap (default: :func:`default_horizon`).
    start:
        Start states (indices, length ``n``) instead of sampling the initial distribution.
    """
    if n < 1:
        raise MdpdslError(Diagnostic("E804", f"-n must be at least 1, not {n}"))
    if hasattr(policy, "act") and hasattr(policy, "reset"):
        ctrl = policy
    else:
        actions = policy.actions if hasattr(policy, "actions") else np.asarray(policy)
        if actions.shape[0] != model.n_states:
            raise MdpdslError(Diagnostic("E802", f"the policy has {actions.shape[0]} states but the model has {model.n_states}",
                                         hint="solve the same model (same parameters and build mode) the policy was made for"))
        ctrl = PolicyController(actions)
    rng = np.random.default_rng(seed)
    if start is None:
        s = rng.choice(np.asarray(model.init_index, dtype=np.int64), size=n, p=model.init_prob)
    else:
        s = np.array(start, dtype=np.int64)  # a copy: the rollout advances it in place
        n = s.size
    horizon = default_horizon(model) if max_steps is None else int(max_steps)
    ret = np.zeros(n)
    disc = np.ones(n)
    steps = np.zeros(n, dtype=np.int64)
    alive = ~model.terminal[s]
    memory = ctrl.reset(s)
    gamma = model.discount
    for k in range(horizon):
        if not alive.any():
            break
        a, memory = ctrl.act(s, memory, alive)
        idx = np.flatnonzero(alive)
        si, ai = s[idx], a[idx]
        r = model.R[si, ai]
        ret[idx] += disc[idx] * r
        disc[idx] *= gamma
        steps[idx] += 1
        s[idx] = step(model, si, ai, rng)
        alive[idx] = ~model.terminal[s[idx]]
        if progress is not None:
            progress(k + 1, horizon)
    mean = float(ret.mean())
    std = float(ret.std(ddof=1)) if n > 1 else 0.0
    return SimulationResult(ret, mean, std, std / math.sqrt(n), n, seed, steps)
