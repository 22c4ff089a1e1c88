"""What the language server computes beyond diagnostics and hover: plain Python over an :class:`~.lsp.Analysis`.

- :func:`occurrences`: every place a declared name is declared, read or
  updated, from the syntax tree (a name bound locally -- ``k`` of ``[k in S]``,
  ``for``, an aggregate, a formula's parameters -- is not the declared one);
- :func:`references` and :func:`rename_spans` on top of it
  (:func:`check_new_name` says why a new name is refused);
- :func:`completions`: keywords, the declared names (components, tables,
  ``-p``-able parameters, ...), enum elements, and the local names of the
  declaration around the cursor;
- :func:`document_symbols`: the declarations as an outline;
- :func:`semantic_tokens`: every token classified (see :data:`TOKEN_TYPES`),
  primed components (``y'``, ``visited[k]'``) marked ``modification``;
- :func:`formatted`: the document through :func:`mdpdsl.fmt.format_model`.

Positions are 1-based lines and columns in code points (:class:`~mdpdsl.errors.Span`),
as the compiler reports them; :mod:`.lsp` converts them to LSP's UTF-16 positions.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Optional

from .. import ast
from ..errors import Span
from .vocabulary import BUILTINS, CONSTANTS, CONTROL, DECLARATIONS, TAGS, TYPES, WORD_OPERATORS

__all__ = ["Occurrence", "Completion", "Symbol", "occurrences", "references", "rename_spans", "check_new_name",
           "completions", "document_symbols", "semantic_tokens", "formatted", "TOKEN_TYPES", "TOKEN_MODIFIERS",
           "KIND_TOKEN"]

#: Semantic token types, in legend order.
TOKEN_TYPES = ("keyword", "comment", "string", "number", "operator", "parameter", "variable", "type", "enumMember",
               "function", "method", "property", "decorator", "typeParameter", "event")
#: Semantic token modifiers, in legend order (bit ``i`` is ``TOKEN_MODIFIERS[i]``).
TOKEN_MODIFIERS = ("declaration", "readonly", "modification", "defaultLibrary")

#: The token type of each kind of declaration.
KIND_TOKEN = {"param": ("parameter", ("readonly",)), "const": ("variable", ("readonly",)), "set": ("type", ()),
              "formula": ("function", ()), "state": ("variable", ()), "action": ("method", ()),
              "reward": ("property", ()), "label": ("event", ())}

_KEYWORDS = frozenset(DECLARATIONS + CONSTANTS + WORD_OPERATORS + TYPES + CONTROL) - frozenset(BUILTINS)
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NAME_OK = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Occurrence:
    """One place a declared name appears: ``role`` is ``"decl"``, ``"use"`` or ``"update"`` (``x'`` on the left)."""

    name: str
    span: Span
    role: str


@dataclass
class Completion:
    """A completion item: ``kind`` is one of keyword, param, set, const, formula, state, action, reward, label,
    enum, local, function."""

    label: str
    kind: str
    detail: str = ""


@dataclass
class Symbol:
    """An outline entry: a declaration, its name's span, its whole span, and children (a set's elements)."""

    name: str
    kind: str
    detail: str
    span: Span
    selection: Span
    children: list["Symbol"] = field(default_factory=list)


# ---------------------------------------------------------------- occurrences


def _name_span(start: Span, name: str) -> Span:
    return Span(start.line, start.column, start.line, start.column + len(name))


class _Walker:
    """Collects the occurrences of declared names, leaving out names bound in a local scope."""

    def __init__(self, declared: set[str]):
        self.declared = declared
        self.out: list[Occurrence] = []

    def add(self, name: str, span: Optional[Span], role: str, local: frozenset) -> None:
        if span is not None and name in self.declared and name not in local:
            self.out.append(Occurrence(name, span, role))

    def walk(self, node, local: frozenset = frozenset()) -> None:
        t = type(node)
        if isinstance(node, list):
            for n in node:
                self.walk(n, local)
            return
        if isinstance(node, tuple):
            for n in node:
                if dataclasses.is_dataclass(n) or isinstance(n, (list, tuple)):
                    self.walk(n, local)
            return
        if not dataclasses.is_dataclass(node):
            return
        if t is ast.Name:
            self.add(node.ident, node.span, "use", local)
            return
        if t is ast.Index:
            self.add(node.name, node.name_span, "use", local)
        elif t is ast.Call:
            self.add(node.fn, node.fn_span, "use", local)
        elif t is ast.Assign:
            self.add(node.target, node.target_span, "update", local)
        elif t is ast.ActionRef:
            self.add(node.name, _name_span(node.span, node.name), "use", local)
        elif t is ast.Aggregate:
            self.walk(node.domain, local)
            self.walk(node.body, local | {node.var})
            return
        elif t is ast.ForUpdate:
            self.walk(node.domain, local)
            self.walk(node.updates, local | {node.var})
            return
        elif t is ast.Formula:
            self.add(node.name, node.name_span, "decl", frozenset())
            self.walk(node.body, local | set(node.params))
            return
        elif t is ast.ConstDecl:
            self.add(node.name, node.name_span, "decl", frozenset())
            for _var, dom in node.domains:
                self.walk(dom, local)
            self.walk(node.value, local | {v for v, _ in node.domains if v})
            return
        elif hasattr(node, "binder") and getattr(node, "binder", None) is not None:
            binder = node.binder
            self.walk(binder.domain, local)
            if hasattr(node, "name_span"):
                self.add(node.name, node.name_span, "decl", frozenset())
            inner = local | {binder.var}
            for f in dataclasses.fields(node):
                if f.name not in ("binder", "name_span", "span", "name"):
                    self.walk(getattr(node, f.name), inner)
            return
        elif hasattr(node, "name_span") and isinstance(getattr(node, "name", None), str):
            self.add(node.name, node.name_span, "decl", frozenset())
        for f in dataclasses.fields(node):
            if not f.name.endswith("span"):
                self.walk(getattr(node, f.name), local)


def occurrences(tree: ast.Model, declared: Optional[set[str]] = None) -> list[Occurrence]:
    """Every declaration, read and update of a declared name in ``tree``, in source order.

    Parameters
    ----------
    tree:
        The parsed model.
    declared:
        The names to look for (default: every declared name of ``tree``).
    """
    if declared is None:
        declared = {item.name for item in tree.items if hasattr(item, "name_span")}
    w = _Walker(set(declared))
    w.walk(tree.items)
    return sorted(set(w.out), key=lambda o: (o.span.line, o.span.column))


def references(an, name: str, include_declaration: bool = True) -> list[Span]:
    """Where ``name`` appears (from the syntax tree; lexically, outside comments and strings, if the text does not parse)."""
    if an.tree is None or an.diagnostics and _is_syntax_error(an):
        spans = _lexical_occurrences(an.text, name)
        if not include_declaration and name in an.definitions:
            spans = [s for s in spans if s != an.definitions[name].span]
        return spans
    return [o.span for o in occurrences(an.tree, {name}) if include_declaration or o.role != "decl"]


def _is_syntax_error(an) -> bool:
    return any(d.code.startswith("E1") for d in an.diagnostics)


def check_new_name(an, old: str, new: str) -> Optional[str]:
    """Why ``old`` cannot be renamed to ``new`` (``None``: it can)."""
    if an.tree is None or _is_syntax_error(an):
        return "fix the syntax errors first: renaming needs a document that parses"
    if old not in an.definitions:
        return f"'{old}' is not a declared name"
    if not _NAME_OK.match(new):
        return f"'{new}' is not a name (letters, digits and '_', not starting with a digit)"
    if new in _KEYWORDS or new in BUILTINS or new in TAGS:
        return f"'{new}' is a keyword"
    if new != old and new in an.definitions:
        return f"'{new}' is already declared (line {an.definitions[new].span.line})"
    return None


def rename_spans(an, old: str) -> list[Span]:
    """The spans to replace when ``old`` is renamed (its declaration and every use)."""
    return [o.span for o in occurrences(an.tree, {old})]


def _lexical_occurrences(text: str, name: str) -> list[Span]:
    out = []
    for tok in _lex(text):
        if tok.kind == "ident" and tok.text == name:
            out.append(Span(tok.line, tok.col, tok.line, tok.col + len(name)))
    return out


# ---------------------------------------------------------------- lexing (semantic tokens, lexical fallbacks)


@dataclass(frozen=True)
class _Tok:
    line: int  # 1-based
    col: int  # 1-based, code points
    text: str
    kind: str  # ident | number | string | comment | operator | punct
    primed: bool = False


_TOKEN = re.compile(r"""(?P<comment>(//|\#).*)|(?P<string>"[^"\n]*"?)|(?P<number>[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)?)
    |(?P<ident>[A-Za-z_][A-Za-z0-9_]*)|(?P<operator>\.\.|==|!=|<=|>=|[<>=+\-*/%^|'])|(?P<punct>[()\[\]{},:])""", re.X)


def _lex(text: str) -> list[_Tok]:
    out = []
    for no, line in enumerate(text.splitlines(), start=1):
        for m in _TOKEN.finditer(line):
            kind = m.lastgroup
            tok = m.group()
            primed = kind == "ident" and _is_primed(line, m.end())
            out.append(_Tok(no, m.start() + 1, tok, kind, primed))
    return out


def _is_primed(line: str, end: int) -> bool:
    """Whether the name ending at ``end`` is followed by ``'`` or by ``[...]'`` (an update's next value)."""
    if line[end:end + 1] == "'":
        return True
    if line[end:end + 1] != "[":
        return False
    depth = 0
    for i in range(end, len(line)):
        if line[i] == "[":
            depth += 1
        elif line[i] == "]":
            depth -= 1
            if depth == 0:
                return line[i + 1:i + 2] == "'"
    return False


def _enum_members(tree: Optional[ast.Model]) -> set[str]:
    """Names that are elements of a set literal declared in a set, state domain or const domain."""
    if tree is None:
        return set()
    out = set()
    for item in tree.items:
        doms = []
        if isinstance(item, ast.SetDecl):
            doms.append(item.value)
        elif isinstance(item, ast.StateDecl):
            doms.append(item.domain)
        elif isinstance(item, ast.ConstDecl):
            doms += [d for _, d in item.domains]
        for d in doms:
            if isinstance(d, ast.SetLiteral):
                out |= {e.ident for e in d.items if isinstance(e, ast.Name)}
    return out


def semantic_tokens(an) -> list[tuple[int, int, int, str, tuple]]:
    """Every token of the document, classified: ``(line, column, length, type, modifiers)`` (1-based, code points).

    Declared names get their declaration's type (:data:`KIND_TOKEN`), primed
    components (``y'``, ``visited[k]'``) the ``modification`` modifier, the
    name in a declaration ``declaration``; words of the language are keywords
    (tags ``decorator``, functions ``function`` + ``defaultLibrary``), other
    names are enum elements or local names (``typeParameter``).
    """
    occ = {}
    if an.tree is not None and not _is_syntax_error(an):
        occ = {(o.span.line, o.span.column): o for o in occurrences(an.tree)}
    kinds = {name: d.kind for name, d in an.definitions.items()}
    enums = _enum_members(an.tree)
    out = []
    for tok in _lex(an.text):
        mods: tuple = ()
        if tok.kind == "ident":
            o = occ.get((tok.line, tok.col))
            if o is not None or (not occ and tok.text in kinds):
                ty, mods = KIND_TOKEN.get(kinds.get(tok.text, ""), ("variable", ()))
                if o is not None and o.role == "decl":
                    mods = mods + ("declaration",)
            elif tok.text in TAGS:
                ty = "decorator"
            elif tok.text in BUILTINS:
                ty, mods = "function", ("defaultLibrary",)
            elif tok.text in _KEYWORDS:
                ty = "keyword"
            elif tok.text in enums:
                ty = "enumMember"
            else:
                ty = "typeParameter"
            if tok.primed:
                mods = mods + ("modification",)
        elif tok.kind == "punct":
            continue
        else:
            ty = tok.kind
        out.append((tok.line, tok.col, len(tok.text), ty, mods))
    return out


# ---------------------------------------------------------------- completion, symbols, formatting


def _locals_at(tree: Optional[ast.Model], line: int) -> list[str]:
    """The names bound in the declaration that spans ``line`` (binders, ``for``, aggregates, formula parameters)."""
    if tree is None:
        return []
    for item in tree.items:
        if item.span.line <= line <= item.span.end_line:
            found: list[str] = list(getattr(item, "params", []) or [])
            stack = [item]
            while stack:
                node = stack.pop()
                if isinstance(node, (ast.Binder, ast.ForUpdate, ast.Aggregate)):
                    found.append(node.var)
                if isinstance(node, ast.ConstDecl):
                    found += [v for v, _ in node.domains if v]
                if dataclasses.is_dataclass(node):
                    stack += [getattr(node, f.name) for f in dataclasses.fields(node)]
                elif isinstance(node, (list, tuple)):
                    stack += list(node)
            return sorted(set(found))
    return []


def completions(an, line: int, column: int) -> list[Completion]:
    """What may be typed at ``line``, ``column`` (1-based), filtered by the word being typed."""
    text_line = an.text.splitlines()[line - 1] if 0 < line <= len(an.text.splitlines()) else ""
    m = re.search(r"[A-Za-z_][A-Za-z0-9_]*$", text_line[:column - 1])
    prefix = m.group() if m else ""
    items: dict[str, Completion] = {}
    for name, d in an.definitions.items():
        items[name] = Completion(name, d.kind, _detail(an, d))
    for name in sorted(_enum_members(an.tree)):
        items.setdefault(name, Completion(name, "enum", "set element"))
    for name in _locals_at(an.tree, line):
        items.setdefault(name, Completion(name, "local", "bound in this declaration"))
    for word in sorted(BUILTINS):
        items.setdefault(word, Completion(word, "function", "built-in"))
    for word in sorted(_KEYWORDS | set(TAGS)):
        items.setdefault(word, Completion(word, "keyword", "keyword"))
    return [c for c in items.values() if c.label.startswith(prefix) and c.label != prefix]


def _detail(an, d) -> str:
    """One line about a declaration: its source, and how to override a parameter."""
    first = an.text.splitlines()[d.decl_span.line - 1].strip() if d.decl_span is not None else d.name
    first = first if len(first) <= 100 else first[:97] + "..."
    if d.kind == "param":
        return f"{first}  (override: -p {d.name}=VALUE)"
    return first


_SYMBOL_KINDS = {ast.Param: "param", ast.SetDecl: "set", ast.ConstDecl: "const", ast.Formula: "formula",
                 ast.StateDecl: "state", ast.ActionDecl: "action", ast.RewardDecl: "reward"}


def document_symbols(an) -> list[Symbol]:
    """The declarations, in order: named ones (a set with its literal elements as children), ``terminal`` and ``goal``."""
    if an.tree is None:
        return [Symbol(d.name, d.kind, "", d.decl_span, d.span) for d in an.definitions.values()]
    out = []
    for item in an.tree.items:
        kind = _SYMBOL_KINDS.get(type(item)) or ("label" if type(item).__name__ == "LabelDecl" else None)
        if kind is not None:
            detail = _source_line(an.text, item.span)
            sym = Symbol(item.name, kind, detail, item.span, item.name_span)
            if isinstance(item, ast.SetDecl) and isinstance(item.value, ast.SetLiteral):
                sym.children = [Symbol(e.ident, "enum", "", e.span, e.span) for e in item.value.items
                                if isinstance(e, ast.Name)]
            if kind == "const" and item.domains:
                sym.kind = "table"
            if kind == "state" and item.binder is not None:
                sym.kind = "family"
            out.append(sym)
        elif isinstance(item, (ast.TerminalDecl, ast.GoalDecl, ast.InitDecl)):
            name = {ast.TerminalDecl: "terminal", ast.GoalDecl: "goal", ast.InitDecl: "init"}[type(item)]
            out.append(Symbol(name, "condition", _source_line(an.text, item.span), item.span,
                              Span(item.span.line, item.span.column, item.span.line, item.span.column + len(name))))
    return out


def _source_line(text: str, span: Span) -> str:
    line = text.splitlines()[span.line - 1].strip()
    return line if len(line) <= 100 else line[:97] + "..."


def formatted(text: str, path: str = "<string>") -> Optional[str]:
    """``text`` in canonical form (:func:`mdpdsl.fmt.format_model`), or ``None`` if it does not parse."""
    from ..errors import MdpdslError
    from ..fmt import format_model
    from ..parse import parse

    try:
        return format_model(parse(text, path))
    except MdpdslError:
        return None
