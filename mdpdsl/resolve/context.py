"""The resolver's context: the state every job of the resolver shares during one run.

One :class:`ResolveContext` lives for one call of :func:`mdpdsl.resolve.resolve`.
It holds the model being resolved, the diagnostics collected so far, the name
registry, what has been resolved so far (parameters, sets, tables, components,
actions, the data files read) and the flags that say what kind of value is
being resolved.  Every flag is created in ``__init__``; only the expression
resolver and :meth:`ResolveContext.inside_reward` change them, always restoring
the previous value.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

from .. import ast, ir
from ..errors import Diagnostic, Span
from ..ir import ERROR, Ty
from .names import NameRegistry

#: Nodes the expansion of families, ``for``, aggregates and formulas may create (E600 beyond).
UNROLL_LIMIT = 2_000_000
#: The largest integer (integers are 64-bit).
INT_MAX = 2**63 - 1
#: Elements of one range (each is materialised).
RANGE_LIMIT = 10_000_000


class Abort(Exception):
    """Stop resolving: the errors collected so far make going on pointless."""


class Scope:
    """Local names: binder variables and formula arguments (name -> IR node)."""

    def __init__(self, names: Optional[dict] = None, parent: Optional["Scope"] = None):
        self.names = names or {}
        self.parent = parent

    def get(self, name: str) -> Optional[ir.Node]:
        s = self
        while s is not None:
            if name in s.names:
                return s.names[name]
            s = s.parent
        return None

    def child(self, names: dict) -> "Scope":
        return Scope(names, self)


#: The scope of top-level declarations: no local names.
EMPTY_SCOPE = Scope()


@dataclass(frozen=True)
class Member:
    """One member of a declaration with a binder (``action go[t in targets]``), or the only one without.

    ``index`` is ``(label,)`` or ``()``, ``index_value`` the element's IR value
    (or ``()``), ``scope`` binds the binder's variable to it.
    """

    index: tuple
    index_value: tuple
    scope: Scope


def spell_override(name: str, raw: object) -> str:
    """An override as the Python API takes it, for messages: ``params['N']='ten'``."""
    return f"params[{name!r}]={raw!r}"


def error_node(span: Optional[Span] = None) -> ir.Node:
    """The IR of an expression that failed (already reported): its type suppresses follow-on errors."""
    return ir.Lit(0, ERROR, span)


class ResolveContext:
    """What the jobs of one resolver run share.

    Parameters
    ----------
    model:
        The AST being resolved.
    overrides:
        Parameter overrides (name -> raw value); entries are removed as parameters use them.
    base_dir:
        Directory that relative data-file paths are read from.
    data_root:
        Directories every data file must resolve inside (``None``: anywhere).
    """

    def __init__(self, model: ast.Model, overrides: Optional[dict], base_dir: Path, data_root=None):
        self.model = model
        self.path = model.path
        self.base_dir = base_dir
        self.data_root = data_root
        self.overrides = dict(overrides or {})
        #: How an override is spelled in messages: ``spell(name, raw)`` (the command line passes its own).
        self.spell_override = getattr(overrides, "spell", None) or spell_override
        self.diags: list[Diagnostic] = []
        self.names = NameRegistry(self.error)
        # What is resolved so far, in file order.
        self.params: dict[str, object] = {}
        self.param_types: dict[str, Ty] = {}
        self.sets: dict[str, ir.FiniteSet] = {}
        self.tables: dict[str, ir.Table] = {}
        self.components: list[ir.Component] = []
        self.families: dict[str, list[int]] = {}
        self.family_sets: dict[str, Optional[str]] = {}
        self.action_names: dict[str, list[int]] = {}  # action family -> action ids ([] if its binder failed)
        self.actions: list[ir.ActionIR] = []
        self.action_members: dict[int, list[Member]] = {}  # id() of a registered ActionDecl -> its members
        self.data_files: dict[str, ir.DataFileRecord] = {}
        # Expansion bookkeeping.
        self.formula_stack: list[str] = []  # formulas being expanded, outermost first (E203 on a repeat)
        self.unrolled = 0  # IR nodes created so far (E600 past UNROLL_LIMIT)
        # What kind of value is being resolved.
        self.allow_state = True  # False while resolving a value that must be known when compiling
        self.in_reward = False  # True while resolving a reward's value and condition ('action == NAME' allowed)

    def error(self, code: str, message: str, span: Optional[Span] = None, hint: Optional[str] = None, notes=()) -> None:
        """Record a diagnostic (once: the same code at the same span is reported only the first time)."""
        if span is not None and any(d.code == code and d.span == span for d in self.diags):
            return  # the same problem seen again (e.g. once per member of a family)
        self.diags.append(Diagnostic(code, message, span, self.path, hint=hint, notes=tuple(notes)))

    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.diags)

    def count_node(self, span: Optional[Span]) -> None:
        """Count one expanded expression node; E600 and :class:`Abort` past :data:`UNROLL_LIMIT`."""
        self.unrolled += 1
        if self.unrolled > UNROLL_LIMIT:
            self.error("E600", f"expressions are too large after expanding aggregates and formulas (more than {UNROLL_LIMIT:,} nodes)",
                       span, hint="nested aggregates and formulas multiply; compute parts once in a const table")
            raise Abort

    def snippet(self, span: Span) -> str:
        """The source text of a one-line span (``"this"`` for a longer one)."""
        lines = self.model.text.splitlines()
        if span.line == span.end_line and 1 <= span.line <= len(lines):
            return lines[span.line - 1][span.column - 1: span.end_column - 1]
        return "this"

    @contextmanager
    def inside_reward(self) -> Iterator[None]:
        """Resolve a reward's value or condition: ``action == NAME`` is allowed there."""
        saved = self.in_reward
        self.in_reward = True
        try:
            yield
        finally:
            self.in_reward = saved


class Job:
    """Base of the resolver's jobs (declarations, tables, state, ...): each works on one run's context.

    Parameters
    ----------
    ctx:
        The run's context.
    exprs:
        The run's :class:`~mdpdsl.resolve.expressions.ExpressionResolver`, for the expressions in the job's items.
    """

    def __init__(self, ctx: ResolveContext, exprs):
        self.ctx = ctx
        self.exprs = exprs
