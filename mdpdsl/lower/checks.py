"""The model checks of the lowering: one function per check.

Checks run where the values are, on the compact arrays of a block (see
:mod:`mdpdsl.lower.blocks`), in the order the evaluation meets them.  A check
does nothing when its arrays are clean; otherwise it raises
:class:`~mdpdsl.errors.MdpdslError` for the first state it flags (found by
:func:`~mdpdsl.lower.blocks.first_bad_state`), with that state as the
diagnostic's example.

========  ==========================================================
E400      an update leaves the component's domain
E401      an action's outcome probabilities do not sum to 1
E402      an outcome probability is outside [0, 1]
E403      a non-terminal state has no available action
E404      a ``clock`` component does not strictly increase
E405-407  evaluation faults (division by zero, table index, sqrt, ...)
E408      the initial distribution is empty
E409      discount 1 with a cycle among non-terminal states
E600      too many states (``--max-states``)
========  ==========================================================
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError, Span
from .blocks import Block, first_bad_state

if TYPE_CHECKING:
    from ..evaluate import Evaluator
    from ..model import CompiledModel

__all__ = [
    "PROB_TOLERANCE", "model_error", "check_fault", "check_update_domain", "check_probability_sum",
    "check_probability_range", "check_some_action", "check_clock_increases", "check_initial_support",
    "check_discount_cycles", "check_state_count", "check_reachable_count",
]

#: Outcome probabilities of an action must sum to 1 within this tolerance.
PROB_TOLERANCE = 1e-9


def model_error(mir: ir.ModelIR, code: str, message: str, span: Optional[Span], example: Optional[dict] = None,
                hint: Optional[str] = None, notes: Sequence[str] = ()) -> MdpdslError:
    """The error for a model check (with the model's source, for the caret)."""
    return MdpdslError(Diagnostic(code, message, span, mir.path, hint=hint, example_state=example, notes=tuple(notes)),
                       {mir.path: mir.text})


def check_fault(block: Block, ev: Evaluator, node: Optional[ir.Node], relevant, where: str) -> None:
    """E405-E407: ``node`` divides by zero, indexes out of range, ... where ``relevant`` holds."""
    if node is None or isinstance(node, ir.Lit):
        return
    fault = ev.find_fault(node, relevant)
    if fault is not None:
        raise model_error(block.lowering.ir, fault.code, f"{fault.message} in {where}", fault.node.span or node.span,
                          block.example(fault.mask))


def check_update_domain(block: Block, comp: ir.Component, where: str, value, digits, relevant,
                        span: Optional[Span]) -> None:
    """E400: the update (``value``, its ``digits``) leaves ``comp``'s domain where ``relevant`` holds."""
    bad = block.first_bad(relevant & ((digits < 0) | (digits >= comp.size)), value)
    if bad is None:
        return
    hint = (f"clip the update, e.g. {comp.name}' = min(max(..., {comp.lo}), {comp.lo + comp.size - 1})"
            if comp.kind == "range" else None)
    raise model_error(block.lowering.ir, "E400",
                      f"{where} sets '{comp.name}' to {comp.format(bad.value)}, outside its domain {comp.domain_text()}",
                      span, bad.example, hint=hint)


def check_probability_range(block: Block, outcome: ir.OutcomeIR, where: str, prob, available) -> None:
    """E402: a state-dependent outcome probability is outside [0, 1] (or NaN) where the action is available."""
    if isinstance(outcome.prob, ir.Lit):
        return  # the resolver checked constant probabilities
    bad = block.first_bad(available & ((prob < 0) | (prob > 1) | np.isnan(prob)), prob)
    if bad is not None:
        raise model_error(block.lowering.ir, "E402", f"the probability of {where} is {float(bad.value):g}, outside [0, 1]",
                          outcome.prob.span or outcome.span, bad.example)


def check_probability_sum(block: Block, action: ir.ActionIR, total, available) -> None:
    """E401: the outcome probabilities of ``action`` (their sum ``total``) are not 1 where it is available."""
    if len(action.outcomes) <= 1 and all(isinstance(o.prob, ir.Lit) for o in action.outcomes):
        return  # one constant outcome: the resolver checked it
    bad = block.first_bad(available & (np.abs(total - 1.0) > PROB_TOLERANCE), total)
    if bad is None:
        return
    span = action.outcomes[0].span.merge(action.outcomes[-1].span) if action.outcomes else action.span
    raise model_error(block.lowering.ir, "E401", f"the probabilities of action '{action.name}' sum to {float(bad.value):.12g}, not 1",
                      span, bad.example,
                      hint=f"outcome probabilities must sum to 1 (tolerance {PROB_TOLERANCE:g}) wherever the action is available")


def check_clock_increases(block: Block, where: str, outcome: ir.OutcomeIR, new_clock, relevant) -> None:
    """E404: the clock's new value (``None``: not updated) is not above the old one where ``relevant`` holds."""
    clock = block.lowering.ir.clock
    old = block.comp_value(clock.cid)
    new = old if new_clock is None else new_clock
    bad = block.first_bad(relevant & ~(new > old))
    if bad is None:
        return
    kept = "keeps it" if new_clock is None else "does not increase it"
    raise model_error(block.lowering.ir, "E404", f"'{clock.name}' is declared clock, but {where} {kept}", outcome.span,
                      bad.example,
                      hint=f"a clock must strictly increase on every transition out of a non-terminal state "
                           f"(e.g. {clock.name}' = {clock.name} + 1), or drop 'clock'")


def check_some_action(block: Block, nonterminal, any_available) -> None:
    """E403: a non-terminal state has no available action."""
    bad = block.first_bad(nonterminal & ~any_available)
    if bad is None:
        return
    mir = block.lowering.ir
    span = mir.spans.get("terminal") or (mir.actions[0].span if mir.actions else None)
    guarded = [f"'{a.name}' (line {(a.guard_span or a.span).line})" for a in mir.actions]
    more = f" and {len(guarded) - 5} more" if len(guarded) > 5 else ""
    raise model_error(mir, "E403", "a non-terminal state has no available action", span, bad.example,
                      notes=(f"the guard of every action is false here: {', '.join(guarded[:5])}{more}",),
                      hint="make the state terminal (terminal when ...) or give it an action whose guard holds")


def check_initial_support(mir: ir.ModelIR, codes: np.ndarray) -> None:
    """E408: no state satisfies every init (``codes`` is the initial support)."""
    if codes.size == 0:
        raise model_error(mir, "E408", "the initial distribution is empty: no state satisfies every init",
                          mir.spans.get("init") or mir.spans.get("model"),
                          hint="check the components' init values against the init condition")


def check_discount_cycles(mir: ir.ModelIR, model: CompiledModel) -> None:
    """E409: with discount 1 and no clock, non-terminal states must not cycle (every run must end)."""
    if mir.discount < 1.0 or mir.clock is not None:
        return
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    S, A = model.n_states, model.n_actions
    G = model.P.tocoo()
    src = G.row // A
    keep = ~model.terminal[src] & ~model.terminal[G.col] if model.terminal.any() else np.ones(G.nnz, dtype=bool)
    adj = sp.csr_array((np.ones(int(keep.sum())), (src[keep], G.col[keep])), shape=(S, S))
    ncomp, labels = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=ncomp)
    loops = adj.diagonal() > 0
    bad = first_bad_state((sizes[labels] > 1) | loops, (S,), model.codec.state)
    if bad is not None:
        raise model_error(mir, "E409", "discount 1 needs every run to end, but non-terminal states can cycle",
                          mir.spans.get("discount"), bad.example,
                          hint="use a discount below 1, add a clock, or make the cycle's states terminal")


def check_state_count(mir: ir.ModelIR, n_states: int, largest: Sequence[tuple[str, int]], max_states: Optional[int]) -> None:
    """E600: a full build would have more than ``max_states`` states (``largest``: families and their factors)."""
    if max_states is None or n_states <= max_states:
        return
    parts = ", ".join(f"{name} ({n:,})" for name, n in largest[:4])
    raise model_error(mir, "E600", f"the model has {n_states:,} states, more than --max-states {max_states:,}",
                      mir.spans.get("model"), notes=(f"largest components: {parts}",),
                      hint="raise --max-states, build --reachable, use a streaming backend (--backend backward) or --bilevel")


def check_reachable_count(mir: ir.ModelIR, n_reachable: int, max_states: Optional[int]) -> None:
    """E600: a reachable-only build found more than ``max_states`` states."""
    if max_states is not None and n_reachable > max_states:
        raise model_error(mir, "E600", f"more than {max_states:,} states are reachable (--max-states)", mir.spans.get("model"),
                          hint="raise --max-states, or use --bilevel")
