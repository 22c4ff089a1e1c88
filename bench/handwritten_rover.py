"""A hand-written numpy program for one model: the visit-only rover (examples/rover_visit.mdp), not a test.

Written from the model's semantics (its comments and shared/reference/semantics.md
sections 1-3), with no mdpdsl code: the reference against which the compiler's
speed is measured (bench/compile_bench.py, bench/solve_bench.py).  A person who
knows the model writes it this way: every array is a broadcast over the axes
``(t, flags, y, x)``, the successor code of each action is one vectorised sum,
and the CSR rows use that terminal states are exactly the last clock layer
(so the transitions of the other layers are contiguous, four per state).

State codes are mdpdsl's (clock outermost, then ``visited[K] .. visited[1]``,
``y``, ``x`` innermost), so the arrays can be compared entry by entry.

    python bench/handwritten_rover.py [N]    # builds and solves the N x N rover, prints the times
"""

from __future__ import annotations

import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "examples" / "data" / "case010.csv"
EXIT = (10, 10)
ROCKS = {(5, 5), (5, 6), (6, 5), (6, 6)}
SHADOW, ROCK = -5.0, -20.0
GAMMA = 0.95
MOVES = ((0, 1), (0, -1), (-1, 0), (1, 0))  # up, down, left, right


def targets(k: int = 3) -> list[tuple[int, int, float]]:
    with open(DATA, newline="") as f:
        rows = list(csv.DictReader(f))[:k]
    return [(int(r["x"]), int(r["y"]), float(r["value"])) for r in rows]


@dataclass
class Built:
    """The rover's arrays: CSR rows ``s*A + a``, rewards, availability, terminal states, successors."""

    N: int
    T: int
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    R: np.ndarray
    mask: np.ndarray
    terminal: np.ndarray
    succ: np.ndarray  # (S, A) successor codes (the rows of the non-terminal states, before CSR)


def build(N: int, T: int | None = None, K: int = 3) -> Built:
    T = 2 * N if T is None else T
    tg = targets(K)
    F = 1 << K
    NN = N * N
    L = F * NN
    S = (T + 1) * L
    t = np.arange(1, T + 2).reshape(-1, 1, 1)  # (T+1, 1, 1) over (t, y, x)
    y = np.arange(1, N + 1).reshape(1, -1, 1)
    x = np.arange(1, N + 1).reshape(1, 1, -1)
    at_exit = (x == EXIT[0]) & (y == EXIT[1])
    rock = np.zeros((1, N, N), dtype=bool)
    for rx, ry in ROCKS:
        if 1 <= rx <= N and 1 <= ry <= N:
            rock[0, ry - 1, rx - 1] = True
    # The shadow enters at (N, 1) at time T - N + 1 and grows one row and column per step.
    shadow = (t >= T - N + np.maximum(N - x + 1, y)) & ~at_exit
    obstacle = np.where(rock, ROCK, np.where(shadow, SHADOW, 0.0))  # (T+1, N, N)
    # A target can be collected until the step before it is first obstructed.
    tf = [next((s for s in range(1, T + 1) if obstacle[s - 1, ty - 1, tx - 1] != 0), T + 1) - 1 for tx, ty, _ in tg]
    tick = np.where(at_exit | (t == T), T + 1, t + 1)  # (T+1, N, N)
    flags = np.arange(F).reshape(1, F, 1, 1)
    gained = np.zeros((T + 1, 1, N, N), dtype=np.int64)
    reward = np.broadcast_to(obstacle[:, None], (T + 1, F, N, N)).astype(np.float64)
    for k, (tx, ty, value) in enumerate(tg):
        collect = ((x == tx) & (y == ty) & (t <= tf[k]))[:, None]  # (T+1, 1, N, N)
        gained |= collect.astype(np.int64) << k
        reward += np.where(collect & ((flags >> k) & 1 == 0), value, 0.0)
    new_flags = flags | gained  # (T+1, F, N, N)
    base = ((tick - 1)[:, None] * L + new_flags * NN).astype(np.int32)  # (T+1, F, N, N)
    succ = np.empty((T + 1, F, N, N, 4), dtype=np.int32)
    for a, (dx, dy) in enumerate(MOVES):
        nx = np.clip(x + dx, 1, N)
        ny = np.clip(y + dy, 1, N)
        np.add(base, ((ny - 1) * N + (nx - 1)).astype(np.int32)[:, None], out=succ[..., a])
    succ = succ.reshape(S, 4)
    terminal = np.zeros(S, dtype=bool)
    terminal[T * L:] = True  # t = T + 1, the last layer
    mask = np.zeros((S, 4), dtype=bool)
    mask[:T * L] = True
    R = np.zeros((S, 4))
    R[:T * L] = reward.reshape(S)[:T * L, None]
    live = T * L * 4
    indptr = np.empty(S * 4 + 1, dtype=np.int32)
    indptr[:live + 1] = np.arange(live + 1, dtype=np.int32)
    indptr[live + 1:] = live
    indices = succ[:T * L].reshape(-1)
    data = np.ones(live)
    return Built(N, T, indptr, indices, data, R, mask, terminal, succ)


def backward(b: Built, gamma: float = GAMMA) -> tuple[np.ndarray, np.ndarray]:
    """Backward induction over the clock layers: values and the first best action (terminal: 0, -1)."""
    S = b.R.shape[0]
    L = S // (b.T + 1)
    V = np.zeros(S)
    pol = np.full(S, -1, dtype=np.int8)
    for t in range(b.T - 1, -1, -1):  # layer T (t = T + 1) is terminal
        lo, hi = t * L, (t + 1) * L
        Q = b.R[lo:hi] + gamma * V[b.succ[lo:hi]]
        pol[lo:hi] = np.argmax(Q, axis=1)
        V[lo:hi] = Q[np.arange(hi - lo), pol[lo:hi]]
    return V, pol


def main() -> None:
    N = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    build(N)  # warm
    t0 = time.perf_counter()
    b = build(N)
    t1 = time.perf_counter()
    V, _ = backward(b)
    t2 = time.perf_counter()
    init = V[:N * N]  # t = 1, no target visited: the initial states (uniform over the grid)
    print(f"{N}x{N} rover by hand: {b.R.shape[0]:,} states, {b.data.size:,} transitions; build {t1 - t0:.3f} s, "
          f"backward induction {t2 - t1:.3f} s; value at the initial distribution {init.mean():.10g}")


if __name__ == "__main__":
    main()
