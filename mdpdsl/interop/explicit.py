"""What the explicit formats (PRISM's and Storm's files, DRN) share: choices in export order, valuations, labels, manifests.

Conventions (see :mod:`mdpdsl.interop.export`): only available actions become
choices, in declaration order; every terminal state gets one probability-1
self-loop choice labelled :data:`~.naming.TERMINAL_LABEL` with reward 0.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

from ..errors import Diagnostic, MdpdslError
from .labels import state_labels
from .naming import (
    TERMINAL_LABEL,
    action_labels,
    digit_texts,
    number_texts,
    reward_names,
    storm_property,
    variable_names,
)

__all__ = ["Choices", "valuation_texts", "label_rows", "transition_lines", "transition_rewards", "state_rewards",
           "check_reward_mode", "remove_other_reward_file", "manifest"]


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


def label_rows(labels: Sequence, ids: Sequence, sep: str = ": "):
    """``state<sep>id id ...`` for every state with at least one label (``labels``: :class:`~.labels.StateLabel`)."""
    if not labels:
        return
    stack = np.stack([lab.states for lab in labels], axis=1)
    rows = np.flatnonzero(stack.any(axis=1))
    texts = [str(i) for i in ids]
    chunk = 65536
    for lo in range(0, rows.size, chunk):
        part = rows[lo:lo + chunk]
        has = stack[part]
        yield "".join(f"{s}{sep}{' '.join(t for t, h in zip(texts, row, strict=True) if h)}\n"
                      for s, row in zip(part.tolist(), has.tolist(), strict=True))


def transition_lines(model, ch: "Choices") -> Iterator[str]:
    """``src choice dst prob action`` per transition (PRISM's and Storm's ``.tra`` body), in chunks of 100,000 lines."""
    labels = ch.labels(model)
    src = ch.state[ch.tchoice]
    loc = ch.local[ch.tchoice]
    probs = number_texts(ch.prob)
    buf = io.StringIO()
    rows = zip(src.tolist(), loc.tolist(), ch.dst.tolist(), probs, ch.tchoice.tolist(), strict=True)
    for i, (s, c, t, p, k) in enumerate(rows):
        buf.write(f"{s} {c} {t} {p} {labels[k]}\n")
        if i % 100000 == 99999:
            yield buf.getvalue()
            buf = io.StringIO()
    yield buf.getvalue()


def transition_rewards(ch: "Choices", offset: float = 0.0) -> tuple[int, str]:
    """``src choice dst r`` with ``r = R(s, a) + offset`` on every transition whose reward is not 0, and their number."""
    src = ch.state[ch.tchoice]
    loc = ch.local[ch.tchoice]
    rew = ch.reward[ch.tchoice] + offset
    nz = np.flatnonzero(rew != 0)
    rs = number_texts(rew[nz])
    return nz.size, "".join(f"{s} {c} {t} {r}\n" for s, c, t, r in
                            zip(src[nz].tolist(), loc[nz].tolist(), ch.dst[nz].tolist(), rs, strict=True))


def check_reward_mode(rewards: str) -> None:
    """``E804`` unless ``rewards`` is ``"transition"`` or ``"state"``."""
    if rewards not in ("transition", "state"):
        raise MdpdslError(Diagnostic("E804", f"unknown reward mode '{rewards}'", hint="use 'transition' or 'state'"))


def remove_other_reward_file(directory: Path, stem: str, rewards: str) -> None:
    """Remove a reward file of the other kind (``.srew`` / ``.trew``) that an earlier export left in ``directory``:
    a tool reading the directory would count the reward twice."""
    other = directory / f"{stem}.{'srew' if rewards == 'transition' else 'trew'}"
    if other.is_file():
        other.unlink()


def state_rewards(model) -> np.ndarray:
    """``R(s)`` when the reward of each state is the same for all its available actions (else ``E801``)."""
    mask = np.asarray(model.mask, dtype=bool)
    R = np.asarray(model.R, dtype=np.float64)
    hi = np.where(mask, R, -np.inf).max(axis=1)
    lo = np.where(mask, R, np.inf).min(axis=1)
    has = mask.any(axis=1)
    differs = has & (hi != lo)
    if differs.any():
        s = int(np.flatnonzero(differs)[0])
        raise MdpdslError(Diagnostic(
            "E801", "the reward depends on the action, so it cannot be written as state rewards (.srew)",
            example_state=model.codec.state(s),
            hint="export transition rewards instead (the default, --rewards transition)"))
    return np.where(has, hi, 0.0)


def manifest(model, fmt: str, files: dict, extra: Optional[dict] = None, prop: Optional[str] = None) -> dict:
    """The ``NAME.json`` manifest: what was exported, how mdpdsl's names map to the files', and the property."""
    init = np.asarray(model.init_index, dtype=np.int64)
    uniform = np.allclose(model.init_prob, 1.0 / max(init.size, 1))
    out = {
        "exported_by": "mdpdsl",
        "format": fmt,
        "model": model.name,
        "source": model.source_path,
        "params": {k: (v.item() if hasattr(v, "item") else v) for k, v in model.params.items()},
        "states": model.n_states,
        "discount": model.discount,
        "property": prop or storm_property(model),
        "initial_distribution": "uniform over the states labelled init" if uniform else "see init_prob",
        "initial_states": int(init.size),
        "terminal_convention": f"each terminal state has one zero-reward self-loop choice labelled '{TERMINAL_LABEL}'",
        "variables": dict(zip(variable_names(model), model.codec.names, strict=True)),
        "actions": dict(zip(action_labels(model), model.action_names, strict=True)),
        "labels": {lab.name: lab.source for lab in state_labels(model)},
        "files": files,
    }
    if not uniform:
        out["init_prob"] = dict(zip(map(str, init.tolist()), model.init_prob.tolist(), strict=True))
    if extra:
        out.update(extra)
    return out
