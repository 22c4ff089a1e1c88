"""The model's one namespace: what each declared name is, and "unknown name" diagnostics.

Parameters, constants, tables, sets, set elements, state components, state
families and formulas share one namespace (actions have their own, see
:mod:`mdpdsl.resolve.actions`).  Declarations fill the registry as they are
resolved, in file order; expressions look names up in it.
"""

from __future__ import annotations

from typing import Callable, Optional

from ..errors import Span, suggest

#: Builtin functions; a formula of the same name takes precedence.
BUILTINS = frozenset({"min", "max", "abs", "sqrt", "floor", "ceil", "round", "real"})

_KIND_NAMES = {"param": "parameter", "scalar": "constant", "table": "table", "set": "set", "element": "set element",
               "state": "state component", "family": "state family", "formula": "formula"}


def kind_name(kind: str) -> str:
    """How a diagnostic calls a kind of name (``"family"`` -> ``"state family"``)."""
    return _KIND_NAMES.get(kind, kind)


class NameRegistry:
    """Declared names: name -> ``(kind, payload)``, plus what diagnostics about names need.

    Kinds and payloads: ``param``/``scalar`` -> ``(value, Ty)``; ``table`` ->
    :class:`~mdpdsl.ir.Table` (``None`` if it failed); ``set`` ->
    :class:`~mdpdsl.ir.FiniteSet`; ``element`` -> ``(set name, ordinal)``;
    ``state`` -> component id; ``family`` -> ``(cids, FiniteSet, index Ty)``;
    ``formula`` -> the :class:`~mdpdsl.ast.Formula`.

    Parameters
    ----------
    report:
        ``report(code, message, span, hint=..., notes=...)`` records a diagnostic.
    """

    def __init__(self, report: Callable[..., None]):
        self.entries: dict[str, tuple] = {}
        self.spans: dict[str, Span] = {}
        #: Names declared somewhere in the file but not (yet) resolved, for "used before its declaration".
        self.later: dict[str, Span] = {}
        #: Declarations that failed (already reported): uses of them raise no follow-on errors.
        self.broken: set[str] = set()
        self.report = report

    def get(self, name: str) -> Optional[tuple]:
        """``(kind, payload)`` of a declared name, or ``None``."""
        return self.entries.get(name)

    def kind(self, name: str) -> str:
        """The kind of a declared name, ``""`` if it is not declared."""
        entry = self.entries.get(name)
        return entry[0] if entry is not None else ""

    def named(self, kinds: Optional[tuple] = None) -> list[str]:
        """Declared names of the given kinds (all kinds if ``None``), in declaration order."""
        return [n for n, (k, _) in self.entries.items() if kinds is None or k in kinds]

    def declare(self, name: str, kind: str, payload, span: Span) -> bool:
        """Register ``name``; ``False`` (and maybe a diagnostic) if it is taken."""
        if name in self.entries:
            # Clashes between named declarations were reported by the prescan; a set
            # element clashing with anything is only visible here.
            if kind == "element" or self.entries[name][0] == "element":
                first = self.spans.get(name)
                self.report("E201", f"'{name}' is declared twice", span,
                            notes=[f"first declared on line {first.line}"] if first else (),
                            hint="set elements share one namespace with parameters, constants and state")
            return False
        self.entries[name] = (kind, payload)
        self.spans[name] = span
        self.later.pop(name, None)
        return True

    def unknown(self, name: str, span: Span, kinds: Optional[tuple] = None) -> None:
        """Report a use of an undeclared name, with a "did you mean" among ``kinds``."""
        if name in self.broken:
            return
        if name in self.later:
            line = self.later[name].line
            self.report("E200", f"'{name}' is used before its declaration (line {line})", span,
                        hint=f"move the declaration of '{name}' above its first use")
            return
        pool = self.named(kinds)
        if kinds is None or "formula" in kinds:
            pool += list(BUILTINS)
        self.report("E200", f"unknown name '{name}'", span, hint=suggest(name, pool))
