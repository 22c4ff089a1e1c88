"""What the explicit formats (PRISM's files, Storm's DRN) share: the choices in export order, state valuations.

Conventions (see :mod:`mdpdsl.interop.export`): only available actions become
choices, in declaration order; every terminal state gets one probability-1
self-loop choice labelled :data:`~.naming.TERMINAL_LABEL` with reward 0.
"""

from __future__ import annotations

import numpy as np

from ..errors import Diagnostic, MdpdslError
from .naming import (
    TERMINAL_LABEL,
    action_labels,
    digit_texts,
    label_names,
    reward_names,
    variable_names,
)

__all__ = ["Choices", "valuation_texts", "label_words"]


def valuation_texts(model, sep: str, template: str) -> list[str]:
    """One text per state, e.g. ``1,1,true``; ``template`` formats each ``n`` (variable name) and ``v`` (value)."""
    names = variable_names(model)
    texts = digit_texts(model.codec)
    S = model.n_states
    out = []
    chunk = 65536
    for lo in range(0, S, chunk):
        idx = np.arange(lo, min(S, lo + chunk))
        d = model.codec.digits(idx)
        cols = [[texts[j][v] for v in d[:, j]] for j in range(len(names))]
        for row in zip(*cols, strict=True):
            out.append(sep.join(template.format(n=n, v=v) for n, v in zip(names, row, strict=True)))
    return out


def label_words(model) -> list[list[str]]:
    """Per state, the export names of the model's own labels (``model.labels``) that hold there, in declaration order."""
    words: list[list[str]] = [[] for _ in range(model.n_states)]
    for name, states in zip(label_names(model), (getattr(model, "labels", {}) or {}).values(), strict=True):
        for s in np.flatnonzero(np.asarray(states, dtype=bool)).tolist():
            words[s].append(name)
    return words


def _check_choices(model, mask: np.ndarray, terminal: np.ndarray) -> None:
    """Every state has a choice: terminal states none of their own (they get the self-loop), the others some."""
    if np.any(mask[terminal]):
        raise MdpdslError(Diagnostic("E801", "a terminal state has an available action; cannot export"))
    no_action = ~mask.any(axis=1)
    if np.any(no_action & ~terminal):
        s = int(np.flatnonzero(no_action & ~terminal)[0])
        raise MdpdslError(Diagnostic("E403", f"state {model.codec.format(s)} has no available action and is not terminal",
                                     example_state=model.codec.state(s)))


class Choices:
    """The model's choices in export order: per state, its available actions, or the terminal self-loop.

    Attributes
    ----------
    counts, start:
        Choices per state and the first global choice index of each state.
    state, action, local:
        Per choice: its state, its action (``-1`` for a terminal self-loop)
        and its index among its state's choices.
    tstart, tchoice, dst, prob:
        Transitions in choice order (zero probabilities dropped): the first
        transition of each choice, and per transition its choice, successor
        and probability.
    reward:
        Per choice, ``R(s, a)`` (0 on terminal self-loops).
    """

    def __init__(self, model):
        S, A = model.n_states, model.n_actions
        self.model = model
        mask = np.asarray(model.mask, dtype=bool).copy()
        terminal = np.asarray(model.terminal, dtype=bool)
        _check_choices(model, mask, terminal)
        self.n_states = S
        self.n_actions = A
        self.terminal = terminal
        self.counts = np.where(terminal, 1, mask.sum(axis=1)).astype(np.int64)
        self.start = np.concatenate([[0], np.cumsum(self.counts)])
        self.n_choices = int(self.start[-1])
        s_idx, a_idx = np.nonzero(mask)  # row-major: state-major, actions in order
        st = np.concatenate([s_idx, np.flatnonzero(terminal)])
        ac = np.concatenate([a_idx, np.full(int(terminal.sum()), -1)])
        order = np.lexsort((ac, st))
        self.state = st[order]
        self.action = ac[order]
        self.local = np.arange(self.n_choices) - self.start[self.state]
        self._gather_transitions(model.P, A)
        self.reward = np.where(self.action >= 0, model.R[self.state, np.maximum(self.action, 0)], 0.0)

    def _gather_transitions(self, P, A: int) -> None:
        """The CSR rows of the real choices and one probability-1 self-loop per terminal choice, in choice order."""
        rows = np.where(self.action >= 0, self.state * A + np.maximum(self.action, 0), -1)
        lens = np.where(rows >= 0, P.indptr[np.maximum(rows, 0) + 1] - P.indptr[np.maximum(rows, 0)], 1)
        self.tstart = np.concatenate([[0], np.cumsum(lens)])
        n_tr = int(self.tstart[-1])
        self.dst = np.empty(n_tr, dtype=np.int64)
        self.prob = np.empty(n_tr, dtype=np.float64)
        self.tchoice = np.repeat(np.arange(self.n_choices), lens)
        real = rows >= 0
        r = rows[real]
        starts = P.indptr[r].astype(np.int64)
        real_lens = lens[real]
        pos = np.repeat(starts - np.concatenate([[0], np.cumsum(real_lens)[:-1]]), real_lens) + np.arange(int(real_lens.sum()))
        tmask = np.repeat(real, lens)
        self.dst[tmask] = P.indices[pos]
        self.prob[tmask] = P.data[pos]
        self.dst[~tmask] = self.state[~real]
        self.prob[~tmask] = 1.0
        keep = self.prob > 0
        if not np.all(keep):
            self.dst, self.prob, self.tchoice = self.dst[keep], self.prob[keep], self.tchoice[keep]
            counts = np.bincount(self.tchoice, minlength=self.n_choices)
            self.tstart = np.concatenate([[0], np.cumsum(counts)])
        self.n_transitions = int(self.dst.size)

    def labels(self, model) -> list[str]:
        """Per choice, its action label (:data:`~.naming.TERMINAL_LABEL` for the terminal self-loops)."""
        names = action_labels(model) + [TERMINAL_LABEL]
        return [names[a] for a in self.action]  # -1 picks TERMINAL_LABEL

    def part_rewards(self, model) -> list[tuple[str, np.ndarray]]:
        """Per reward term: its structure name and its reward on each choice (0 on terminal self-loops)."""
        out = []
        terms = model.reward_parts.names
        for name, term in zip(reward_names(terms), terms, strict=True):
            full = model.reward_parts[term]
            out.append((name, np.where(self.action >= 0, full[self.state, np.maximum(self.action, 0)], 0.0)))
        return out
