"""The high-level MDP over decision points, built by reachability and solved on demand.

A high-level state is a flat state (its mixed-radix code) where a decision is
due: an initial state, or a state where an option ended.  Its actions are the
options — one per target whose goal is not yet reached and can still be
reached, plus ``finish``.  Choosing an option gives (by fidelity) a
distribution over next decision points with weights ``P * gamma^tau`` and an
expected reward.  States are discovered breadth-first from roots; values are
computed in decreasing clock order (every option advances the clock), so
states met later (e.g. an off-nominal state in :meth:`HighLevel.ensure`) are
solved from the cached low-level solutions without touching earlier work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HighLevel", "Transitions"]


@dataclass
class Transitions:
    """Options of a batch of high-level states (``n`` states, ``O`` options)."""

    offered: np.ndarray  # (n, O) bool
    reward: np.ndarray  # (n, O)
    duration: np.ndarray  # (n, O) expected steps
    # Successors as CSR over rows s*O + o: next decision-point codes and weights P*gamma^tau
    # (ends in terminal states are left out: they are worth 0).
    indptr: np.ndarray
    succ: np.ndarray
    weight: np.ndarray
    terminal: np.ndarray  # (n,) the flat model is over: no options


class HighLevel:
    """Decision points discovered so far, with their values and best options.

    Parameters
    ----------
    expand:
        ``expand(codes) -> Transitions`` for a batch of flat codes.
    clock_of:
        ``clock_of(codes) -> clock digits`` (ordering for the backward solve).
    n_options:
        Number of options (targets then finish).
    """

    def __init__(self, expand, clock_of, n_options: int, option_labels: list[str]):
        self.expand = expand
        self.clock_of = clock_of
        self.n_options = n_options
        self.option_labels = option_labels
        self.codes = np.zeros(0, dtype=np.int64)
        self.values = np.zeros(0)
        self.best = np.zeros(0, dtype=np.int64)
        self._chunks: list[tuple[np.ndarray, Transitions]] = []
        self.stats = {"expansions": 0, "states": 0}

    # ---------------------------------------------------------------- lookup
    def find(self, codes: np.ndarray) -> np.ndarray:
        """Positions of codes among the known states (-1 if unknown)."""
        codes = np.asarray(codes, dtype=np.int64)
        if self.codes.size == 0:
            return np.full(codes.shape, -1, dtype=np.int64)
        pos = np.searchsorted(self.codes, codes)
        pc = np.minimum(pos, self.codes.size - 1)
        return np.where(self.codes[pc] == codes, pc, -1)

    def value_of(self, codes) -> np.ndarray:
        self.ensure(codes)
        return self.values[self.find(codes)]

    def best_of(self, codes) -> np.ndarray:
        self.ensure(codes)
        return self.best[self.find(codes)]

    # ---------------------------------------------------------------- discovery and solve
    def ensure(self, roots) -> int:
        """Discover and solve every decision point reachable from ``roots`` not known yet; returns how many.

        Every option advances the clock, so discovery proceeds clock value by
        clock value: all states of one clock value are known before any is
        expanded, each is expanded once, and the result comes out sorted by
        code (the clock is the outermost digit).
        """
        roots = np.unique(np.asarray(roots, dtype=np.int64))
        new = roots[self.find(roots) < 0]
        if new.size == 0:
            return 0
        buckets: dict[int, list] = {}

        def push(codes):
            if codes.size == 0:
                return
            t = self.clock_of(codes)
            order = np.argsort(t, kind="stable")
            codes, t = codes[order], t[order]
            cuts = np.flatnonzero(np.diff(t)) + 1
            for part, tv in zip(np.split(codes, cuts), t[np.r_[0, cuts]], strict=True):
                buckets.setdefault(int(tv), []).append(part)

        push(new)
        found_codes, found_tr = [], []
        while buckets:
            t = min(buckets)
            frontier = np.unique(np.concatenate(buckets.pop(t)))
            frontier = frontier[self.find(frontier) < 0]
            if frontier.size == 0:
                continue
            tr = self.expand(frontier)
            self.stats["expansions"] += 1
            found_codes.append(frontier)
            found_tr.append(tr)
            push(tr.succ)
        codes = np.concatenate(found_codes)
        tr = _concat_transitions(found_tr, None, self.n_options)
        values, best = self._solve(codes, tr)
        self._merge(codes, values, best, tr)
        return int(codes.size)

    def _solve(self, codes: np.ndarray, tr: Transitions):
        n, O = codes.size, self.n_options
        values = np.zeros(n)
        best = np.full(n, -1, dtype=np.int64)
        clock = self.clock_of(codes)
        order = np.argsort(-clock, kind="stable")
        # group by clock value (descending): successors of a group lie in known states or earlier groups
        bounds = np.flatnonzero(np.diff(clock[order])) + 1
        groups = np.split(order, bounds)
        for g in groups:
            rows = (g[:, None] * O + np.arange(O)[None, :]).reshape(-1)
            lo, hi = tr.indptr[rows], tr.indptr[rows + 1]
            idx = concat_ranges(lo, hi)
            q = np.where(tr.offered[g], tr.reward[g], -np.inf)
            if idx.size:
                sv = self._lookup_values(tr.succ[idx], codes, values)
                contrib = np.zeros(rows.size)
                local_row = np.repeat(np.arange(rows.size), hi - lo)
                np.add.at(contrib, local_row, tr.weight[idx] * sv)
                q = q + contrib.reshape(g.size, O)
            bi = np.argmax(q, axis=1)
            bv = q[np.arange(g.size), bi]
            none = ~tr.offered[g].any(axis=1)
            values[g] = np.where(none, 0.0, bv)
            best[g] = np.where(none, -1, bi)
        return values, best

    def _lookup_values(self, succ_codes, new_codes, new_values):
        out = np.zeros(succ_codes.size)
        pos_new = np.searchsorted(new_codes, succ_codes)
        pc = np.minimum(pos_new, new_codes.size - 1)
        in_new = new_codes[pc] == succ_codes
        out[in_new] = new_values[pc[in_new]]
        rest = ~in_new
        if rest.any():
            p = self.find(succ_codes[rest])
            if np.any(p < 0):  # pragma: no cover - discovery guarantees successors are known
                raise RuntimeError("high-level successor not discovered")
            out[rest] = self.values[p]
        return out

    def _merge(self, codes, values, best, tr):
        self._chunks.append((codes, tr))
        all_codes = np.concatenate([self.codes, codes])
        order = np.argsort(all_codes, kind="stable")
        self.codes = all_codes[order]
        self.values = np.concatenate([self.values, values])[order]
        self.best = np.concatenate([self.best, best])[order]
        self.stats["states"] = int(self.codes.size)

    # ---------------------------------------------------------------- introspection
    def transitions_of(self, code: int) -> tuple[Transitions, int]:
        """The stored option data of one known state: (chunk transitions, row within the chunk)."""
        for codes, tr in self._chunks:
            pos = np.searchsorted(codes, code)
            if pos < codes.size and codes[pos] == code:
                return tr, int(pos)
        raise KeyError(code)

    def edges(self):
        """Yield (state code, option, next code, weight, reward) for every stored option transition."""
        O = self.n_options
        for codes, tr in self._chunks:
            for i, code in enumerate(codes):
                for o in range(O):
                    if not tr.offered[i, o]:
                        continue
                    r = i * O + o
                    lo, hi = tr.indptr[r], tr.indptr[r + 1]
                    if hi == lo:
                        yield int(code), o, None, 0.0, float(tr.reward[i, o])
                    for j in range(lo, hi):
                        yield int(code), o, int(tr.succ[j]), float(tr.weight[j]), float(tr.reward[i, o])

    def arrays(self):
        """All stored states and transitions, sorted by code (for export and saving)."""
        O = self.n_options
        codes = self.codes
        n = codes.size
        offered = np.zeros((n, O), dtype=bool)
        reward = np.zeros((n, O))
        duration = np.zeros((n, O))
        terminal = np.zeros(n, dtype=bool)
        rows_s, rows_c, rows_w = [], [], []
        for ccodes, tr in self._chunks:
            pos = self.find(ccodes)
            offered[pos] = tr.offered
            reward[pos] = tr.reward
            duration[pos] = tr.duration
            terminal[pos] = tr.terminal
            counts = np.diff(tr.indptr)
            local_rows = np.repeat(np.arange(ccodes.size * O), counts)
            glob_rows = pos[local_rows // O] * O + local_rows % O
            rows_s.append(glob_rows)
            rows_c.append(tr.succ)
            rows_w.append(tr.weight)
        g = np.concatenate(rows_s) if rows_s else np.zeros(0, dtype=np.int64)
        c = np.concatenate(rows_c) if rows_c else np.zeros(0, dtype=np.int64)
        w = np.concatenate(rows_w) if rows_w else np.zeros(0)
        order = np.argsort(g, kind="stable")
        g, c, w = g[order], c[order], w[order]
        indptr = np.zeros(n * O + 1, dtype=np.int64)
        np.add.at(indptr, g + 1, 1)
        indptr = np.cumsum(indptr)
        return codes, Transitions(offered, reward, duration, indptr, c, w, terminal)


def pack_transitions(n, O, offered, reward, duration, rows, succ, weight, terminal) -> Transitions:
    """Options' transitions from per-chunk ``(row, successor, weight)`` lists, sorted by row into CSR form."""
    if rows:
        r = np.concatenate(rows)
        s = np.concatenate(succ)
        w = np.concatenate(weight)
        order = np.argsort(r, kind="stable")
        r, s, w = r[order], s[order], w[order]
    else:
        r = np.zeros(0, dtype=np.int64)
        s = np.zeros(0, dtype=np.int64)
        w = np.zeros(0)
    counts = np.bincount(r, minlength=n * O)
    indptr = np.zeros(n * O + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    return Transitions(offered, reward, duration, indptr, s.astype(np.int64), w, terminal)



def concat_ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The concatenation of ``arange(lo[i], hi[i])`` over ``i``."""
    lens = hi - lo
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offs = np.concatenate([[0], np.cumsum(lens)[:-1]])
    return np.repeat(lo - offs, lens) + np.arange(total)


def _concat_transitions(trs: list[Transitions], order, O: int) -> Transitions:
    if order is None:
        if len(trs) == 1:
            return trs[0]
        offsets = np.cumsum([0] + [t.succ.size for t in trs[:-1]])
        indptr = np.concatenate([trs[0].indptr[:1]] + [t.indptr[1:] + off for t, off in zip(trs, offsets, strict=True)])
        return Transitions(np.concatenate([t.offered for t in trs]), np.concatenate([t.reward for t in trs]),
                           np.concatenate([t.duration for t in trs]), indptr,
                           np.concatenate([t.succ for t in trs]), np.concatenate([t.weight for t in trs]),
                           np.concatenate([t.terminal for t in trs]))
    offered = np.concatenate([t.offered for t in trs])[order]
    reward = np.concatenate([t.reward for t in trs])[order]
    duration = np.concatenate([t.duration for t in trs])[order]
    terminal = np.concatenate([t.terminal for t in trs])[order]
    # Rebuild the successor CSR in the new row order.
    counts = np.concatenate([np.diff(t.indptr) for t in trs])
    succ_all = np.concatenate([t.succ for t in trs])
    w_all = np.concatenate([t.weight for t in trs])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n = order.size
    row_order = (order[:, None] * O + np.arange(O)[None, :]).reshape(-1)
    new_counts = counts[row_order]
    idx = concat_ranges(starts[row_order], starts[row_order] + new_counts)
    indptr = np.zeros(n * O + 1, dtype=np.int64)
    np.cumsum(new_counts, out=indptr[1:])
    return Transitions(offered, reward, duration, indptr, succ_all[idx], w_all[idx], terminal)
