"""Low-level models: compile, solve once, and summarise each as an *option*.

An option runs the cached low-level policy of one target until the target's
goal holds, the flat model terminates, or the goal can no longer be reached
(then the high level re-plans).  For every low-level state the option model
gives the distribution of end states weighted by ``gamma^tau`` (``tau`` the
steps taken), the expected discounted reward collected on the way, and the
expected duration — computed in one backward pass over the clock layers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Optional

import numpy as np

from ..errors import MdpdslError
from ..lower import Lowering, compile_ir
from ..model import CompiledModel
from ..policy import Policy
from ..solvers.registry import solve
from .structure import FINISH, Decomposition, LowLevelIR, low_level_ir

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["LowLevel", "solve_low_level", "OptionModel"]


@dataclass
class OptionModel:
    """What running a low-level policy to its end does, from every low-level state.

    ``end`` is an ``(S, S)`` CSR matrix: row ``s`` holds the end states reached
    from ``s`` with weights ``P(end) * gamma^tau``; for deterministic options
    ``end_state``/``end_weight`` give the single end directly.  ``reward`` is
    the expected discounted reward until the end, ``duration`` the expected
    number of steps.  ``stops[s]`` says the option cannot run from ``s`` (it has
    already ended there).
    """

    end: sp.csr_array
    reward: np.ndarray
    duration: np.ndarray
    stops: np.ndarray
    deterministic: bool
    end_state: Optional[np.ndarray] = None
    end_weight: Optional[np.ndarray] = None


@dataclass
class LowLevel:
    """One solved low level (a target, or the finish option)."""

    label: str
    spec: LowLevelIR
    model: CompiledModel
    policy: Policy
    goal: np.ndarray  # (S,) goal holds
    flat_terminal: np.ndarray  # (S,) the flat model is over
    reach: np.ndarray  # (S,) the goal can still be reached (any policy); all True for finish
    option: OptionModel
    flat_actions: np.ndarray  # low-level action index -> flat action index
    compile_seconds: float = 0.0
    solve_seconds: float = 0.0
    option_seconds: float = 0.0
    flat_strides: np.ndarray = field(default=None, repr=False)  # flat strides of the low level's components
    stops0: np.ndarray = field(default=None, repr=False)  # terminal, goal reached or unreachable
    pre_goal: np.ndarray = field(default=None, repr=False)  # the next step surely completes the goal
    completing: np.ndarray = field(default=None, repr=False)  # (S, A): optimal actions that complete it

    @property
    def target(self) -> Optional[int]:
        return self.spec.target

    @property
    def n_states(self) -> int:
        return self.model.n_states

    def project(self, flat_digits: np.ndarray) -> np.ndarray:
        """Low-level state indices from flat digit rows (``SubsetOf``)."""
        d = flat_digits[:, self.spec.components]
        return d @ self.model.codec.strides

    def lift(self, flat_codes: np.ndarray, flat_digits: np.ndarray, ll_states: np.ndarray) -> np.ndarray:
        """Flat codes: the low level's components from ``ll_states``, the rest from ``flat_codes`` (``UpdateHLState``)."""
        ll_digits = self.model.codec.digits(ll_states)
        old = flat_digits[:, self.spec.components]
        return flat_codes + (ll_digits - old) @ self.flat_strides


def _mask_of(low: Lowering, node, n: int) -> np.ndarray:
    if node is None:
        return np.zeros(n, dtype=bool)
    out = np.empty(n, dtype=bool)
    for lo, hi in low.block_ranges():
        block = low.grid_block(lo, hi)
        with np.errstate(all="ignore"):
            out[block.base[0]:block.base[-1] + 1] = block.flat(block.ev.value(node), np.bool_)
    return out


def _row_any(P: sp.csr_array, hit_nnz: np.ndarray, row_lo: int, row_hi: int) -> np.ndarray:
    """For rows ``row_lo:row_hi`` of ``P``: does any stored entry have ``hit_nnz`` set?

    ``hit_nnz`` covers exactly those rows' entries.  Counting through a cumulative
    sum keeps empty rows right and avoids slicing the CSR matrix (a copy).
    """
    ptr = P.indptr[row_lo:row_hi + 1]
    cs = np.zeros(hit_nnz.size + 1, dtype=np.int64)
    np.cumsum(hit_nnz, out=cs[1:])
    return cs[ptr[1:] - ptr[0]] > cs[ptr[:-1] - ptr[0]]


def _reach(model: CompiledModel, goal: np.ndarray) -> np.ndarray:
    """States from which some policy reaches a goal state with positive probability."""
    S, A = model.n_states, model.n_actions
    P = model.P
    reach = goal.copy()
    live = ~model.terminal
    positive = P.data > 0
    if model.layers is not None:
        # One backward pass: successors lie in later clock layers.
        L = model.layers
        for i in range(L.size - 2, -1, -1):
            lo, hi = int(L[i]), int(L[i + 1])
            if hi <= lo:
                continue
            a, b = int(P.indptr[lo * A]), int(P.indptr[hi * A])
            hit = _row_any(P, reach[P.indices[a:b]] & positive[a:b], lo * A, hi * A).reshape(hi - lo, A)
            reach[lo:hi] |= live[lo:hi] & (hit & model.mask[lo:hi]).any(axis=1)
        return reach
    while True:  # fixed point for models without a clock
        hit = _row_any(P, reach[P.indices] & positive, 0, S * A).reshape(S, A)
        new = reach | (live & (hit & model.mask).any(axis=1))
        if np.array_equal(new, reach):
            return reach
        reach = new


def option_model(model: CompiledModel, actions: np.ndarray, stops: np.ndarray) -> OptionModel:
    """End distribution, discounted reward and duration of following ``actions`` until a stop state."""
    import scipy.sparse as sp  # the exact fidelity builds no option matrices: not imported on its path

    S, A, gamma = model.n_states, model.n_actions, model.discount
    P = model.P
    act = np.where(stops, 0, np.maximum(actions.astype(np.int64), 0))
    rows = np.arange(S, dtype=np.int64) * A + act
    counts = np.diff(P.indptr)[rows]
    r_pi = np.where(stops, 0.0, model.R[np.arange(S), act])
    reward = np.zeros(S)
    duration = np.zeros(S)
    if model.layers is None:
        raise MdpdslError_no_clock()
    layers = model.layers
    if np.all(counts[~stops] == 1):
        succ = np.zeros(S, dtype=np.int64)
        succ[~stops] = P.indices[P.indptr[rows[~stops]]]
        end_state = np.arange(S, dtype=np.int64)
        end_weight = np.ones(S)
        for i in range(layers.size - 2, -1, -1):
            lo, hi = int(layers[i]), int(layers[i + 1])
            run = ~stops[lo:hi]
            s = np.arange(lo, hi)[run]
            nxt = succ[s]
            stop_next = stops[nxt]
            end_state[s] = np.where(stop_next, nxt, end_state[nxt])
            end_weight[s] = gamma * np.where(stop_next, 1.0, end_weight[nxt])
            reward[s] = r_pi[s] + gamma * np.where(stop_next, 0.0, reward[nxt])
            duration[s] = 1.0 + np.where(stop_next, 0.0, duration[nxt])
        run = ~stops
        rows_i = np.flatnonzero(run)
        end = sp.csr_array((end_weight[run], (rows_i, end_state[run])), shape=(S, S))
        return OptionModel(end, reward, duration, stops, True, np.where(run, end_state, -1), np.where(run, end_weight, 0.0))
    # Stochastic: the end rows of a layer combine the end rows of the later states it reaches.
    Ppi = sp.csr_array(P[rows])
    Ppi = sp.csr_array(sp.diags((~stops).astype(float)) @ Ppi)
    blocks: dict[int, sp.csr_array] = {}
    for i in range(layers.size - 2, -1, -1):
        lo, hi = int(layers[i]), int(layers[i + 1])
        if hi <= lo:
            continue
        Pl = Ppi[lo:hi]
        cols = np.unique(Pl.indices)
        if cols.size == 0:
            blocks[i] = sp.csr_array((hi - lo, S))
            continue
        col_layer = np.searchsorted(layers, cols, side="right") - 1
        parts = []
        for j in np.unique(col_layer):
            sel = cols[col_layer == j]
            if j in blocks:
                parts.append(blocks[j][sel - int(layers[j])])
            else:
                parts.append(sp.csr_array((sel.size, S)))
        Mrun = sp.csr_array(sp.vstack(parts, format="csr"))
        stop_c = stops[cols]
        Mstop = sp.csr_array((np.ones(int(stop_c.sum())), (np.flatnonzero(stop_c), cols[stop_c])), shape=(cols.size, S))
        Ploc = sp.csr_array(Pl[:, cols])
        blocks[i] = sp.csr_array(gamma * (Ploc @ (Mrun + Mstop)))
        run = ~stops[lo:hi]
        r_next = Ploc @ np.where(stop_c, 0.0, reward[cols])
        d_next = Ploc @ np.where(stop_c, 0.0, duration[cols])
        reward[lo:hi] = np.where(run, r_pi[lo:hi] + gamma * r_next, 0.0)
        duration[lo:hi] = np.where(run, 1.0 + d_next, 0.0)
    pieces = [blocks.get(i, sp.csr_array((int(layers[i + 1] - layers[i]), S))) for i in range(layers.size - 1)]
    end = sp.csr_array(sp.vstack(pieces, format="csr")) if pieces else sp.csr_array((S, S))
    end.eliminate_zeros()
    return OptionModel(end, reward, duration, stops, False)


def MdpdslError_no_clock():  # pragma: no cover - derive() checks for a clock first
    from ..errors import Diagnostic

    return MdpdslError(Diagnostic("E703", "option models need a clock component"))


def solve_low_level(dec: Decomposition, k: Optional[int], backend: str = "backward", max_iter=None, tol=None) -> LowLevel:
    """Compile low level ``k`` (``None``: finish) from the IR, solve it, and build its option model."""
    t0 = time.perf_counter()
    spec = low_level_ir(dec, k)
    model = compile_ir(spec.ir, max_states=None)
    t1 = time.perf_counter()
    policy = solve(model, backend, max_iter=max_iter, tol=tol)
    t2 = time.perf_counter()
    low = Lowering(spec.ir)
    S = model.n_states
    flat_terminal = _mask_of(low, spec.flat_terminal, S)
    A = model.n_actions
    if k is None:
        goal = np.zeros(S, dtype=bool)
        reach = np.ones(S, dtype=bool)
        stops0 = model.terminal.copy()
        pre_goal = np.zeros(S, dtype=bool)
        completing = np.zeros((S, A), dtype=bool)
    else:
        goal = _mask_of(low, spec.goal, S)
        if not goal.any():
            from ..errors import Diagnostic

            m = dec.ir
            raise MdpdslError(Diagnostic("E702", f"goal[{dec.targets[k].label}] can never hold: no state satisfies it",
                                         m.spans.get("goal") or m.spans.get("model"), m.path,
                                         hint="check the goal declaration (or, without one, that the target's bool "
                                              "tracking components can all become true)"), {m.path: m.text})
        reach = _reach(model, goal)
        stops0 = model.terminal | ~reach
        pre_goal, completing = _pre_goal(model, policy, goal, stops0)
    opt = option_model(model, policy.actions, stops0 | pre_goal)
    t3 = time.perf_counter()
    flat_codec_strides = dec.codec.strides[spec.components]
    return LowLevel(FINISH if k is None else dec.targets[k].label, spec, model, policy, goal, flat_terminal, reach, opt,
                    np.asarray(spec.actions, dtype=np.int64), t1 - t0, t2 - t1, t3 - t2, flat_codec_strides,
                    stops0=stops0, pre_goal=pre_goal, completing=completing)


def _pre_goal(model: CompiledModel, policy: Policy, goal: np.ndarray, stops0: np.ndarray):
    """States where every low-level-optimal action surely completes the goal, and those actions.

    There the low level is indifferent between its completing actions, but
    the high level is not (they end the leg in different places), so the
    option hands the choice back to the high level.
    """
    S, A = model.n_states, model.n_actions
    V = policy.values
    pre = np.zeros(S, dtype=bool)
    completing = np.zeros((S, A), dtype=bool)
    # The policy's own action is optimal, so only states where it completes the goal can qualify:
    # a few per layer, which keeps the Q evaluation off the whole (S*A) matrix.
    acts = np.asarray(policy.actions, dtype=np.int64)
    live = np.flatnonzero(~stops0 & (acts >= 0))
    own_completes, _ = _rows_complete(model.P, live * A + acts[live], goal, V)
    cand = live[own_completes]
    if cand.size == 0:
        return pre, completing
    rows = (cand[:, None] * A + np.arange(A)).ravel()
    completes, expect = _rows_complete(model.P, rows, goal, V)
    Q = model.R[cand] + model.discount * expect.reshape(cand.size, A)
    tol = 1e-9 * (1.0 + np.abs(V[cand]))
    optimal = model.mask[cand] & (Q >= (V[cand] - tol)[:, None])
    comp = optimal & completes.reshape(cand.size, A)
    ok = optimal.any(axis=1) & ~(optimal & ~comp).any(axis=1)
    pre[cand[ok]] = True
    completing[cand[ok]] = comp[ok]
    return pre, completing


def _rows_complete(P: sp.csr_array, rows: np.ndarray, goal: np.ndarray, V: np.ndarray):
    """For the given rows of ``P``: does every successor of positive probability satisfy ``goal``
    (an empty row does not), and the expectation of ``V`` over the row."""
    starts = P.indptr[rows].astype(np.int64)
    counts = P.indptr[rows + 1].astype(np.int64) - starts
    owner = np.repeat(np.arange(rows.size), counts)
    offsets = np.cumsum(counts) - counts
    entry = np.repeat(starts - offsets, counts) + np.arange(int(counts.sum()))
    cols, probs = P.indices[entry], P.data[entry]
    misses = np.bincount(owner, weights=(~goal[cols] & (probs > 0)), minlength=rows.size)
    expect = np.bincount(owner, weights=probs * V[cols], minlength=rows.size)
    return (counts > 0) & (misses == 0), expect
