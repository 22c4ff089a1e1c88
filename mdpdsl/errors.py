"""Structured diagnostics: every user-facing failure of mdpdsl is one of these.

A :class:`Diagnostic` carries a stable code, a message, the source span it is
about, an optional hint and, for model errors, an example state.  The library
raises :class:`MdpdslError` (holding one or more diagnostics); the CLI renders
them with :func:`render` and exits non-zero.  Nothing else should escape to a
user as a traceback.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

from .values import format_state

__all__ = [
    "Span",
    "Diagnostic",
    "MdpdslError",
    "render",
    "suggest",
    "clip",
    "CODES",
]


@dataclass(frozen=True)
class Span:
    """A region of one source file (1-based lines and columns, end exclusive)."""

    line: int
    column: int
    end_line: int
    end_column: int

    def merge(self, other: "Span | None") -> "Span":
        if other is None:
            return self
        start = min((self.line, self.column), (other.line, other.column))
        end = max((self.end_line, self.end_column), (other.end_line, other.end_column))
        return Span(start[0], start[1], end[0], end[1])


#: Stable error codes.  Golden tests pin the rendered text of each class.
CODES: dict[str, str] = {
    "E100": "syntax error",
    "E101": "unexpected end of file",
    "E102": "invalid character",
    "E103": "missing value",
    "E200": "unknown name",
    "E201": "duplicate name",
    "E202": "wrong number of arguments",
    "E203": "recursive formula",
    "E204": "not a set",
    "E205": "unknown tag",
    "E206": "misplaced construct",
    "E300": "type error",
    "E301": "chained comparison",
    "E400": "update leaves the component's domain",
    "E401": "probabilities do not sum to 1",
    "E402": "probability outside [0, 1]",
    "E403": "no available action",
    "E404": "false clock claim",
    "E405": "division by zero",
    "E406": "index out of range",
    "E407": "invalid arithmetic",
    "E408": "empty initial distribution",
    "E409": "bad discount",
    "E410": "component assigned twice",
    "E411": "undecidable domain",
    "E500": "unknown parameter",
    "E501": "bad parameter value",
    "E502": "data file not found",
    "E503": "data file shape or type mismatch",
    "E504": "table entries",
    "E600": "model too large",
    "E601": "memory limit",
    "E602": "expression nested too deeply",
    "E700": "no target set",
    "E701": "decomposition unsound",
    "E702": "goal can never hold",
    "E703": "fidelity not supported",
    "E704": "tracking component not indexed by a target",
    "E800": "unknown backend",
    "E801": "backend cannot handle this model",
    "E802": "invalid state",
    "E803": "file error",
    "E804": "invalid option",
    "E805": "distributed run failed",
    "E806": "data file outside the data root",
}


@dataclass(frozen=True)
class Diagnostic:
    """One problem found in a model or its inputs.

    Parameters
    ----------
    code:
        Stable identifier such as ``"E200"`` (see :data:`CODES`).
    message:
        One-line description.
    span:
        Where in ``path`` the problem is; ``None`` for problems with no
        source location (a missing file, a bad command-line option).
    path:
        The file the span refers to (``"<string>"`` for in-memory text).
    hint:
        A suggestion for a fix, when one is cheap.
    example_state:
        For model errors, a state (component name -> value) exhibiting it.
    severity:
        ``"error"`` or ``"warning"``.
    notes:
        Extra lines of explanation.
    related:
        Other places in ``path`` the problem involves, as ``(span, label)``
        (e.g. the first of two declarations of one name); shown with a caret each.
    """

    code: str
    message: str
    span: Span | None = None
    path: str | None = None
    hint: str | None = None
    example_state: Mapping[str, object] | None = None
    severity: str = "error"
    notes: tuple[str, ...] = field(default_factory=tuple)
    related: tuple[tuple[Span, str], ...] = field(default_factory=tuple)

    def location(self) -> str:
        if self.path is None:
            return "mdpdsl"
        if self.span is None:
            return self.path
        return f"{self.path}:{self.span.line}:{self.span.column}"

    def to_json(self) -> dict:
        out: dict = {
            "code": self.code,
            "severity": self.severity,
            "message": self.message,
            "path": self.path,
        }
        if self.span is not None:
            out.update(
                line=self.span.line,
                column=self.span.column,
                end_line=self.span.end_line,
                end_column=self.span.end_column,
            )
        if self.hint:
            out["hint"] = self.hint
        if self.example_state is not None:
            out["example_state"] = {k: _jsonable(v) for k, v in self.example_state.items()}
        if self.notes:
            out["notes"] = list(self.notes)
        if self.related:
            out["related"] = [{"line": sp.line, "column": sp.column, "end_line": sp.end_line, "end_column": sp.end_column,
                               "message": label} for sp, label in self.related]
        return out


def _jsonable(v: object) -> object:
    if hasattr(v, "item"):
        return v.item()  # numpy scalar
    return v


class MdpdslError(Exception):
    """Raised by every public function for bad models, files and options.

    Attributes
    ----------
    diagnostics:
        The problems found; at least one.
    sources:
        Source texts by path, so that :func:`render` can show the culprit line.
    """

    def __init__(self, diagnostics: Diagnostic | Sequence[Diagnostic], sources: Mapping[str, str] | None = None):
        if isinstance(diagnostics, Diagnostic):
            diagnostics = [diagnostics]
        self.diagnostics: list[Diagnostic] = list(diagnostics)
        self.sources: dict[str, str] = dict(sources or {})
        super().__init__(self.diagnostics[0].message if self.diagnostics else "mdpdsl error")

    def __str__(self) -> str:
        return render(self.diagnostics, self.sources)

    def __reduce__(self):
        # Pickle by diagnostics (Exception's default would rebuild from the message
        # string), so errors raised on a process-pool or Dask worker arrive intact.
        return (type(self), (self.diagnostics, self.sources))


def suggest(name: str, candidates: Iterable[str]) -> str | None:
    """Return a "did you mean" hint for ``name`` among ``candidates``."""
    pool = sorted(set(candidates))
    import difflib  # only when there is a misspelling to suggest for (start-up time)

    close = difflib.get_close_matches(name, pool, n=3, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in pool}
        if name.lower() in lowered:
            close = [lowered[name.lower()]]
    if not close:
        return None
    if len(close) == 1:
        return f"did you mean '{close[0]}'?"
    return "did you mean " + ", ".join(f"'{c}'" for c in close[:-1]) + f" or '{close[-1]}'?"


#: Source lines longer than this are shown clipped around the caret, with "..." where text was left out.
LINE_LIMIT = 160


def clip(text: str, limit: int = 60) -> str:
    """``text`` cut to ``limit`` characters with ``...`` (a piece of source or data quoted in a message)."""
    return text if len(text) <= limit else text[:limit] + "..."


def _excerpt(src: str, start: int, width: int) -> tuple[str, int, int]:
    """A source line as shown, the caret's column and width in it: clipped to :data:`LINE_LIMIT` around the caret."""
    if len(src) <= LINE_LIMIT:
        return src, start, width
    lo = max(0, min(start - 1 - LINE_LIMIT // 4, len(src) - LINE_LIMIT))
    hi = min(len(src), lo + LINE_LIMIT)
    prefix, suffix = ("..." if lo > 0 else ""), ("..." if hi < len(src) else "")
    width = max(1, min(width, hi - (start - 1)))
    return prefix + src[lo:hi] + suffix, start - lo + len(prefix), width


def _source_lines(span: Span, src_lines: list[str], label: str = "") -> list[str]:
    """The gutter, the (clipped) source line and the caret of ``span``."""
    src = src_lines[span.line - 1].expandtabs(1)
    gutter = str(span.line)
    pad = " " * len(gutter)
    start = max(span.column, 1)
    if span.end_line == span.line:
        width = max(span.end_column - span.column, 1)
    else:
        width = max(len(src) - start + 1, 1)
    shown, start, width = _excerpt(src, start, width)
    return [f" {pad} |", f" {gutter} | {shown}", f" {pad} | " + " " * (start - 1) + "^" * width + (f" {label}" if label else "")]


def render(diagnostics: Sequence[Diagnostic], sources: Mapping[str, str] | None = None) -> str:
    """Render diagnostics in ``file:line:col: error[CODE]: message`` form with carets.

    A source line longer than :data:`LINE_LIMIT` characters is shown clipped
    around the caret, with ``...`` where text was left out.
    """
    sources = sources or {}
    blocks = []
    for d in diagnostics:
        lines = [f"{d.location()}: {d.severity}[{d.code}]: {d.message}"]
        text = sources.get(d.path or "")
        if d.span is not None and text is not None:
            src_lines = text.splitlines()
            if 1 <= d.span.line <= len(src_lines):
                lines += _source_lines(d.span, src_lines)
                for span, label in d.related:
                    if 1 <= span.line <= len(src_lines):
                        lines += _source_lines(span, src_lines, label)
        if d.example_state is not None:
            lines.append(f"  = example state: {format_state(d.example_state)}")
        for note in d.notes:
            lines.append(f"  = note: {note}")
        if d.hint:
            lines.append(f"  = hint: {d.hint}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def to_json(diagnostics: Sequence[Diagnostic]) -> str:
    return json.dumps({"diagnostics": [d.to_json() for d in diagnostics]}, indent=2)
