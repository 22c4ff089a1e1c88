"""PRISM's explicit files: ``.tra``, ``.sta``, ``.lab``, ``.trew`` or ``.srew``, ``.props`` and a JSON manifest.

The conventions shared with the other formats are in :mod:`mdpdsl.interop.export`.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write_text, ensure_directory
from .explicit import Choices, label_rows, manifest, state_rewards, valuation_texts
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
    if rewards not in ("transition", "state"):
        raise MdpdslError(Diagnostic("E804", f"unknown reward mode '{rewards}'", hint="use 'transition' or 'state'"))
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
    # A reward file of the other kind left by an earlier export would be imported twice.
    stale = d / f"{stem}.{'srew' if rewards == 'transition' else 'trew'}"
    if stale.is_file():
        stale.unlink()
    files["props"] = atomic_write_text(d / f"{stem}.props", [
        f"// mdpdsl's discounted optimum (gamma = {number_text(model.discount)}); Storm syntax, PRISM has no discount operator\n",
        storm_property(model) + "\n",
    ])
    man = manifest(model, "prism", {k: v.name for k, v in files.items()}, {"rewards": rewards})
    files["json"] = atomic_write_text(d / f"{stem}.json", [json.dumps(man, indent=2) + "\n"])
    return files


def _tra_lines(model, ch: Choices):
    """The ``.tra`` file in chunks: header, then ``src choice dst prob action`` per transition."""
    labels = ch.labels(model)
    src = ch.state[ch.tchoice]
    loc = ch.local[ch.tchoice]
    lab = [labels[c] for c in ch.tchoice.tolist()]
    yield f"{model.n_states} {ch.n_choices} {ch.n_transitions}\n"
    buf = io.StringIO()
    probs = number_texts(ch.prob)
    rows = zip(src.tolist(), loc.tolist(), ch.dst.tolist(), probs, lab, strict=True)
    for i, (s, c, t, p, a) in enumerate(rows):
        buf.write(f"{s} {c} {t} {p} {a}\n")
        if i % 100000 == 99999:
            yield buf.getvalue()
            buf = io.StringIO()
    yield buf.getvalue()


def _lab_lines(model):
    """The ``.lab`` file: every label declared (``deadlock`` too, for PRISM's sake), then each state's labels."""
    labels = state_labels(model)
    names = [lab.name for lab in labels[:1]] + ["deadlock"] + [lab.name for lab in labels[1:]]
    ids = [0] + list(range(2, len(labels) + 1))  # ids of the labels in ``labels`` order (1 is deadlock)
    yield " ".join(f'{i}="{n}"' for i, n in enumerate(names)) + "\n"
    yield from label_rows(labels, ids)


def _trew_lines(model, ch: Choices):
    """The ``.trew`` file: ``r(s, a, s') = R(s, a)`` on every transition with a nonzero reward."""
    src = ch.state[ch.tchoice]
    loc = ch.local[ch.tchoice]
    rew = ch.reward[ch.tchoice]
    nz = np.flatnonzero(rew != 0)
    yield f"{model.n_states} {ch.n_choices} {nz.size}\n"
    rs = number_texts(rew[nz])
    yield "".join(f"{s} {c} {t} {r}\n" for s, c, t, r in
                  zip(src[nz].tolist(), loc[nz].tolist(), ch.dst[nz].tolist(), rs, strict=True))
