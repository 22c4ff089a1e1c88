"""The state labels every export writes: ``init``, ``terminal``, ``goal``, ``goal_<target>`` and the model's own labels.

One list, the same for every format (PRISM's explicit files, Storm's explicit
files, DRN, the PRISM language):

``init``
    The initial support (mdpdsl's initial distribution is uniform over it,
    unless ``init_prob`` says otherwise).
``terminal``
    The terminal states.  Always written, also when the model has none (then
    it holds nowhere), so ``Pmax=? [F "terminal"]`` has a meaning for every
    exported model.
``goal`` and ``goal_<target>``
    Only for a model that declares goals (``goal[k in targets] : ...``):
    ``goal_<target>`` where that target's goal holds, ``goal`` where every
    target's goal holds.  They are evaluated from the model's IR, so a model
    loaded from ``.npz`` has none.
the model's ``label`` declarations
    Every entry of :attr:`CompiledModel.labels`, in declaration order (a
    family member ``sampled[crater]`` is one entry).

Names are sanitised for the checkers by :func:`~.naming.label_names`
(``sampled[crater]`` -> ``sampled_crater``); the JSON manifests map them back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import ir
from .naming import GOAL_LABEL, INIT_LABEL, TERMINAL_LABEL, goal_label, label_names

__all__ = ["StateLabel", "state_labels", "declared_labels", "declared_label_nodes"]

#: States evaluated per chunk when a goal is computed over a large model.
_CHUNK = 1 << 18


@dataclass(frozen=True)
class StateLabel:
    """One state label of an export.

    Attributes
    ----------
    name:
        The label as the checkers see it (sanitised, unique).
    source:
        The mdpdsl name it comes from (``init``, ``goal[a]``, ``sampled[crater]``).
    states:
        ``(n_states,)`` boolean array: where the label holds.
    node:
        The IR condition, when there is one (the PRISM-language export writes
        it as ``label "name" = ...;``); ``None`` for ``init`` and for labels
        the IR does not describe.
    """

    name: str
    source: str
    states: np.ndarray
    node: Optional[ir.Node] = None


def declared_labels(model) -> dict[str, np.ndarray]:
    """The model's own labels (``label`` declarations): name -> ``(n_states,)`` boolean array.

    This is the one place the exporters read :attr:`CompiledModel.labels`
    (empty for a model without labels, or one loaded from an ``.npz`` written
    before labels existed).
    """
    out = {}
    for name, states in model.labels.items():
        arr = np.asarray(states, dtype=bool)
        if arr.shape != (model.n_states,):
            raise ValueError(f"label {name!r} has shape {arr.shape}, expected ({model.n_states},)")
        out[str(name)] = arr
    return out


def declared_label_nodes(mir) -> dict[str, ir.Node]:
    """The IR conditions of the model's ``label`` declarations, by label name (empty without an IR)."""
    if mir is None:
        return {}
    return {str(lab.name): lab.node for lab in mir.labels}


def state_labels(model) -> list[StateLabel]:
    """Every label an export writes, in order: ``init``, ``terminal``, ``goal``, ``goal_<target>``..., the model's own.

    Parameters
    ----------
    model:
        The compiled model.

    Returns
    -------
    list of StateLabel
    """
    S = model.n_states
    init = np.zeros(S, dtype=bool)
    init[np.asarray(model.init_index, dtype=np.int64)] = True
    mir = model.ir  # None for a model loaded from .npz: no goals, no label conditions
    out = [(INIT_LABEL, INIT_LABEL, init, None),
           (TERMINAL_LABEL, TERMINAL_LABEL, np.asarray(model.terminal, dtype=bool).copy(),
            mir.terminal if mir is not None else None)]
    out += _goal_labels(model, mir)
    fixed = [name for name, *_ in out]
    own = declared_labels(model)
    nodes = declared_label_nodes(mir)
    names = label_names(list(own), reserved=fixed)
    labels = [StateLabel(name, source, states, node) for name, source, states, node in out]
    labels += [StateLabel(n, src, states, nodes.get(src)) for n, (src, states) in zip(names, own.items(), strict=True)]
    return labels


def _goal_labels(model, mir) -> list[tuple]:
    """``goal`` and one ``goal_<target>`` per target, from the IR's declared goals (none without goals or IR)."""
    if mir is None or not mir.goals:
        return []
    fs = mir.sets.get(mir.goal_set) if mir.goal_set else None
    targets = list(mir.goals)
    per = _evaluate(model, mir, [mir.goals[v] for v in targets])
    every = np.logical_and.reduce(per) if per else np.zeros(model.n_states, dtype=bool)
    conj = mir.goals[targets[0]] if len(targets) == 1 else ir.And(tuple(mir.goals[v] for v in targets))
    out = [(GOAL_LABEL, GOAL_LABEL, every, conj)]
    for v, states in zip(targets, per, strict=True):
        text = fs.label(v) if fs is not None else str(v)
        out.append((goal_label(text), f"goal[{text}]", states, mir.goals[v]))
    return out


def _evaluate(model, mir, nodes: list) -> list[np.ndarray]:
    """Boolean IR conditions over every state of ``model`` (vectorised, in chunks of states)."""
    from ..evaluate import Evaluator

    codec = model.codec
    by_name = {c.name: c for c in mir.components}
    comps = [by_name[name] for name in codec.names]  # codec position -> IR component
    position = {c.cid: j for j, c in enumerate(comps)}
    S = model.n_states
    out = [np.zeros(S, dtype=bool) for _ in nodes]
    for lo in range(0, S, _CHUNK):
        idx = np.arange(lo, min(S, lo + _CHUNK), dtype=np.int64)
        digits = codec.digits(idx)

        def comp_value(cid, digits=digits):
            return comps[position[cid]].values_of(digits[:, position[cid]])

        ev = Evaluator(mir.tables, comp_value)
        for arr, node in zip(out, nodes, strict=True):
            arr[lo:lo + idx.size] = np.broadcast_to(np.asarray(ev.value(node), dtype=bool), idx.shape)
    return out
