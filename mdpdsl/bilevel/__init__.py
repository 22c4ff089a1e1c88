"""Automatic bi-level decomposition of a model, and contingency planning from any state.

>>> import mdpdsl
>>> bl = mdpdsl.compile_file("examples/rover_visit.mdp").bilevel(fidelity="exact")  # doctest: +SKIP
>>> bl.solve()                                                                      # doctest: +SKIP
>>> print(bl.plan("x=6,y=7").to_text())                                             # doctest: +SKIP

See :class:`BiLevel` and ``docs/bilevel.md``.
"""

from .core import FIDELITIES, BiLevel, derive
from .structure import FINISH, Decomposition, derive_structure

__all__ = ["BiLevel", "derive", "derive_structure", "Decomposition", "FIDELITIES", "FINISH",
           "subset_of", "update_hl_state"]


def subset_of(bl: BiLevel, state, target: str) -> dict:
    """The paper's ``SubsetOf``: project a flat state onto the low level of ``target`` (or ``"finish"``)."""
    return bl.subset_of(state, target)


def update_hl_state(bl: BiLevel, state, target: str, low_state) -> dict:
    """The paper's ``UpdateHLState``: lift a low-level end state of ``target`` back onto the flat ``state``."""
    return bl.update_hl_state(state, target, low_state)
