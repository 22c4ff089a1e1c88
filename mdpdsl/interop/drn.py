"""Storm's explicit DRN format: one file with the transitions, the reward models, labels and valuations.

The conventions shared with the other formats are in :mod:`mdpdsl.interop.export`.
"""

from __future__ import annotations

import io
import itertools
import os
from pathlib import Path

import numpy as np

from ..files import atomic_write_text
from .explicit import Choices, valuation_texts
from .labels import state_labels
from .naming import (
    REWARD_NAME,
    TERMINAL_LABEL,
    number_text,
    number_texts,
    storm_property,
)

__all__ = ["export_drn", "export_drn_props"]


def export_drn(model, path: str | os.PathLike) -> Path:
    """Write the model in Storm's DRN format.

    Parameters
    ----------
    model:
        The compiled model.
    path:
        The ``.drn`` file to write (atomically).

    Returns
    -------
    pathlib.Path
        The written file.

    Notes
    -----
    Reward models: ``reward`` (the total ``R(s, a)``) first, then one per
    reward term (``visit_1``, ``hazard``, ...), all as action rewards; state
    rewards are not used.  Labels: those of
    :func:`~mdpdsl.interop.labels.state_labels` (``init``, ``terminal``,
    ``goal``, ``goal_<target>``, the model's own).  DRN declares a label by
    putting it on a state, so a label that holds nowhere (``terminal`` of a
    model without terminal states) is not in the file; the header lists every
    label in a comment.  Each state is followed by a comment line
    ``//[x=1 & y=2 & ...]`` with its valuation (Storm ignores it).  Check the
    discounted optimum with :func:`~mdpdsl.interop.naming.storm_property`::

        R{"reward"}max=? [ Cdiscount=0.95 ]
    """
    ch = Choices(model)
    parts = ch.part_rewards(model)
    reward_names = [REWARD_NAME] + [n for n, _ in parts]
    rew_cols = [number_texts(ch.reward)] + [number_texts(r) for _, r in parts]
    rew_text = ["[" + ", ".join(vals) + "]" for vals in zip(*rew_cols, strict=True)]
    return atomic_write_text(Path(path), itertools.chain([_header(model, ch, reward_names)],
                                                         _state_blocks(model, ch, rew_text)))


def export_drn_props(model, drn_path: str | os.PathLike) -> Path:
    """Write ``NAME.props`` beside a DRN file: the discounted-optimum property and how to load the choice labels."""
    path = Path(drn_path).with_suffix(".props")
    return atomic_write_text(path, [
        f"// mdpdsl's discounted optimum (gamma = {number_text(model.discount)}) on {Path(drn_path).name}\n",
        "// The choice labels (action names) load only with stormpy.io.DirectEncodingParserOptions() with\n",
        "// build_choice_labeling = True (storm: --buildchoicelab); state labels always load.\n",
        storm_property(model) + "\n",
    ])


def _header(model, ch: Choices, reward_names: list[str]) -> str:
    """The comments, the declarations and the sizes before ``@model``."""
    labels = state_labels(model)
    empty = [lab.name for lab in labels if not lab.states.any()]
    return (f"// Exported by mdpdsl from model '{model.name}'"
            + (f" ({model.source_path})" if model.source_path else "") + "\n"
            + f"// Discounted optimum (gamma = {number_text(model.discount)}): {storm_property(model)}\n"
            + f"// Terminal states have one zero-reward self-loop '{TERMINAL_LABEL}'; "
              "the initial distribution is uniform over the init states.\n"
            + "// State labels: " + " ".join(lab.name for lab in labels)
            + (f" (holding in no state, so absent below: {' '.join(empty)})" if empty else "") + "\n"
            + "// Choice labels (the action names) load with DirectEncodingParserOptions().build_choice_labeling = True.\n"
            + "@type: MDP\n@value_type: double\n@parameters\n\n@reward_models\n"
            + " ".join(reward_names) + "\n"
            + f"@nr_states\n{model.n_states}\n@nr_choices\n{ch.n_choices}\n@model\n")


def _state_label_texts(model) -> list[str]:
    """Per state, the text after ``state i``: its labels, each preceded by a space."""
    labels = state_labels(model)
    out = [""] * model.n_states
    for lab in labels:
        for s in np.flatnonzero(lab.states).tolist():
            out[s] += " " + lab.name
    return out


def _state_blocks(model, ch: Choices, rew_text: list[str]):
    """Per state: ``state i labels``, its valuation comment, its choices with their rewards and successors."""
    labels = ch.labels(model)
    probs = number_texts(ch.prob)
    dst = ch.dst.tolist()
    tstart = ch.tstart.tolist()
    S = model.n_states
    state_text = _state_label_texts(model)
    vals = valuation_texts(model, "\t& ", "{n}={v}")
    start = ch.start.tolist()
    buf = io.StringIO()
    for s in range(S):
        buf.write(f"state {s}{state_text[s]}\n//[{vals[s]}]\n")
        for c in range(start[s], start[s + 1]):
            buf.write(f"\taction {labels[c]} {rew_text[c]}\n")
            for k in range(tstart[c], tstart[c + 1]):
                buf.write(f"\t\t{dst[k]} : {probs[k]}\n")
        if s % 20000 == 19999:
            yield buf.getvalue()
            buf = io.StringIO()
    yield buf.getvalue()
