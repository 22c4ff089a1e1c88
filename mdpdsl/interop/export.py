"""Export a :class:`~mdpdsl.model.CompiledModel` for cross-checking with probabilistic model checkers.

Three formats are written:

``prism`` (:func:`~mdpdsl.interop.prism.export_prism`)
    PRISM's explicit files: ``NAME.tra`` (transitions), ``NAME.sta`` (state
    valuations), ``NAME.lab`` (labels), and the reward as ``NAME.trew``
    (transition rewards, the default) or ``NAME.srew`` (state rewards, only
    when the reward does not depend on the action), plus ``NAME.props`` with
    the property that reproduces mdpdsl's optimum.
``drn`` (:func:`~mdpdsl.interop.drn.export_drn`)
    Storm's explicit *DRN* format: one file with the transitions, the total
    reward and one reward model per reward term as *action* rewards, the
    labels and (as comments) the state valuations.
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
from .drn import export_drn
from .naming import prism_identifier
from .prism import export_prism
from .prism_lang import export_prism_lang

__all__ = ["FORMATS", "export"]

#: The formats :func:`export` accepts.
FORMATS = ("prism", "drn", "prism-lang")


def export(model, fmt: str, output: str | os.PathLike, **options) -> dict[str, Path]:
    """Export ``model`` in ``fmt`` (one of :data:`FORMATS`) to ``output``.

    Parameters
    ----------
    model:
        The compiled model.
    fmt:
        ``"prism"`` (``output`` is a directory), ``"drn"`` or ``"prism-lang"``
        (``output`` is a directory, or a file path ending in ``.drn`` /
        ``.prism``).
    output:
        Where to write.
    **options:
        ``rewards=`` for ``"prism"`` (see :func:`~mdpdsl.interop.prism.export_prism`).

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
    if fmt == "prism":
        bad = set(options) - {"rewards"}
        if bad:
            raise MdpdslError(Diagnostic("E804", f"option {sorted(bad)[0]} does not apply to --format prism"))
        return export_prism(model, out, **options)
    if options.get("rewards") not in (None, "transition"):
        raise MdpdslError(Diagnostic("E804", f"--rewards {options['rewards']} only applies to --format prism"))
    if fmt == "drn":
        target = out if out.suffix == ".drn" else ensure_directory(out) / f"{stem}.drn"
        return {"drn": export_drn(model, target)}
    if fmt == "prism-lang":
        target = out if out.suffix in (".prism", ".nm") else ensure_directory(out) / f"{stem}.prism"
        return export_prism_lang(model, target)
    raise MdpdslError(Diagnostic("E804", f"unknown export format '{fmt}'", hint="use one of " + ", ".join(FORMATS)))
