"""Storm's explicit files: what ``stormpy.build_model_from_explicit`` and ``storm --explicit`` read.

Storm's explicit input is PRISM's explicit format in a dialect of its own
(found by running Storm 2.0's parser on every variant; see
docs/ecosystem.md):

- ``NAME.tra`` starts with the model hint ``mdp`` instead of PRISM's
  ``S C T`` header line, then ``src choice dst prob action`` per transition
  (Storm skips the action column);
- ``NAME.lab`` declares the labels between ``#DECLARATION`` and ``#END``
  and lists ``state label label ...``, instead of ``0="init" ...`` and
  ``state: 0 2``;
- ``NAME.trew`` (``src choice dst reward``) and ``NAME.srew`` (``state
  reward``) have no header line;
- ``NAME.chlab`` (a choice labeling, ``state choice action``, declared like
  ``.lab``) carries the action names;
- **every reward must be non-negative**: Storm's explicit parser rejects a
  negative one ("Expected a positive reward value").  DRN (``--format drn``)
  takes any reward.  With ``reward_shift=True`` the export adds the constant
  ``c = -min R`` to every choice's reward, the terminal self-loops
  included, which adds exactly ``c / (1 - γ)`` to every state's discounted
  value (every run collects ``c`` on every step, forever) and keeps the
  optimal policies; the manifest and the ``.props`` file record the offset.

The files hold one unnamed reward structure, so the property is
``Rmax=? [ Cdiscount=γ ]``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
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
)
from .labels import state_labels
from .naming import TERMINAL_LABEL, action_labels, number_text, number_texts, prism_identifier, storm_property

__all__ = ["export_storm_explicit", "reward_offset"]


def reward_offset(model, rewards: np.ndarray, shift: bool) -> float:
    """The constant added to every reward so that Storm's explicit parser accepts them (0 when none is negative).

    Raises
    ------
    MdpdslError
        ``E801`` when a reward is negative and ``shift`` is false, or when a
        shift is asked for with discount 1 (the offset ``c / (1 - γ)`` would
        be infinite).
    """
    low = float(rewards.min(initial=0.0))
    if low >= 0:
        return 0.0
    if not shift:
        raise MdpdslError(Diagnostic(
            "E801", f"Storm's explicit format takes only non-negative rewards, and this model has rewards down to "
                    f"{number_text(low)}",
            hint="export --format drn (Storm reads any reward from DRN), or add --reward-shift to add "
                 f"{number_text(-low)} to every reward (Storm's values are then mdpdsl's plus "
                 f"{number_text(-low)} / (1 - discount))"))
    if model.discount >= 1:
        raise MdpdslError(Diagnostic(
            "E801", "--reward-shift needs a discount below 1: with discount 1 the shifted values would be infinite",
            hint="export --format drn, which takes negative rewards"))
    return -low


def export_storm_explicit(model, directory: str | os.PathLike, *, rewards: str = "transition",
                          reward_shift: bool = False, basename: Optional[str] = None) -> dict[str, Path]:
    """Write Storm's explicit files (``.tra``, ``.lab``, ``.chlab``, ``.trew`` or ``.srew``, ``.props``, ``.json``).

    Parameters
    ----------
    model:
        The compiled model.
    directory:
        Output directory (created if missing; its parent must exist).
    rewards:
        ``"transition"`` (default, exact for every model) or ``"state"``
        (only when ``R(s, a)`` does not depend on the action).
    reward_shift:
        Add a constant to every reward when some are negative (see the module
        docstring); without it such a model is refused.
    basename:
        File stem (default: the model's name).

    Returns
    -------
    dict
        The written files by kind (``"tra"``, ``"lab"``, ``"chlab"``,
        ``"trew"`` or ``"srew"``, ``"props"``, ``"json"``).

    Raises
    ------
    MdpdslError
        ``E801`` for negative rewards without ``reward_shift`` (or with
        discount 1), or state rewards that depend on the action; ``E804`` for
        an unknown ``rewards`` mode; ``E803`` for file errors.

    Examples
    --------
    Load the files with stormpy::

        m = stormpy.build_model_from_explicit("out/x.tra", "out/x.lab", transition_rewards="out/x.trew",
                                              choice_labeling="out/x.chlab")
    """
    check_reward_mode(rewards)
    ch = Choices(model)
    state_r = state_rewards(model) if rewards == "state" else None
    # Terminal self-loops earn 0, so a shift applies to them too (``ch.reward`` includes them).
    offset = reward_offset(model, ch.reward if state_r is None else state_r, reward_shift)
    d = ensure_directory(directory)
    stem = basename or prism_identifier(model.name)
    files: dict[str, Path] = {}
    files["tra"] = atomic_write_text(d / f"{stem}.tra", _tra_lines(model, ch))
    files["lab"] = atomic_write_text(d / f"{stem}.lab", _lab_lines(model))
    files["chlab"] = atomic_write_text(d / f"{stem}.chlab", _choice_label_lines(model, ch))
    if state_r is None:
        files["trew"] = atomic_write_text(d / f"{stem}.trew", _trew_lines(ch, offset))
    else:
        files["srew"] = atomic_write_text(d / f"{stem}.srew", _srew_lines(state_r + offset))
    remove_other_reward_file(d, stem, rewards)
    prop = storm_property(model, reward=None)
    files["props"] = atomic_write_text(d / f"{stem}.props", _props_lines(model, prop, offset))
    extra = {"rewards": rewards, "reward_shift": offset,
             "value_offset": offset / (1 - model.discount) if offset else 0.0}
    man = manifest(model, "storm-explicit", {k: v.name for k, v in files.items()}, extra, prop=prop)
    files["json"] = atomic_write_text(d / f"{stem}.json", [json.dumps(man, indent=2) + "\n"])
    return files


def _tra_lines(model, ch: Choices):
    """``mdp``, then ``src choice dst prob action`` per transition (no size header: Storm reads the hint there)."""
    yield "mdp\n"
    yield from transition_lines(model, ch)


def _lab_lines(model):
    """``#DECLARATION`` / the labels / ``#END``, then ``state label ...`` for every labelled state."""
    labels = state_labels(model)
    names = [lab.name for lab in labels]
    yield "#DECLARATION\n" + " ".join(names[:1] + ["deadlock"] + names[1:]) + "\n#END\n"
    yield from label_rows(labels, names, sep=" ")


def _choice_label_lines(model, ch: Choices):
    """The choice labeling: every action label declared, then ``state choice label`` per choice."""
    names = action_labels(model)
    used = ch.labels(model)
    declared = names + ([TERMINAL_LABEL] if bool(np.any(ch.action < 0)) else [])
    yield "#DECLARATION\n" + " ".join(declared) + "\n#END\n"
    chunk = 100000
    for lo in range(0, ch.n_choices, chunk):
        rows = zip(ch.state[lo:lo + chunk].tolist(), ch.local[lo:lo + chunk].tolist(), used[lo:lo + chunk], strict=True)
        yield "".join(f"{s} {c} {lab}\n" for s, c, lab in rows)


def _trew_lines(ch: Choices, offset: float):
    """``src choice dst r`` with ``r = R(s, a) + offset`` on every transition whose reward is not 0."""
    yield transition_rewards(ch, offset)[1]


def _srew_lines(state_r: np.ndarray):
    """``state r`` per state whose reward is not 0."""
    nz = np.flatnonzero(state_r != 0)
    yield "".join(f"{s} {r}\n" for s, r in zip(nz.tolist(), number_texts(state_r[nz]), strict=True))


def _props_lines(model, prop: str, offset: float) -> list[str]:
    gamma = number_text(model.discount)
    lines = [f"// mdpdsl's discounted optimum (gamma = {gamma}) on Storm's explicit files (one unnamed reward structure)\n"]
    if offset:
        lines.append(f"// Rewards shifted by +{number_text(offset)}: Storm's values = mdpdsl's + "
                     f"{offset / (1 - model.discount):.12g} (= {number_text(offset)} / (1 - {gamma}))\n")
    lines.append(prop + "\n")
    return lines
