"""PRISM's explicit files: ``.tra``, ``.sta``, ``.lab``, ``.trew`` or ``.srew``, ``.props`` and a JSON manifest.

The conventions shared with the other formats are in :mod:`mdpdsl.interop.export`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional

import numpy as np

from ..files import atomic_write_text, ensure_directory
from .explicit import (
    Choices,
    check_reward_mode,
    label_rows,
    manifest,
    remove_other_reward_file,
    state_rewards,
    transition_lines,
    transition_rewards,
    valuation_texts,
)
from .labels import state_labels
from .naming import (
    number_text,
    number_texts,
    prism_identifier,
    storm_property,
    variable_names,
)

__all__ = ["export_prism"]


def export_prism(model, directory: str | os.PathLike, *, rewards: str = "transition",
                 basename: Optional[str] = None) -> dict[str, Path]:
    """Write PRISM explicit files (``.tra``, ``.sta``, ``.lab``, ``.trew`` or ``.srew``, ``.props``).

    Parameters
    ----------
    model:
        The compiled model.
    directory:
        Output directory (created if missing; its parent must exist).
    rewards:
        ``"transition"`` (default): write ``NAME.trew`` with ``r(s, a, s') =
        R(s, a)``, exact for every model.  ``"state"``: write ``NAME.srew``,
        allowed only when ``R(s, a)`` is the same for every available action
        of each state.
    basename:
        File stem (default: the model's name).

    Returns
    -------
    dict
        The written files by kind (``"tra"``, ``"sta"``, ``"lab"``, ``"trew"``
        or ``"srew"``, ``"props"``, ``"json"``).

    Raises
    ------
    MdpdslError
        ``E804`` for an unknown ``rewards`` mode, ``E801`` when
        ``rewards="state"`` but the reward depends on the action, ``E803``
        when the directory cannot be written.

    Notes
    -----
    File layouts (PRISM manual, "Explicit Model Files"):

    - ``.tra``: ``S C T`` then ``src choice dst prob action`` per transition;
    - ``.sta``: ``(v1,...,vn)`` then ``i:(x1,...,xn)`` per state;
    - ``.lab``: ``0="init" 1="deadlock" 2="terminal" ...`` then ``i: l1 l2``;
      ``deadlock`` is declared for PRISM's sake and never used; the labels
      are those of :func:`~mdpdsl.interop.labels.state_labels` (``goal``,
      ``goal_<target>`` and the model's own after ``terminal``);
    - ``.trew``: ``S C N`` then ``src choice dst r`` per nonzero reward;
    - ``.srew``: ``S N`` then ``i r`` per nonzero reward.

    Only one reward file is written: an ``NAME.srew`` or ``NAME.trew`` of the
    other kind left in ``directory`` by an earlier export is removed, so that
    importing the directory never counts the reward twice.
    """
    check_reward_mode(rewards)
    ch = Choices(model)
    state_r = state_rewards(model) if rewards == "state" else None
    d = ensure_directory(directory)
    stem = basename or prism_identifier(model.name)
    files: dict[str, Path] = {}
    files["tra"] = atomic_write_text(d / f"{stem}.tra", _tra_lines(model, ch))
    names = variable_names(model)
    vals = valuation_texts(model, ",", "{v}")
    files["sta"] = atomic_write_text(d / f"{stem}.sta", ["(" + ",".join(names) + ")\n"] +
                                     [f"{i}:({v})\n" for i, v in enumerate(vals)])
    files["lab"] = atomic_write_text(d / f"{stem}.lab", _lab_lines(model))
    if state_r is None:
        files["trew"] = atomic_write_text(d / f"{stem}.trew", _trew_lines(model, ch))
    else:
        nz = np.flatnonzero(state_r != 0)
        files["srew"] = atomic_write_text(d / f"{stem}.srew", [f"{model.n_states} {nz.size}\n"] +
                                          [f"{s} {r}\n" for s, r in zip(nz.tolist(), number_texts(state_r[nz]), strict=True)])
    remove_other_reward_file(d, stem, rewards)
    files["props"] = atomic_write_text(d / f"{stem}.props", [
        f"// mdpdsl's discounted optimum (gamma = {number_text(model.discount)}); Storm syntax, PRISM has no discount operator\n",
        storm_property(model) + "\n",
    ])
    man = manifest(model, "prism", {k: v.name for k, v in files.items()}, {"rewards": rewards})
    files["json"] = atomic_write_text(d / f"{stem}.json", [json.dumps(man, indent=2) + "\n"])
    return files


def _tra_lines(model, ch: Choices):
    """The ``.tra`` file in chunks: header, then ``src choice dst prob action`` per transition."""
    yield f"{model.n_states} {ch.n_choices} {ch.n_transitions}\n"
    yield from transition_lines(model, ch)


def _lab_lines(model):
    """The ``.lab`` file: every label declared (``deadlock`` too, for PRISM's sake), then each state's labels."""
    labels = state_labels(model)
    names = [lab.name for lab in labels[:1]] + ["deadlock"] + [lab.name for lab in labels[1:]]
    ids = [0] + list(range(2, len(labels) + 1))  # ids of the labels in ``labels`` order (1 is deadlock)
    yield " ".join(f'{i}="{n}"' for i, n in enumerate(names)) + "\n"
    yield from label_rows(labels, ids)


def _trew_lines(model, ch: Choices):
    """The ``.trew`` file: ``r(s, a, s') = R(s, a)`` on every transition with a nonzero reward."""
    n, body = transition_rewards(ch)
    yield f"{model.n_states} {ch.n_choices} {n}\n"
    yield body
