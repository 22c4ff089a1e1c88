"""The ``declared`` fidelity: the model's own ``heuristic`` legs.

``heuristic leg[k in S] : updates`` gives the decision point reached after
choosing target ``k`` (the arrival state, including the clock), and
``heuristic finish : updates`` the one after ``finish``.  ``heuristic
reward : e`` is the reward of a decision point (paid whatever is chosen;
default 0), and ``heuristic discount per_leg`` discounts every leg by one γ
(the reference implementation's choice) instead of γ^duration.  Every
declared leg is offered in every non-terminal state, as in the reference.
"""

from __future__ import annotations

import numpy as np

from ..errors import Diagnostic, MdpdslError
from .highlevel import Transitions, pack_transitions

__all__ = ["expand_declared"]


def _apply(bl, block, codes, updates: dict):
    """Codes after applying ``{cid: node}`` updates to a batch of flat states."""
    ev = block.ev
    delta = np.zeros(codes.size, dtype=np.int64)
    comps = bl.ir.components
    strides = bl.codec.strides
    for cid, node in updates.items():
        c = comps[cid]
        new = np.broadcast_to(np.asarray(ev.value(node)), codes.shape)
        old = block.comp_value(cid)
        dn, do = c.digits_of(new), c.digits_of(old)
        bad = (dn < 0) | (dn >= c.size)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MdpdslError(Diagnostic("E400", f"a heuristic leg sets '{c.name}' to {c.format(new[i])}, outside its domain {c.domain_text()}",
                                         node.span, bl.ir.path, example_state=bl.codec.state(int(codes[i]))),
                              {bl.ir.path: bl.ir.text})
        delta += (dn - do) * int(strides[cid])
    return codes + delta


def expand_declared(bl, codes: np.ndarray, digits: np.ndarray, terminal: np.ndarray) -> Transitions:
    h = bl.ir.heuristic
    K, O = bl.n_targets, bl.n_options
    n = codes.size
    block = bl.flat.batch_block(codes)
    gamma = bl.ir.discount
    live = ~terminal
    if h.reward is not None:
        r = np.broadcast_to(np.asarray(block.ev.value(h.reward), dtype=np.float64), (n,))
    else:
        r = np.zeros(n)
    offered = np.zeros((n, O), dtype=bool)
    reward = np.zeros((n, O))
    duration = np.zeros((n, O))
    rows, succ, weight = [], [], []
    clock = bl.ir.clock
    t_now = bl._clock_of(codes)
    legs = [(k, h.legs[t.value]) for k, t in enumerate(bl.structure.targets)]
    if h.finish is not None:
        legs.append((K, h.finish))
    for o, updates in legs:
        nxt = _apply(bl, block, codes, updates)
        t_next = bl._clock_of(nxt)
        if np.any(live & (t_next <= t_now)):
            i = int(np.flatnonzero(live & (t_next <= t_now))[0])
            raise MdpdslError(Diagnostic("E404", f"a heuristic leg does not advance the clock '{clock.name}'",
                                         h.spans.get("leg" if o < K else "finish"), bl.ir.path,
                                         example_state=bl.codec.state(int(codes[i])),
                                         hint="every leg must move the clock forward (it orders the high-level solve)"),
                              {bl.ir.path: bl.ir.text})
        offered[:, o] = live
        reward[:, o] = np.where(live, r, 0.0)
        steps = (t_next - t_now).astype(np.float64)
        duration[:, o] = np.where(live, steps, 0.0)
        w = np.full(n, gamma) if h.discount_mode == "per_leg" else gamma ** steps
        end_terminal = bl._flat_terminal(bl.codec.digits(nxt))
        keep = live & ~end_terminal
        i = np.flatnonzero(keep)
        rows.append(i * O + o)
        succ.append(nxt[i])
        weight.append(w[i])
    return pack_transitions(n, O, offered, reward, duration, rows, succ, weight, terminal)
