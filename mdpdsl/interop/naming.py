"""How mdpdsl's names and numbers are written for PRISM and Storm, in every export format.

One place for: identifiers (``visited[1]`` -> ``visited_1``, keywords avoided,
duplicates numbered), the variable names, action labels, reward-structure
names and state-label names derived from them (``init``, ``terminal``,
``goal``, ``goal_<target>``, the model's own labels), the text of a number,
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
    "INIT_LABEL",
    "GOAL_LABEL",
    "BUILTIN_LABELS",
    "REWARD_NAME",
    "PRISM_KEYWORDS",
    "prism_identifier",
    "avoid_keyword",
    "unique_names",
    "checker_names",
    "variable_names",
    "action_labels",
    "reward_names",
    "label_names",
    "goal_label",
    "number_text",
    "number_texts",
    "digit_texts",
    "storm_property",
]

#: Label of terminal states and of their self-loop choice.
TERMINAL_LABEL = "terminal"

#: Label of the initial support (PRISM's and Storm's built-in name).
INIT_LABEL = "init"

#: Label of the states where every target's goal holds (per target: :func:`goal_label`).
GOAL_LABEL = "goal"

#: Labels PRISM and Storm define themselves; a model's own label never takes these names.
BUILTIN_LABELS = frozenset({INIT_LABEL, "deadlock"})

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


def goal_label(target: str) -> str:
    """The label of one target's goal: ``goal_`` and the target's sanitised name (``goal[a]`` -> ``goal_a``)."""
    return f"{GOAL_LABEL}_{prism_identifier(target)}"


def label_names(names: Sequence[str], reserved: Iterable[str] = ()) -> list[str]:
    """Checker names of the model's own state labels (``sampled[crater]`` -> ``sampled_crater``).

    Sanitised like every identifier, made unique, and never one of ``reserved``
    (the labels written before them: ``init``, ``terminal``, ``goal``...) or
    :data:`BUILTIN_LABELS`.
    """
    return unique_names([prism_identifier(n) for n in names], set(reserved) | BUILTIN_LABELS)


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


def storm_property(model, reward: str | None = REWARD_NAME) -> str:
    """The Storm property whose value is mdpdsl's discounted optimum.

    Parameters
    ----------
    model:
        The compiled model (its :attr:`~mdpdsl.model.CompiledModel.discount` is used).
    reward:
        Name of the reward structure; ``None`` for a model with one unnamed
        reward structure (Storm's explicit files).

    Returns
    -------
    str
        For example ``R{"reward"}max=? [ Cdiscount=0.95 ]``.
    """
    head = "R" if reward is None else f'R{{"{reward}"}}'
    return f"{head}max=? [ Cdiscount={number_text(model.discount)} ]"
