"""Contingency plans from any flat state.

A plan is the *nominal* course of the bi-level policy — the high-level legs
(target, expected arrival time, expected reward) and, inside each leg, the
maximum-likelihood low-level actions with their times and states — plus
*contingency branches*: wherever a stochastic outcome other than the most
likely one has probability at least ``branch_threshold``, the state it leads
to and the plan from there.

Nothing is re-solved: the high-level value of a state met for the first time
is computed from the cached low-level solutions (memoised).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..values import format_state

__all__ = ["Plan", "Leg", "Branch", "make_plan"]


@dataclass
class Leg:
    option: str
    target: Optional[str]  # None for finish / completion steps
    start_code: int
    start_time: int
    expected_arrival: float
    expected_reward: float
    codes: list  # flat codes of the states the steps are taken from (nominal path)
    actions: list  # flat action names
    rewards: list
    probabilities: list  # probability of the nominal outcome of each step
    end_code: Optional[int]


@dataclass
class Branch:
    leg: int
    step: int
    probability: float
    code: int
    plan: Optional["Plan"]


@dataclass
class Plan:
    """The nominal plan and its contingency branches (see the module docstring)."""

    bl: object = field(repr=False)
    start_code: int
    value: float
    legs: list
    branches: list

    # ---------------------------------------------------------------- rendering
    def _states(self, codes):
        codec = self.bl.codec
        if not codes:
            return []
        return codec.states(np.asarray(codes, dtype=np.int64))

    def to_json(self) -> dict:
        """A JSON-ready dict (states as name -> value)."""
        clock = self.bl.ir.clock.name
        legs = []
        for leg in self.legs:
            states = self._states(leg.codes)
            steps = [{"time": s[clock], "state": s, "action": a, "reward": r, "probability": p}
                     for s, a, r, p in zip(states, leg.actions, leg.rewards, leg.probabilities, strict=True)]
            legs.append({
                "option": leg.option, "target": leg.target, "start_time": leg.start_time,
                "expected_arrival": leg.expected_arrival, "expected_reward": leg.expected_reward,
                "steps": steps, "end_state": self.bl.codec.state(leg.end_code) if leg.end_code is not None else None,
            })
        return {
            "state": self.bl.codec.state(self.start_code),
            "value": self.value,
            "fidelity": self.bl.fidelity,
            "legs": legs,
            "branches": [{"leg": b.leg, "step": b.step, "probability": b.probability,
                          "state": self.bl.codec.state(b.code),
                          "plan": b.plan.to_json() if b.plan is not None else None} for b in self.branches],
        }

    def to_text(self, indent: str = "") -> str:
        """A plan for people: one line per leg, the steps below it, then the contingencies."""
        bl = self.bl
        clock = bl.ir.clock.name
        lines = [f"{indent}plan from {format_state(bl.codec.state(self.start_code))}",
                 f"{indent}expected value {self.value:.6g} ({bl.fidelity} high level)"]
        for n, leg in enumerate(self.legs, start=1):
            what = f"target {leg.target}" if leg.target is not None else leg.option
            lines.append(f"{indent}leg {n}: {what} — from {clock}={leg.start_time}, arrive {clock}≈{leg.expected_arrival:.4g}, "
                         f"expected reward {leg.expected_reward:.6g}")
            prev = None
            for s, a, r, p in zip(self._states(leg.codes), leg.actions, leg.rewards, leg.probabilities, strict=True):
                shown = {k: v for k, v in s.items() if prev is None or prev.get(k) != v or k == clock}
                note = f"  (p={p:.3g})" if p < 1.0 else ""
                rew = f"  reward {r:g}" if r else ""
                lines.append(f"{indent}    {format_state(shown)} -> {a}{rew}{note}")
                prev = s
        if self.legs and self.legs[-1].end_code is not None:
            lines.append(f"{indent}    end: {format_state(bl.codec.state(self.legs[-1].end_code))}")
        if self.branches:
            lines.append(f"{indent}contingencies:")
            for b in self.branches:
                lines.append(f"{indent}  if at step {b.step + 1} of leg {b.leg + 1} the outcome is "
                             f"{format_state(bl.codec.state(b.code))} (p={b.probability:.3g}):")
                if b.plan is not None:
                    lines.append(b.plan.to_text(indent + "    "))
                else:
                    lines.append(f"{indent}    (not expanded: raise the branch depth)")
        return "\n".join(lines)


def make_plan(bl, state, *, branch_threshold: float = 0.05, branch_depth: int = 1, max_branches: int = 20,
              max_legs: int = 1000) -> Plan:
    """Plan from ``state`` (a valuation dict, ``"x=1,y=2"`` text, or a flat code)."""
    code = bl.state_code(state)
    return _plan(bl, code, branch_threshold, branch_depth, max_branches, max_legs)


def _plan(bl, code, threshold, depth, max_branches, max_legs) -> Plan:
    high = bl.high
    high.ensure(np.array([code]))
    value = float(high.value_of(np.array([code]))[0])
    legs, branches = [], []
    K = bl.n_targets
    cur = int(code)
    pending = []
    clock = bl.ir.clock
    prev_weight = 0.0  # probability x discount of reaching the current decision point from the last leg's start
    for _ in range(max_legs):
        o = int(high.best_of(np.array([cur]))[0])
        if o < 0:
            break
        label = bl.option_labels[o]
        t0 = int(bl._clock_of(np.array([cur]))[0]) + clock.lo
        tr, row = high.transitions_of(cur)
        exp_reward = float(tr.reward[row, o])
        exp_arrival = t0 + float(tr.duration[row, o])
        if o <= K:
            leg, outs = _follow(bl, o, cur, threshold)
        else:
            leg, outs = _complete(bl, cur, o - K - 1, threshold)
        prev = legs[-1] if legs else None
        if o > K and prev is not None and prev.option == prev.target and prev.target == leg.target and prev.end_code == cur:
            # The completing step belongs to the target's leg: merge it.
            weight = prev_weight
            n0 = len(prev.codes)
            prev.codes += leg.codes
            prev.actions += leg.actions
            prev.rewards += leg.rewards
            prev.probabilities += leg.probabilities
            prev.end_code = leg.end_code
            prev.expected_reward += weight * exp_reward
            prev.expected_arrival += float(tr.duration[row, o])
            for step, prob, alt in outs:
                pending.append((len(legs) - 1, n0 + step, prob, alt))
        else:
            leg.option = label
            leg.target = label if o < K else (leg.target if o > K else None)
            leg.start_time, leg.expected_arrival, leg.expected_reward = t0, exp_arrival, exp_reward
            legs.append(leg)
            for step, prob, alt in outs:
                pending.append((len(legs) - 1, step, prob, alt))
        if leg.end_code is None:
            break
        # The weight (probability x discount) of reaching the next decision point, for merging.
        r = row * bl.n_options + o
        lo, hi = tr.indptr[r], tr.indptr[r + 1]
        hit = np.flatnonzero(tr.succ[lo:hi] == leg.end_code)
        prev_weight = float(tr.weight[lo + hit[0]]) if hit.size else 0.0
        cur = leg.end_code
    for li, step, prob, alt in sorted(pending, key=lambda x: -x[2])[:max_branches]:
        sub = _plan(bl, alt, threshold, depth - 1, max_branches, max_legs) if depth > 0 else None
        branches.append(Branch(li, step, prob, alt, sub))
    branches.sort(key=lambda b: (b.leg, b.step))
    return Plan(bl, int(code), value, legs, branches)


def _follow(bl, o: int, code: int, threshold: float):
    """The nominal path of option ``o`` from flat ``code``; returns (leg, branches)."""
    low = bl.lows[o]
    digits = bl.codec.digits(np.array([code]))
    p = int(low.project(digits)[0])
    stops = bl.option_stops(o)
    m = low.model
    A = m.n_actions
    P = m.P
    indptr, indices, data = P.indptr, P.indices, P.data
    acts = low.policy.actions
    path, ll_actions, rewards, probs, alts = [], [], [], [], []
    for _ in range(m.n_states):
        if stops[p]:
            break
        a = int(acts[p])
        if a < 0:
            break
        row = p * A + a
        lo, hi = int(indptr[row]), int(indptr[row + 1])
        w = data[lo:hi]
        j = int(np.argmax(w))
        path.append(p)
        ll_actions.append(a)
        rewards.append(float(m.R[p, a]))
        probs.append(float(w[j]))
        for jj in range(hi - lo):
            if jj != j and w[jj] >= threshold:
                alts.append((len(path) - 1, float(w[jj]), int(indices[lo + jj])))
        p = int(indices[lo + j])
    ll = np.asarray(path + [p], dtype=np.int64)
    base = np.full(ll.size, code, dtype=np.int64)
    lifted = low.lift(base, np.repeat(digits, ll.size, axis=0), ll)
    end = int(lifted[-1])
    end_code = None if low.flat_terminal[p] else end
    names = [bl.ir.actions[int(low.flat_actions[a])].name for a in ll_actions]
    branch = []
    if alts:
        alt_ll = np.array([x[2] for x in alts], dtype=np.int64)
        alt_codes = low.lift(np.full(alt_ll.size, code, dtype=np.int64), np.repeat(digits, alt_ll.size, axis=0), alt_ll)
        for (step, prob, e), c in zip(alts, alt_codes, strict=True):
            if not low.flat_terminal[e]:
                branch.append((step, prob, int(c)))
    leg = Leg("", None, code, 0, 0.0, 0.0, [int(c) for c in lifted[:-1]], names, rewards, probs, end_code)
    return leg, branch


def _complete(bl, code: int, flat_action: int, threshold: float):
    """The one-step completion option: take ``flat_action`` (through the target whose goal it completes)."""
    digits = bl.codec.digits(np.array([code]))
    for low in bl.lows[:bl.n_targets]:
        p = int(low.project(digits)[0])
        hits = np.flatnonzero(low.flat_actions == flat_action)
        if hits.size and low.pre_goal[p] and low.completing[p, hits[0]]:
            la = int(hits[0])
            m = low.model
            row = p * m.n_actions + la
            lo, hi = int(m.P.indptr[row]), int(m.P.indptr[row + 1])
            w = m.P.data[lo:hi]
            j = int(np.argmax(w))
            ends = m.P.indices[lo:hi].astype(np.int64)
            lifted = low.lift(np.full(ends.size, code, dtype=np.int64), np.repeat(digits, ends.size, axis=0), ends)
            end = int(lifted[j])
            end_code = None if low.flat_terminal[ends[j]] else end
            branch = [(0, float(w[i]), int(lifted[i])) for i in range(ends.size)
                      if i != j and w[i] >= threshold and not low.flat_terminal[ends[i]]]
            leg = Leg("", low.label, code, 0, 0.0, 0.0, [int(code)], [bl.ir.actions[flat_action].name], [float(m.R[p, la])],
                      [float(w[j])], end_code)
            return leg, branch
    raise RuntimeError("completion option without a completing target")  # pragma: no cover
