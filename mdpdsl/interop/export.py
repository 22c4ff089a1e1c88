"""Export a :class:`~mdpdsl.model.CompiledModel` for cross-checking with probabilistic model checkers.

Four formats are written:

``prism`` (:func:`~mdpdsl.interop.prism.export_prism`)
    PRISM's explicit files: ``NAME.tra`` (transitions), ``NAME.sta`` (state
    valuations), ``NAME.lab`` (labels), and the reward as ``NAME.trew``
    (transition rewards, the default) or ``NAME.srew`` (state rewards, only
    when the reward does not depend on the action), plus ``NAME.props`` with
    the property that reproduces mdpdsl's optimum.
``storm-explicit`` (:func:`~mdpdsl.interop.storm_explicit.export_storm_explicit`)
    The same files in the dialect Storm's explicit parser reads (model hint,
    ``#DECLARATION`` labels, no header lines, a choice-labeling file);
    Storm's parser takes only non-negative rewards (``reward_shift``).
``drn`` (:func:`~mdpdsl.interop.drn.export_drn`)
    Storm's explicit *DRN* format: one file with the transitions, the total
    reward and one reward model per reward term as *action* rewards, the
    labels and (as comments) the state valuations; ``NAME.props`` beside it.
``prism-lang`` (:func:`~mdpdsl.interop.prism_lang.export_prism_lang`)
    A PRISM-language ``mdp`` module built from the model's IR.

Conventions shared by every format
----------------------------------
Names
    Identifiers, labels, reward-structure names and numbers are written by
    :mod:`mdpdsl.interop.naming`, the same for every format.
States
    State ``i`` of the file is state ``i`` of the compiled model (the same
    numbering as :attr:`CompiledModel.codec`).  ``.sta`` and the DRN comments
    give each state's valuation; family members such as ``visited[1]`` are
    named ``visited_1`` (PRISM identifiers cannot contain brackets) and enum
    values are written as their 0-based ordinals.
Choices
    Only *available* actions become choices, in declaration order, and each
    choice carries its action's name (``move[up]`` becomes ``move_up``).
Labels
    ``init``, ``terminal`` (always, empty if the model has no terminal
    state), ``goal`` and ``goal_<target>`` for a model that declares goals,
    and the model's own labels: :mod:`mdpdsl.interop.labels`.
Terminal states
    mdpdsl's terminal states have no actions and value 0.  PRISM and Storm
    treat a state without choices as a *deadlock* (PRISM silently adds a
    self-loop; mdpdsl's language forbids non-terminal deadlocks, error
    ``E403``), so the export makes the convention explicit: every terminal
    state gets exactly one choice, a probability-1 self-loop labelled
    ``terminal`` with reward 0, and the state label ``terminal``.  Its
    discounted value is therefore 0, as in mdpdsl.
Rewards
    mdpdsl's rewards are state-action rewards ``R(s, a)``.  A transition
    reward ``r(s, a, s') = R(s, a)`` on every successor ``s'`` has the same
    expectation, so ``.trew`` and DRN action rewards are exact.
Initial states
    PRISM and Storm have a *set* of initial states (label ``init``); mdpdsl's
    initial distribution is uniform over that set.  The expected optimum
    from the initial distribution is the mean of the checker's values over the
    ``init`` states.
Discount
    Neither explicit format stores a discount.  The discounted optimum that
    mdpdsl computes, ``V(s) = max_a R(s,a) + γ Σ P(s'|s,a) V(s')``, is
    Storm's discounted cumulative reward::

        R{"reward"}max=? [ Cdiscount=γ ]

    (see :func:`~mdpdsl.interop.naming.storm_property`), in which the reward of step ``k`` counts
    ``γ^k``.  PRISM itself has no discounted-reward operator; its files are
    still useful for structure and undiscounted checks.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import Diagnostic, MdpdslError
from ..files import ensure_directory
from .drn import export_drn, export_drn_props
from .naming import prism_identifier
from .prism import export_prism
from .prism_lang import export_prism_lang
from .storm_explicit import export_storm_explicit

__all__ = ["FORMATS", "export"]

#: The formats :func:`export` accepts.
FORMATS = ("prism", "storm-explicit", "drn", "prism-lang")


def export(model, fmt: str, output: str | os.PathLike, **options) -> dict[str, Path]:
    """Export ``model`` in ``fmt`` (one of :data:`FORMATS`) to ``output``.

    Parameters
    ----------
    model:
        The compiled model.
    fmt:
        ``"prism"`` or ``"storm-explicit"`` (``output`` is a directory),
        ``"drn"`` or ``"prism-lang"`` (``output`` is a directory, or a file
        path ending in ``.drn`` / ``.prism``; its directory is created if
        missing, inside an existing parent).
    output:
        Where to write.
    **options:
        ``rewards=`` for ``"prism"`` and ``"storm-explicit"`` (see
        :func:`~mdpdsl.interop.prism.export_prism`), ``reward_shift=`` for
        ``"storm-explicit"`` (see
        :func:`~mdpdsl.interop.storm_explicit.export_storm_explicit`).

    Returns
    -------
    dict
        The written files by kind.

    Raises
    ------
    MdpdslError
        ``E804`` for an unknown format or option, ``E801`` when the model
        cannot be expressed in the format, ``E803`` for file errors.
    """
    out = Path(output)
    stem = prism_identifier(model.name)
    allowed = _OPTIONS.get(fmt)
    if allowed is None:
        raise MdpdslError(Diagnostic("E804", f"unknown export format '{fmt}'", hint="use one of " + ", ".join(FORMATS)))
    # The defaults (transition rewards, no shift) are what every format does anyway.
    given = {k for k, v in options.items() if v not in (None, False) and not (k == "rewards" and v == "transition")}
    bad = sorted(given - allowed)
    if bad:
        flag = "--" + bad[0].replace("_", "-")
        where = " and ".join(f"--format {f}" for f, opts in _OPTIONS.items() if bad[0] in opts)
        raise MdpdslError(Diagnostic("E804", f"{flag} does not apply to --format {fmt}"
                                             + (f" (only to {where})" if where else "")))
    options = {k: v for k, v in options.items() if k in allowed and v is not None}
    if fmt == "prism":
        return export_prism(model, out, **options)
    if fmt == "storm-explicit":
        return export_storm_explicit(model, out, **options)
    if fmt == "drn":
        target = _file_target(out, ".drn", stem, (".drn",))
        return {"drn": export_drn(model, target), "props": export_drn_props(model, target)}
    target = _file_target(out, ".prism", stem, (".prism", ".nm"))
    return export_prism_lang(model, target)


#: The options each format takes.
_OPTIONS = {"prism": {"rewards"}, "storm-explicit": {"rewards", "reward_shift"}, "drn": set(), "prism-lang": set()}


def _file_target(out: Path, suffix: str, stem: str, suffixes: tuple) -> Path:
    """``out`` itself when it names a file of the format (its directory created if missing), else ``out/STEM.suffix``."""
    if out.suffix in suffixes:
        ensure_directory(out.parent)
        return out
    return ensure_directory(out) / f"{stem}{suffix}"
