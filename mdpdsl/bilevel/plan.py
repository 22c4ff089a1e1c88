"""Contingency plans from any flat state.

A plan is the *nominal* course of the bi-level controller — its legs
(target, expected arrival time, expected reward) and, inside each leg, the
maximum-likelihood actions with their times and states — plus *contingency
branches*: wherever a stochastic outcome other than the most likely one has
probability at least ``branch_threshold``, the state it leads to and the plan
from there.

At ``exact`` fidelity every action shown, on the nominal path and in every
branch, is the controller's own decision in that state (the controller
re-decides at every step), and ``Plan.value`` is the controller's exact
expected return from the plan's state (:meth:`BiLevel.value`).  A leg is a
run of steps serving one target (or finish); its ``expected_arrival`` and
``expected_reward`` are the model of the option that starts it (what that
option alone would do until it stops).

Nothing is re-solved: the high-level value of a state met for the first time
is computed from the cached low-level solutions (memoised).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..values import format_state
from .structure import FINISH

__all__ = ["Plan", "Leg", "Branch", "make_plan"]

FINISH_LABEL = FINISH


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
    decisions: list = field(default_factory=list)  # exact fidelity: the controller's decision at each step
    value: Optional[float] = None  # exact fidelity: the controller's exact expected return from the leg's start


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
            if leg.decisions:  # exact fidelity: one decision per step
                for step, d in zip(steps, leg.decisions, strict=True):
                    step["decision"] = d
            legs.append({
                "option": leg.option, "target": leg.target, "start_time": leg.start_time,
                "expected_arrival": leg.expected_arrival, "expected_reward": leg.expected_reward,
                "steps": steps, "end_state": self.bl.codec.state(leg.end_code) if leg.end_code is not None else None,
            })
            if leg.value is not None:
                legs[-1]["value"] = leg.value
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
        what = "the controller's exact expected return" if bl.exact is not None else f"{bl.fidelity} high level"
        lines = [f"{indent}plan from {format_state(bl.codec.state(self.start_code))}",
                 f"{indent}expected value {self.value:.6g} ({what})"]
        for n, leg in enumerate(self.legs, start=1):
            what = f"target {leg.target}" if leg.target is not None else leg.option
            if leg.value is not None:  # exact: the nominal path's leg, and the controller's value where it starts
                lines.append(f"{indent}leg {n}: {what} — from {clock}={leg.start_time} to {clock}={leg.expected_arrival:.4g} "
                             f"on the nominal path, reward {leg.expected_reward:.6g}; expected value from its start "
                             f"{leg.value:.6g}")
            else:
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
    if bl.exact is not None:
        return _plan_exact(bl, code, branch_threshold, branch_depth, max_branches)
    return _plan(bl, code, branch_threshold, branch_depth, max_branches, max_legs)


def _plan_exact(bl, code: int, threshold: float, depth: int, max_branches: int) -> Plan:
    """The exact controller's own course from ``code`` (see the module docstring)."""
    H = bl.exact
    rest = int(bl.rest_of([code])[0])
    key = int(bl.keys_of_codes([code])[0])
    value = float(H.controller_values(np.array([key]))[0])
    clock = bl.ir.clock
    keys, dec, act, rew, prob, end, alt_step, alt_key, alt_p = H.path(key, threshold, clock.size + 1)
    codes = bl.codes_of_keys(keys, rest) if keys.size else np.zeros(0, dtype=np.int64)
    t_of = bl._clock_of(codes) + clock.lo if codes.size else np.zeros(0, dtype=np.int64)
    vals = H.controller_values(keys) if keys.size else np.zeros(0)
    owner = H.steps.owner
    names = [a.name for a in bl.ir.actions]
    gamma = bl.ir.discount
    nxt = np.append(keys[1:], end) if keys.size else keys
    end_code = int(bl.codes_of_keys([end], rest)[0]) if end >= 0 else None
    legs, step_leg = [], []
    cur = None
    for m in range(keys.size):
        if cur is None:
            cur = Leg(bl.option_labels[int(dec[m])], None, int(codes[m]), int(t_of[m]), 0.0, 0.0, [], [], [], [], None)
            cur.value = float(vals[m])
            disc = 1.0
        cur.codes.append(int(codes[m]))
        cur.actions.append(names[int(act[m])])
        cur.rewards.append(float(rew[m]))
        cur.probabilities.append(float(prob[m]))
        cur.decisions.append(bl.option_labels[int(dec[m])])
        cur.expected_reward += disc * float(rew[m])
        disc *= gamma
        step_leg.append((len(legs), len(cur.codes) - 1))
        target = _event_target(bl, int(keys[m]), int(nxt[m]), int(owner[act[m]]))
        last = m == keys.size - 1
        if target is not None or last:
            cur.target = target
            cur.option = bl.option_labels[int(dec[m])] if target is None else cur.option
            cur.expected_arrival = float(t_of[m + 1]) if not last else float(t_of[m] + 1)
            cur.end_code = int(codes[m + 1]) if not last else end_code
            legs.append(cur)
            cur = None
    if legs and legs[-1].target is None:
        legs[-1].option = FINISH_LABEL
    branches = []
    order = np.argsort(-alt_p, kind="stable")[:max_branches]
    for i in sorted(order.tolist(), key=lambda i: (alt_step[i], -alt_p[i])):
        li, si = step_leg[int(alt_step[i])]
        bcode = int(bl.codes_of_keys([alt_key[i]], rest)[0])
        sub = _plan_exact(bl, bcode, threshold, depth - 1, max_branches) if depth > 0 else None
        branches.append(Branch(li, si, float(alt_p[i]), bcode, sub))
    return Plan(bl, int(code), value, legs, branches)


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


def _event_target(bl, key: int, nxt: int, owner: int):
    """The target a step serves if it is an event (the target's own action, or a change of its tracking)."""
    if owner >= 0:
        return bl.targets[owner]
    if nxt < 0:
        return None
    c0, c1 = key // bl.nZ, nxt // bl.nZ
    changed = [j for j in range(bl.n_targets)
               if (c0 // int(bl.cstride[j])) % int(bl.ysize[j]) != (c1 // int(bl.cstride[j])) % int(bl.ysize[j])]
    return bl.targets[changed[0]] if changed else None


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
