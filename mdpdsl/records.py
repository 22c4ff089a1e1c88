"""Dataclasses that cost less to define: the AST's and the IR's node classes.

``@dataclass`` writes ``__init__``, ``__repr__`` and ``__eq__`` (frozen: also ``__hash__``,
``__setattr__`` and ``__delattr__``) as source text and compiles each one, for every class.  The
AST and the IR define about eighty such classes when they are imported, which was a sixth of what an
``mdpdsl check`` process spends.  :func:`record` lets :mod:`dataclasses` generate only what depends on
a class's own fields (``__init__``; the frozen guards), and :class:`Record` gives every record the
``__repr__``, ``__eq__`` and (frozen) ``__hash__`` that ``@dataclass`` would have generated, computed
from the fields: equal objects, equal hashes and the same text as before.  A record without a
docstring gets its signature as one, as from ``@dataclass``, but without asking :mod:`inspect`.  ``dataclasses.fields``,
``replace``, ``asdict`` and ``is_dataclass`` work on records unchanged.
"""

from __future__ import annotations

import dataclasses
import operator
import reprlib

__all__ = ["Record", "record"]


def _key(names: tuple[str, ...]):
    # attrgetter builds the field tuple in C (equality and hashing are on the resolver's hot path).  It
    # returns a bare value for one name; a tuple keeps tuple comparison (identity before ==, as for NaN).
    if not names:
        return lambda obj: ()
    return operator.attrgetter(*names) if len(names) > 1 else operator.attrgetter(names[0], names[0])


class Record:
    """Base of a :func:`record` class: dataclass equality, representation and (if frozen) hashing."""

    __slots__ = ()

    def __eq__(self, other):
        if other.__class__ is not self.__class__:
            return NotImplemented
        if other is self:
            return True
        key = self._record_compared
        return key(self) == key(other)

    # Like a dataclass with ``eq=True``: not hashable unless frozen (then :func:`record` sets a hash).
    __hash__ = None  # type: ignore[assignment]

    @reprlib.recursive_repr()
    def __repr__(self) -> str:
        shown = ", ".join(f"{f.name}={getattr(self, f.name)!r}" for f in dataclasses.fields(self) if f.repr)
        return f"{self.__class__.__qualname__}({shown})"


def _frozen_hash(self) -> int:
    return hash(self._record_hashed(self))


def record(cls=None, /, *, frozen: bool = False):
    """``@dataclass`` (or ``@dataclass(frozen=True)``) for a subclass of :class:`Record`.

    The class keeps any ``__eq__``, ``__repr__`` or ``__hash__`` it defines itself.
    """

    def wrap(c):
        if not issubclass(c, Record):
            raise TypeError(f"@record class {c.__qualname__} must derive from Record")
        if not c.__doc__:
            # Without a docstring, dataclass writes one from inspect.signature(), the dearest part of
            # defining a small dataclass: the same text from the annotations costs nothing.
            own = c.__dict__.get("__annotations__", {})
            c.__doc__ = f"{c.__name__}({', '.join(f'{name}: {ty}' for name, ty in own.items())})"
        c = dataclasses.dataclass(c, repr=False, eq=False, frozen=frozen)
        fields = dataclasses.fields(c)
        c._record_compared = _key(tuple(f.name for f in fields if f.compare))
        if frozen and "__hash__" not in c.__dict__:
            c._record_hashed = _key(tuple(f.name for f in fields if (f.compare if f.hash is None else f.hash)))
            c.__hash__ = _frozen_hash
        return c

    return wrap if cls is None else wrap(cls)
