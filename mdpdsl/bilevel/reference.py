"""The reference implementation's bi-level bookkeeping (BiMDPs.jl ``solve_using_bilevel_mdp``).

Kept for side-by-side comparison with the paper; mdpdsl's own controller
(:mod:`.control`) is what it recommends.  Emulated from the model's
declarations, nothing rover-specific:

- the high level is the ``heuristic`` legs compiled as a model over the
  components the legs, the heuristic reward and the terminal condition read
  (the reference's ``HLRoverWorld``: for the measurement rover it drops the
  ``measured`` flags), solved by Gauss–Seidel with the iteration cap;
- the low level of target ``k`` ends one step after ``heuristic arrive[k]``
  first holds (``LLRoverWorld``/``MLLRoverWorld``: the arrival state's reward
  is still paid, then the leg ends — its clock jumps to its last value);
  components the high level does not keep, and the target's own tracking,
  start every leg at their ``init`` (the reference's low-level state is
  ``(x, y, t)`` plus a ``measured`` flag reset every leg); solved with the
  same cap;
- an episode alternates high-level decisions and low-level rollouts of at
  most ``T`` steps; the return is ``sum gamma^n r_n`` with ``n`` counted from
  **1** over all low-level steps of all legs (``disc *= γ`` before each
  reward), and a leg's last state — where its arrival step was taken — is
  the next decision point (so that step is taken, and discounted, again);
  ``accumulation="reversed"`` gives the pre-``0d9c729`` fold
  ``disc_reward = r + γ·disc_reward``.
- A leg succeeds when its target's goal holds after the arrival step (for
  ``finish``: when the rover stands where the finish leg leads); otherwise
  the episode ends.  It also ends when the decision point does not change.

Deliberate differences: the reference crashes when the visit-only high
level chooses an exit (``KeyError``); here the ``finish`` low level runs.
Its measurement rover gives its exit pseudo-target a measurement bonus; the
``finish`` low level has none.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError
from ..lower import Lowering, compile_ir
from ..model import CompiledModel
from ..solvers.registry import solve
from .structure import Decomposition, derive_structure, low_level_ir, substitute

__all__ = ["ReferenceBiLevel", "EpisodeResult"]


@dataclass
class EpisodeResult:
    reward: float
    compute_seconds: float
    legs: list  # (high-level state, option label)
    steps: list  # (low-level state dict, action name, reward)


def _closure(m: ir.ModelIR, nodes) -> list[int]:
    keep = set()
    for n in nodes:
        keep |= ir.components_read(n)
    return sorted(keep)


class ReferenceBiLevel:
    """The reference's bi-level solver and bookkeeping for a model with ``heuristic`` legs and ``arrive`` conditions.

    Parameters
    ----------
    model_ir:
        The flat model.
    max_iters:
        The iteration cap of both levels' value iteration (the reference's ``max_iters``).
    accumulation:
        ``"current"`` (``disc *= γ; R += disc * r``) or ``"reversed"`` (``R = r + γ R``).
    """

    def __init__(self, model_ir: ir.ModelIR, max_iters: int = 100, accumulation: str = "current"):
        if accumulation not in ("current", "reversed"):
            raise MdpdslError(Diagnostic("E804", f"unknown accumulation '{accumulation}' (use current or reversed)"))
        self.ir = model_ir
        self.max_iters = int(max_iters)
        self.accumulation = accumulation
        self.dec: Decomposition = derive_structure(model_ir)
        h = model_ir.heuristic
        missing = [t.label for t in self.dec.targets if h is None or t.value not in h.legs or t.value not in h.arrive]
        if missing:
            raise MdpdslError(Diagnostic(
                "E703", "the reference bookkeeping needs 'heuristic leg[k]' and 'heuristic arrive[k]' for every target"
                        f" (missing for {', '.join(missing)})", model_ir.spans.get("model"), model_ir.path,
                hint="declare them, e.g. heuristic arrive[k in targets] : x == tx[k] and y == ty[k]"),
                {model_ir.path: model_ir.text})
        self.flat = Lowering(model_ir)
        self.codec = self.flat.codec
        self.hl_model: Optional[CompiledModel] = None
        self.hl_policy = None
        self.lows: dict = {}
        self.solve_seconds = 0.0
        self.timings: dict = {}

    # ---------------------------------------------------------------- the two levels as models
    def high_level_ir(self) -> tuple[ir.ModelIR, list[int]]:
        m, h = self.ir, self.ir.heuristic
        legs = [h.legs[t.value] for t in self.dec.targets] + ([h.finish] if h.finish is not None else [])
        nodes = [v for leg in legs for v in leg.values()] + [h.reward, m.terminal]
        comps = sorted(set(_closure(m, [n for n in nodes if n is not None])) | {c for leg in legs for c in leg}
                       | {m.clock.cid})
        cmap = {c: i for i, c in enumerate(comps)}
        mapping = {c.cid: (ir.Comp(cmap[c.cid], c.ty) if c.cid in cmap else ir.Lit(0, c.ty)) for c in m.components}
        memo: dict = {}
        actions = []
        names = [f"leg[{t.label}]" for t in self.dec.targets] + (["finish"] if h.finish is not None else [])
        for i, (name, leg) in enumerate(zip(names, legs, strict=True)):
            upd = {cmap[c]: substitute(v, mapping, memo) for c, v in leg.items()}
            actions.append(ir.ActionIR(i, name, name, (), (), None, None, [ir.OutcomeIR(ir.Lit(1.0, ir.REAL), upd, None)], None))
        rewards = []
        if h.reward is not None:
            rewards.append(ir.RewardTerm("heuristic", None, "heuristic", (), (), None, substitute(h.reward, mapping, memo),
                                         None, h.spans.get("reward")))
        new_comps = [replace(m.components[c], cid=i) for i, c in enumerate(comps)]
        hir = ir.ModelIR(name=f"{m.name}.reference_high", path=m.path, text=m.text, discount=m.discount,
                         params=dict(m.params), sets=m.sets, tables=m.tables, components=new_comps, actions=actions,
                         rewards=rewards, terminal=substitute(m.terminal, mapping, memo), init_predicate=None, goals={},
                         goal_set=None, heuristic=None, families={}, spans=dict(m.spans))
        return hir, comps

    def low_level_ir(self, k: Optional[int]):
        """Low level ``k`` as the reference builds it: ends one step after ``arrive[k]``."""
        spec = low_level_ir(self.dec, k)
        m = self.ir
        lir = spec.ir
        if k is None:
            return spec, lir
        cmap = {c: i for i, c in enumerate(spec.components)}
        mapping = {c.cid: (ir.Comp(cmap[c.cid], c.ty) if c.cid in cmap else ir.Lit(0, c.ty)) for c in m.components}
        arrive = substitute(m.heuristic.arrive[self.dec.targets[k].value], mapping, {})
        clock = lir.clock
        last = ir.Lit(clock.lo + clock.size - 1, ir.INT)
        actions = []
        for a in lir.actions:
            outs = []
            for o in a.outcomes:
                upd = dict(o.updates)
                upd[clock.cid] = ir.If(arrive, last, upd.get(clock.cid, ir.Comp(clock.cid, ir.INT)), ir.INT)
                outs.append(ir.OutcomeIR(o.prob, upd, o.span))
            actions.append(replace(a, outcomes=outs))
        flat_term = spec.flat_terminal
        ref = replace(lir, name=lir.name + ".reference", actions=actions, terminal=flat_term)
        return spec, ref

    # ---------------------------------------------------------------- solve
    def solve(self) -> float:
        """Solve the high level and every low level once, with the cap; returns seconds.

        ``self.timings`` then holds, per level (``"high"``, the target labels,
        ``"finish"``), the seconds spent building it (``"build"``) and in value
        iteration (``"solve"``, the ``Policy.seconds``).
        """
        t0 = time.perf_counter()
        self.timings = {}
        hir, self.hl_comps = self.high_level_ir()
        self.hl_model = compile_ir(hir, max_states=None)
        self._check_last_layer_terminal(hir)
        t1 = time.perf_counter()
        self.hl_policy = solve(self.hl_model, "gs", max_iter=self.max_iters)
        self.timings["high"] = {"build": t1 - t0, "solve": self.hl_policy.seconds}
        for k in list(range(len(self.dec.targets))) + [None]:
            t1 = time.perf_counter()
            spec, lir = self.low_level_ir(k)
            model = compile_ir(lir, max_states=None)
            t2 = time.perf_counter()
            pol = solve(model, "gs", max_iter=self.max_iters)
            t3 = time.perf_counter()
            # the low level's own dynamics (without the arrival redirect), to judge success
            own = compile_ir(spec.ir, max_states=None) if k is not None else None
            self.lows[k] = (spec, model, pol, own)
            label = self.dec.targets[k].label if k is not None else "finish"
            self.timings[label] = {"build": (t2 - t1) + (time.perf_counter() - t3), "solve": pol.seconds}
        self.solve_seconds = time.perf_counter() - t0
        return self.solve_seconds

    def _check_last_layer_terminal(self, hir):
        m = self.ir
        clock = m.clock
        low = Lowering(m)
        block = low.grid_block(clock.size - 1, clock.size)
        term = np.broadcast_to(block.ev.value(m.terminal) if m.terminal is not None else np.asarray(False), block.shape)
        if not np.all(term):
            raise MdpdslError(Diagnostic("E703", f"the reference bookkeeping needs every state with the last value of "
                                                 f"'{clock.name}' to be terminal", m.spans.get("terminal"), m.path),
                              {m.path: m.text})

    # ---------------------------------------------------------------- episodes

    def episode(self, start, max_steps: Optional[int] = None) -> EpisodeResult:
        """One episode from a flat start state (valuation, text or code), as the reference runs it."""
        if self.hl_model is None:
            self.solve()
        m = self.ir
        code = start if isinstance(start, (int, np.integer)) else int(self.codec.index(
            self.codec.parse(start) if isinstance(start, str) else start, _defaults(self)))
        gamma = m.discount
        T = max_steps or (m.clock.size - 1)
        hl = self.hl_model
        hlc = hl.codec
        hl_digits = self.codec.digits(np.array([code]))[0][self.hl_comps]
        total, disc = 0.0, 1.0
        legs, steps = [], []
        K = len(self.dec.targets)
        comps = m.components
        while True:
            hi = int(hl_digits @ hlc.strides)
            if hl.terminal[hi]:
                break
            a = int(self.hl_policy.actions[hi])
            k = a if a < K else None
            label = self.dec.targets[k].label if k is not None else "finish"
            legs.append((hlc.state(hi), label))
            spec, model, pol, own = self.lows[k]
            # The leg starts from the decision point; components the high level does not keep, and the
            # target's own tracking (the reference's low-level state has none), start at their init value.
            own_tracking = set(self.dec.targets[k].tracking) if k is not None else set()
            ll_digits = np.zeros(len(spec.components), dtype=np.int64)
            for j, cid in enumerate(spec.components):
                if cid in self.hl_comps and cid not in own_tracking:
                    ll_digits[j] = hl_digits[self.hl_comps.index(cid)]
                else:
                    init = comps[cid].init
                    ll_digits[j] = int(init[0]) if init is not None and len(init) else 0
            s = int(ll_digits @ model.codec.strides)
            last, last_a = s, None
            A = model.n_actions
            for _ in range(T):
                if model.terminal[s]:
                    break
                la = int(pol.actions[s])
                r = float(model.R[s, la])
                steps.append((model.codec.state(s), model.action_names[la], r))
                if self.accumulation == "current":
                    disc *= gamma
                    total += disc * r
                else:
                    total = r + gamma * total
                last, last_a = s, la
                row = s * A + la
                s = int(model.P.indices[model.P.indptr[row]])
            new = self._next_decision(k, spec, model, own, last, last_a, hl_digits)
            if new is None or np.array_equal(new, hl_digits):
                break
            hl_digits = new
        return EpisodeResult(total, self.solve_seconds, legs, steps)

    def _next_decision(self, k, spec, model, own, last, last_a, hl_digits):
        """``HLState_from_LLState``: the next decision point after a leg that ended in ``last``."""
        if last_a is None:
            return None
        d = model.codec.digits(last)[0]
        if k is not None:
            row = last * own.n_actions + last_a
            if own.P.indptr[row + 1] == own.P.indptr[row]:
                return None  # the goal already held where the leg's last step was taken: nothing achieved
            nxt = int(own.P.indices[own.P.indptr[row]])
            goal_after = self._goal_mask(k, own)[nxt]
            if not goal_after:
                return None
        else:
            if not self._reached_finish(spec, model, last, hl_digits):
                return None
        new = hl_digits.copy()
        for j, cid in enumerate(spec.components):
            if cid in self.hl_comps:
                new[self.hl_comps.index(cid)] = d[j]
        if k is not None:
            for cid in self.dec.targets[k].tracking:
                if cid in self.hl_comps and self.ir.components[cid].kind == "bool":
                    new[self.hl_comps.index(cid)] = 1
        return new

    def _goal_mask(self, k, own):
        cache = getattr(self, "_goals", None)
        if cache is None:
            cache = self._goals = {}
        if k not in cache:
            spec = low_level_ir(self.dec, k)
            low = Lowering(spec.ir)
            out = np.zeros(own.n_states, dtype=bool)
            for lo, hi in low.block_ranges():
                b = low.grid_block(lo, hi)
                out[b.base[0]:b.base[-1] + 1] = b.flat(b.ev.value(spec.goal), np.bool_)
            cache[k] = out
        return cache[k]

    def _reached_finish(self, spec, model, last, hl_digits) -> bool:
        h = self.ir.heuristic
        if h.finish is None:
            return False
        code = int(np.asarray(hl_digits) @ self.hl_model.codec.strides)
        block = Lowering(self.high_level_ir()[0]).batch_block(self.hl_model.codec.code_of_index(np.array([code])))
        d = model.codec.digits(last)[0]
        clock = self.ir.clock.cid
        for cid, node in h.finish.items():
            if cid == clock or cid not in spec.components:
                continue
            target = int(np.asarray(block.ev.value(substitute(node, {c.cid: ir.Comp(self.hl_comps.index(c.cid), c.ty)
                                                                     if c.cid in self.hl_comps else ir.Lit(0, c.ty)
                                                                     for c in self.ir.components}, {}))).reshape(-1)[0])
            comp = self.ir.components[cid]
            digit = int(comp.digits_of(target))
            if d[spec.components.index(cid)] != digit:
                return False
        return True

    def episodes(self, starts) -> np.ndarray:
        return np.array([self.episode(int(s)).reward for s in starts])


def _defaults(ref):
    return ref.codec.constant_digits(ref.flat.initial_codes())
