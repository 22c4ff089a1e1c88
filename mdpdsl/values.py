"""Component domains, digit <-> value conversion, and how values are printed.

A state component takes values in a finite *domain*: ``bool``, an integer
range ``lo..hi`` or an enumeration ``{a, b, c}``.  The compiler stores a value
as its *digit* ``0..size-1`` (``value - lo`` for ranges, ``0/1`` for bools,
the ordinal for enums).  A value has three forms:

- the digit (state codes are mixed-radix numbers over digits);
- the *IR value*, what expressions compute with: an ``int`` for ranges, a
  ``bool``, the enum's ordinal;
- the *user value*, what people read and write: an ``int``, a ``bool``, the
  enum's label.

:class:`ValueDomain` converts between the three (scalars and numpy arrays)
for anything with ``kind``, ``lo``, ``size`` and ``labels`` attributes:
:class:`mdpdsl.ir.Component`, :class:`mdpdsl.model.ComponentSpec` and the
small :class:`Domain` dataclass.  :func:`format_value` and
:func:`format_state` print values as diagnostics, reports and files show them
(``true``/``false``, never ``True``/``False``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np

__all__ = ["ValueDomain", "Domain", "format_value", "format_state"]


def format_value(value: object, real_spec: Optional[str] = None) -> str:
    """The text of a value: bools as ``true``/``false``, numpy scalars as the Python value.

    Parameters
    ----------
    value:
        A Python or numpy scalar (or 0-d array).
    real_spec:
        A format spec for reals (e.g. ``"g"``); ``None`` prints them with ``str``.
    """
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if real_spec is not None and isinstance(value, float):
        return format(value, real_spec)
    return str(value)


def format_state(state: Mapping[str, object], sep: str = ", ") -> str:
    """``x=1, y=2, done=false``: a named valuation as diagnostics print it."""
    return sep.join(f"{name}={format_value(value)}" for name, value in state.items())


class ValueDomain:
    """Domain behaviour for an object with ``kind``, ``lo``, ``size`` and ``labels``.

    ``kind`` is ``"range"``, ``"bool"`` or ``"enum"``; ``lo`` is the least
    value of a range (0 otherwise); ``labels`` are an enum's element names.
    """

    __slots__ = ()

    kind: str
    lo: int
    size: int
    labels: Optional[Sequence[str]]

    def domain_text(self) -> str:
        """``bool``, ``{a, b}`` or ``lo..hi``, as diagnostics name the domain."""
        if self.kind == "bool":
            return "bool"
        if self.kind == "enum":
            return "{" + ", ".join(self.labels) + "}"
        return f"{self.lo}..{self.lo + self.size - 1}"

    # ---------------------------------------------------------------- scalars
    def value_of(self, digit) -> object:
        """The user value of a digit: ``bool``, the enum label, or ``int``."""
        if self.kind == "bool":
            return bool(digit)
        if self.kind == "enum":
            return self.labels[int(digit)]
        return self.lo + int(digit)

    def ir_value_of(self, digit) -> object:
        """The IR value of a digit: ``bool``, the enum ordinal, or ``int``."""
        if self.kind == "bool":
            return bool(digit)
        if self.kind == "enum":
            return int(digit)
        return self.lo + int(digit)

    def digit_of(self, value) -> int:
        """The digit of a user value (``bool``, ``"true"``, an enum label, an int or its text).

        Raises
        ------
        ValueError
            If the value is not in the domain.
        """
        if self.kind == "bool":
            return _bool_digit(value)
        if self.kind == "enum":
            if isinstance(value, str) and value in self.labels:
                return self.labels.index(value)
            raise ValueError(value)
        if isinstance(value, (bool, np.bool_)):
            raise ValueError(value)
        if isinstance(value, str):
            value = int(value.strip())
        if isinstance(value, float):
            if not value.is_integer():
                raise ValueError(value)
            value = int(value)
        digit = int(value) - self.lo
        if not 0 <= digit < self.size:
            raise ValueError(value)
        return digit

    # ---------------------------------------------------------------- arrays
    def values_of(self, digits: np.ndarray) -> np.ndarray:
        """IR values of an integer array of digits (``bool`` array for bools; enums unchanged)."""
        if self.kind == "bool":
            return digits.astype(np.bool_)
        if self.kind == "range":
            return digits + self.lo
        return digits

    def digits_of(self, values) -> np.ndarray:
        """Digits (``int64``) of IR values; values outside the domain give digits outside ``0..size-1``."""
        v = np.asarray(values)
        if self.kind == "range":
            return v.astype(np.int64) - self.lo
        return v.astype(np.int64)

    # ---------------------------------------------------------------- text
    def format(self, value) -> str:
        """The text of an IR value (a numpy or Python scalar): ``true``, the enum label, ``3``.

        An enum ordinal outside the domain prints as the number.
        """
        value = value.item() if hasattr(value, "item") else value
        if self.kind == "bool":
            return format_value(bool(value))
        if self.kind == "enum":
            return self.labels[int(value)] if 0 <= int(value) < len(self.labels) else str(value)
        return str(value)

    def format_digit(self, digit) -> str:
        """The text of the value of a digit: ``true``, the enum label, ``3``."""
        return format_value(self.value_of(digit))


def _bool_digit(value) -> int:
    if isinstance(value, str):
        low = value.strip().lower()
        if low in ("true", "1"):
            return 1
        if low in ("false", "0"):
            return 0
        raise ValueError(value)
    if isinstance(value, (bool, np.bool_)) or value in (0, 1):
        return int(bool(value))
    raise ValueError(value)


@dataclass(frozen=True)
class Domain(ValueDomain):
    """A stand-alone domain (components carry the same four attributes themselves)."""

    kind: str
    lo: int
    size: int
    labels: Optional[tuple] = None

    @classmethod
    def boolean(cls) -> "Domain":
        return cls("bool", 0, 2)

    @classmethod
    def integers(cls, lo: int, hi: int) -> "Domain":
        """The integer range ``lo..hi`` (inclusive)."""
        return cls("range", lo, hi - lo + 1)

    @classmethod
    def enum(cls, labels: Sequence[str]) -> "Domain":
        return cls("enum", 0, len(labels), tuple(labels))
