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
from .explicit import Choices, label_words, valuation_texts
from .naming import (
    TERMINAL_LABEL,
    action_labels,
    label_names,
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
    - ``.lab``: ``0="init" 1="deadlock" 2="terminal"`` and the model's own
      labels (``3="sampled_all"`` ...), then ``i: l1 l2``; ``deadlock`` is
      declared for PRISM's sake and never used;
    - ``.trew``: ``S C N`` then ``src choice dst r`` per nonzero reward;
    - ``.srew``: ``S N`` then ``i r`` per nonzero reward.

    Only one reward file is written: an ``NAME.srew`` or ``NAME.trew`` of the
    other kind left in ``directory`` by an earlier export is removed, so that
    importing the directory never counts the reward twice.
    """
    if rewards not in ("transition", "state"):
        raise MdpdslError(Diagnostic("E804", f"unknown reward mode '{rewards}'", hint="use 'transition' or 'state'"))
    ch = Choices(model)
    state_r = _state_reward(model) if rewards == "state" else None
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
    man = _manifest(model, "prism", {k: v.name for k, v in files.items()}, {"rewards": rewards})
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
    """The ``.lab`` file: the label declarations, then the labels of each initial or terminal state."""
    init = np.zeros(model.n_states, dtype=bool)
    init[np.asarray(model.init_index, dtype=np.int64)] = True
    term = np.asarray(model.terminal, dtype=bool)
    own = label_words(model)
    number = {name: str(3 + i) for i, name in enumerate(label_names(model))}
    yield f'0="init" 1="deadlock" 2="{TERMINAL_LABEL}"' + "".join(f' {k}="{n}"' for n, k in number.items()) + "\n"
    labelled = init | term | np.array([bool(w) for w in own], dtype=bool)
    for s in np.flatnonzero(labelled).tolist():
        ls = (["0"] if init[s] else []) + (["2"] if term[s] else []) + [number[w] for w in own[s]]
        yield f"{s}: {' '.join(ls)}\n"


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


def _state_reward(model) -> np.ndarray:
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


def _manifest(model, fmt: str, files: dict, extra: Optional[dict] = None) -> dict:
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
        "property": storm_property(model),
        "initial_distribution": "uniform over the states labelled init" if uniform else "see init_prob",
        "initial_states": int(init.size),
        "terminal_convention": f"each terminal state has one zero-reward self-loop choice labelled '{TERMINAL_LABEL}'",
        "variables": dict(zip(variable_names(model), model.codec.names, strict=True)),
        "actions": dict(zip(action_labels(model), model.action_names, strict=True)),
        "files": files,
    }
    if not uniform:
        out["init_prob"] = dict(zip(map(str, init.tolist()), model.init_prob.tolist(), strict=True))
    if extra:
        out.update(extra)
    return out
