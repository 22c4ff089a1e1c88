"""How mdpdsl's names and numbers are written for PRISM and Storm, in every export format.

One place for: identifiers (``visited[1]`` -> ``visited_1``, keywords avoided,
duplicates numbered), the variable names, action labels and reward-structure
names derived from them, the label of terminal states, the text of a number,
and the Storm property that reproduces mdpdsl's discounted optimum.  The
explicit exports (:mod:`.prism`, :mod:`.drn`) and the PRISM-language export
(:mod:`.prism_lang`) all name things through this module, so the files they
write agree with each other.
"""

from __future__ import annotations

import re
from typing import Iterable, Sequence

import numpy as np

from ..values import format_value

__all__ = [
    "TERMINAL_LABEL",
    "REWARD_NAME",
    "PRISM_KEYWORDS",
    "prism_identifier",
    "avoid_keyword",
    "unique_names",
    "checker_names",
    "variable_names",
    "action_labels",
    "reward_names",
    "number_text",
    "number_texts",
    "digit_texts",
    "storm_property",
    "BUILTIN_LABELS",
    "label_names",
]

#: Label of terminal states and of their self-loop choice.
TERMINAL_LABEL = "terminal"

#: Name of the total-reward structure in every format.
REWARD_NAME = "reward"

#: Words PRISM reserves, which cannot name variables or actions.
PRISM_KEYWORDS = frozenset(
    """A bool clock const ctmc C double dtmc E endinit endinvariant endmodule endobservables endplayer
    endrewards endsystem false formula filter func F global G init invariant I int label max mdp min
    module X nondeterministic observable observables of Pmax Pmin P pomdp popt probabilistic prob pta
    rate rewards Rmax Rmin R S stochastic system true U W smg player label""".split()
)


def prism_identifier(name: str) -> str:
    """A PRISM identifier for a component, action or reward name (``visited[a]`` -> ``visited_a``).

    Examples
    --------
    >>> prism_identifier("visited[1]")
    'visited_1'
    >>> prism_identifier("move[up,2]")
    'move_up_2'
    """
    out = re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_")
    if not out or not (out[0].isalpha() or out[0] == "_"):
        out = "v_" + out
    return out


def avoid_keyword(name: str) -> str:
    """``name``, with ``_`` appended if it is one of :data:`PRISM_KEYWORDS`."""
    return name + "_" if name in PRISM_KEYWORDS else name


def unique_names(names: Iterable[str], reserved: Iterable[str] = ()) -> list[str]:
    """``names`` made distinct from each other and from ``reserved`` by numbering repeats (``a``, ``a_2``, ...)."""
    seen = set(reserved)
    out = []
    for n in names:
        cand = n
        k = 2
        while cand in seen:
            cand = f"{n}_{k}"
            k += 1
        seen.add(cand)
        out.append(cand)
    return out


def checker_names(names: Iterable[str], reserved: Iterable[str] = ()) -> list[str]:
    """mdpdsl names as PRISM/Storm identifiers: sanitised, never a keyword, unique, none in ``reserved``."""
    return unique_names([avoid_keyword(prism_identifier(n)) for n in names], reserved)


def variable_names(model) -> list[str]:
    """PRISM/Storm variable names of the state components, in declaration order (made unique)."""
    return checker_names(model.codec.names)


def action_labels(model) -> list[str]:
    """Choice labels of the actions (sanitised, unique, never :data:`TERMINAL_LABEL`)."""
    return checker_names(model.action_names, {TERMINAL_LABEL})


def reward_names(terms: Sequence[str]) -> list[str]:
    """Names of the per-term reward structures (sanitised, unique, never :data:`REWARD_NAME`)."""
    return checker_names(terms, {REWARD_NAME})


def number_text(x: float) -> str:
    """Shortest exact decimal text of a float (ints without a dot).

    Examples
    --------
    >>> number_text(3.0), number_text(0.1), number_text(-0.0)
    ('3', '0.1', '0')
    """
    x = float(x)
    if x == 0:
        return "0"
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def number_texts(values) -> list[str]:
    """:func:`number_text` of every entry of a 1-d array."""
    return [number_text(x) for x in values.tolist()]


def digit_texts(codec) -> list[list[str]]:
    """Per state component, the text of each of its digits: bool -> false/true, enum -> ordinal, range -> value."""
    return [[format_value(v) for v in c.values_of(np.arange(c.size))] for c in codec.components]


def storm_property(model, reward: str = REWARD_NAME) -> str:
    """The Storm property whose value is mdpdsl's discounted optimum.

    Parameters
    ----------
    model:
        The compiled model (its :attr:`~mdpdsl.model.CompiledModel.discount` is used).
    reward:
        Name of the reward structure.

    Returns
    -------
    str
        For example ``R{"reward"}max=? [ Cdiscount=0.95 ]``.
    """
    return f'R{{"{reward}"}}max=? [ Cdiscount={number_text(model.discount)} ]'


#: Labels the exports write themselves; the model's own labels never take these names.
BUILTIN_LABELS = ("init", "deadlock", TERMINAL_LABEL, "goal")


def label_names(model) -> list[str]:
    """Names of the model's labels (:attr:`~mdpdsl.model.CompiledModel.labels`) in every export.

    Sanitised like variables (``sampled[crater]`` -> ``sampled_crater``),
    unique, and never one of :data:`BUILTIN_LABELS`.
    """
    return checker_names(getattr(model, "labels", {}) or {}, BUILTIN_LABELS)
