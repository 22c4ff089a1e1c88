"""The ``.mdp`` language server (``mdpdsl lsp``), built on pygls.

Needs the ``lsp`` extra (``pip install 'mdpdsl[lsp]'``).  Features:

- **diagnostics** on open, change and save, from the real compiler: parsing,
  name resolution and type checks (:func:`mdpdsl.compiler.check`), then the
  model checks that evaluate every state (:func:`mdpdsl.lower.validate`:
  domains, probabilities, dead ends, clock claims) for models of at most
  :data:`VALIDATE_MAX_STATES` states;
- **hover** on a name: its declaration, and for a state component its domain,
  tags and initial values, for a label its members, plus the model's state
  count; on a builtin (``poisson_sf``, ...) or ``label``: what it means;
- **go to definition** of parameters, sets, constants, formulas, state
  components, actions, reward terms and labels;
- **completion**, **formatting** (through ``mdpdsl fmt``), **document
  symbols**, **references**, **rename** and **semantic tokens**
  (:mod:`.lsp_features`).

Hover and go-to-definition keep working on a document with errors: the last
declarations that parsed are kept, and a document that never parsed is
scanned for its declarations line by line.

The analysis (:class:`Analysis`, :mod:`.lsp_features`) is plain Python and
independent of pygls, so it is usable by other editor integrations too.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from .. import ast
from ..errors import Diagnostic, MdpdslError, Span
from ..values import format_state, format_value

__all__ = ["Analysis", "analyse", "build_server", "serve", "VALIDATE_MAX_STATES", "WORD_DOCS"]

#: Models up to this many states also get the per-state model checks on every edit.
VALIDATE_MAX_STATES = 2_000_000

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

#: Hover text of the builtins and of the keywords whose use is not obvious: word -> (signature, meaning).
WORD_DOCS = {
    "min": ("min(a, b, ...)", "The smallest argument (`real` if any argument is)."),
    "max": ("max(a, b, ...)", "The largest argument (`real` if any argument is)."),
    "abs": ("abs(x)", "Absolute value, of the same type."),
    "sqrt": ("sqrt(x)", "Square root (`real`); a negative `x` is error E407."),
    "floor": ("floor(x)", "The largest integer <= x (`int`)."),
    "ceil": ("ceil(x)", "The smallest integer >= x (`int`)."),
    "round": ("round(x)", "The nearest integer, halves to even (`int`)."),
    "real": ("real(x)", "`x` as a `real`."),
    "exp": ("exp(x)", "e to the power x (`real`); overflow is error E407."),
    "log": ("log(x)", "Natural logarithm (`real`); x <= 0 is error E407."),
    "pow": ("pow(a, b)", "`a ^ b`."),
    "poisson_pmf": ("poisson_pmf(k, lambda)", "P(X = k) for X ~ Poisson(lambda) (0 for k < 0); lambda < 0 is error E407."),
    "poisson_sf": ("poisson_sf(k, lambda)", "P(X >= k) for X ~ Poisson(lambda): the mass from k up (1 for k <= 0). "
                   "Note: scipy's `sf` is P(X > k)."),
    "binomial_pmf": ("binomial_pmf(k, n, p)", "P(X = k) for X ~ Binomial(n, p) (0 outside 0..n); n < 0 or p outside [0, 1] is error E407."),
    "binomial_sf": ("binomial_sf(k, n, p)", "P(X >= k) for X ~ Binomial(n, p) (1 for k <= 0, 0 for k > n). "
                    "Note: scipy's `sf` is P(X > k)."),
    "label": ("label NAME = CONDITION\nlabel NAME[k in S] = CONDITION",
              "A named set of states: in `model.labels` and in every export (DRN, PRISM `.lab`, PRISM language)."),
}


@dataclass
class Definition:
    """A declared name: what it is and where."""

    name: str
    kind: str  # param | set | const | formula | state | action | reward | label
    span: Span  # the name itself
    decl_span: Span  # the whole declaration


@dataclass
class Analysis:
    """What the language server knows about one document.

    Attributes
    ----------
    diagnostics:
        Problems found (empty when the model is valid).
    definitions:
        Declared names, from the last text that parsed (or, before any text
        parsed, from a line-by-line scan).
    tree:
        The syntax tree of ``text`` (``None`` when it does not parse).
    model_ir:
        The resolved model, when the text resolved without errors.
    text:
        The analysed text.
    """

    text: str
    path: str
    diagnostics: list[Diagnostic] = field(default_factory=list)
    definitions: dict[str, Definition] = field(default_factory=dict)
    tree: object = None
    model_ir: object = None
    validated: bool = False

    @property
    def n_states(self) -> Optional[int]:
        """States of the full product, or ``None`` if the model did not resolve."""
        if self.model_ir is None:
            return None
        return math.prod(c.size for c in self.model_ir.components)

    # ---------------------------------------------------------------- queries
    def word_at(self, line: int, character: int) -> Optional[tuple[str, int, int]]:
        """The identifier at a 0-based position (``character`` in UTF-16 units): ``(word, start, end)`` in code points."""
        lines = self.text.splitlines()
        if not 0 <= line < len(lines):
            return None
        src = lines[line]
        col = _utf16_to_index(src, character)
        for m in _IDENT.finditer(src):
            if m.start() <= col <= m.end():  # also just after the word, where editors put the cursor
                return m.group(), m.start(), m.end()
        return None

    def definition(self, name: str) -> Optional[Definition]:
        return self.definitions.get(name)

    def hover(self, name: str) -> Optional[str]:
        """Markdown hover text for ``name`` (``None`` if it names nothing)."""
        d = self.definitions.get(name)
        if d is None:
            doc = WORD_DOCS.get(name)
            return None if doc is None else f"```mdp\n{doc[0]}\n```\n\n{doc[1]}"
        lines = []
        mir = self.model_ir
        if d.kind == "state" and mir is not None:
            comps = [c for c in mir.components if c.family == name]
            if comps:
                c = comps[0]
                dom = c.domain_text()
                head = f"state {name}" + (f"[{c.index_set}]" if c.index_set else "") + f" : {dom}"
                lines.append(f"```mdp\n{head}\n```")
                facts = [f"domain `{dom}` ({c.size} value{'s' if c.size != 1 else ''})"]
                if len(comps) > 1 or c.index_set:
                    facts.append(f"{len(comps)} component{'s' if len(comps) != 1 else ''}: " + ", ".join(x.name for x in comps[:6])
                                 + (", ..." if len(comps) > 6 else ""))
                if c.tag:
                    facts.append(f"tag `{c.tag}`")
                if c.is_clock:
                    facts.append("clock (strictly increases on every step)")
                if c.init is not None:
                    vals = [c.format_digit(int(v)) for v in c.init]
                    facts.append("init " + (", ".join(vals[:8]) + (", ..." if len(vals) > 8 else "")))
                lines.append("\n".join(f"- {f}" for f in facts))
        if not lines:
            lines.append(f"```mdp\n{self._source(d.decl_span)}\n```")
            if d.kind == "param" and mir is not None and name in mir.params:
                lines.append(f"value `{format_value(mir.params[name])}`")
            if d.kind == "set" and mir is not None and name in mir.sets:
                s = mir.sets[name]
                lines.append(f"{s.size} element{'s' if s.size != 1 else ''}")
            if d.kind == "label" and mir is not None:
                lines.append(_label_facts(mir, name))
        if self.n_states is not None:
            lines.append(f"model `{mir.name}`: {self.n_states:,} states (full product), "
                         f"{len(mir.actions)} action{'s' if len(mir.actions) != 1 else ''}")
        return "\n\n".join(lines)

    def _source(self, span: Span) -> str:
        lines = self.text.splitlines()
        if span.line == span.end_line:
            return lines[span.line - 1][span.column - 1:span.end_column - 1]
        first = lines[span.line - 1][span.column - 1:]
        text = "\n".join([first] + lines[span.line:span.end_line - 1] + [lines[span.end_line - 1][:span.end_column - 1]])
        return text if len(text) < 600 else text[:600] + " ..."


def _label_facts(mir, name: str) -> str:
    """What the hover says of a label: its members, and where it goes."""
    members = [lab.name for lab in mir.labels if lab.family == name]
    head = (f"label `{name}`" if members == [name] else
            f"{len(members)} label{'s' if len(members) != 1 else ''}: " + ", ".join(f"`{m}`" for m in members[:6])
            + (", ..." if len(members) > 6 else ""))
    return head + " (in `model.labels` and every export, e.g. Storm's `Pmax=? [F \"...\"]`)"


def _definitions(model: ast.Model) -> dict[str, Definition]:
    kinds = {ast.Param: "param", ast.SetDecl: "set", ast.ConstDecl: "const", ast.Formula: "formula",
             ast.StateDecl: "state", ast.ActionDecl: "action", ast.RewardDecl: "reward", ast.LabelDecl: "label"}
    out: dict[str, Definition] = {}
    for item in model.items:
        kind = kinds.get(type(item))
        if kind is None:
            continue
        out.setdefault(item.name, Definition(item.name, kind, item.name_span, item.span))
    return out


_DECLARATION_LINE = re.compile(
    r"^[ \t]*(?P<kind>param|set|const|formula|state|action|reward|label)[ \t]+"
    r"(?:(?:tgts|obst)[ \t]+(?=[A-Za-z_][A-Za-z0-9_]*[ \t]*[\[:]))?(?P<name>[A-Za-z_][A-Za-z0-9_]*)", re.M)


def _scanned_definitions(text: str) -> dict[str, Definition]:
    """Declarations found line by line, for a text that does not parse (so hover and definition still work)."""
    out: dict[str, Definition] = {}
    for m in _DECLARATION_LINE.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        start = m.start("name") - (text.rfind("\n", 0, m.start()) + 1) + 1
        end_of_line = text.find("\n", m.end())
        width = (len(text) if end_of_line < 0 else end_of_line) - (text.rfind("\n", 0, m.start()) + 1)
        name = m.group("name")
        out.setdefault(name, Definition(name, m.group("kind"), Span(line, start, line, start + len(name)),
                                        Span(line, 1, line, width + 1)))
    return out


def analyse(text: str, path: str = "<string>", base_dir: Optional[str] = None,
            validate_max_states: Optional[int] = VALIDATE_MAX_STATES, previous: Optional[Analysis] = None,
            data_root: Optional[str] = None) -> Analysis:
    """Check ``text`` with the compiler and index its declarations.

    Parameters
    ----------
    text:
        The document.
    path:
        Its path (used in diagnostics; data files resolve against ``base_dir``).
    base_dir:
        Directory of the document.
    validate_max_states:
        Run the per-state model checks only up to this many states (``None``:
        always).
    previous:
        The last analysis of the document: its declarations are kept when the
        new text does not parse, so hover and go-to-definition keep working
        while the user types.
    data_root:
        For documents you do not trust: data files must resolve inside this
        directory (``E806`` otherwise; see :func:`mdpdsl.compiler.check`).

    Returns
    -------
    Analysis
    """
    from ..compiler import check
    from ..lower import validate
    from ..parse import parse

    an = Analysis(text=text, path=path)
    try:
        tree = parse(text, path)
    except MdpdslError as exc:
        an.diagnostics = list(exc.diagnostics)
        if previous is not None and previous.definitions:
            an.definitions = previous.definitions
            an.model_ir = previous.model_ir
        else:
            an.definitions = _scanned_definitions(text)
        return an
    an.tree = tree
    an.definitions = _definitions(tree)
    try:
        mir = check(text, path=path, base_dir=base_dir, data_root=data_root)
    except MdpdslError as exc:
        an.diagnostics = list(exc.diagnostics)
        if previous is not None:
            an.model_ir = previous.model_ir
        return an
    an.model_ir = mir
    n = an.n_states
    if validate_max_states is None or n <= validate_max_states:
        try:
            validate(mir, max_states=None)
            an.validated = True
        except MdpdslError as exc:
            an.diagnostics = list(exc.diagnostics)
    return an


# ---------------------------------------------------------------- positions


def _index_to_utf16(line: str, index: int) -> int:
    return sum(2 if ord(ch) > 0xFFFF else 1 for ch in line[:index])


def _utf16_to_index(line: str, units: int) -> int:
    n = 0
    for i, ch in enumerate(line):
        if n >= units:
            return i
        n += 2 if ord(ch) > 0xFFFF else 1
    return len(line)


def _lsp_range(text_lines: list[str], span: Optional[Span]):
    """0-based (line, UTF-16 character) start and end of a 1-based, end-exclusive span."""
    if span is None:
        return (0, 0), (0, 0)

    def pos(line, col):
        li = max(line - 1, 0)
        src = text_lines[li] if li < len(text_lines) else ""
        return li, _index_to_utf16(src, max(col - 1, 0))

    return pos(span.line, span.column), pos(span.end_line, span.end_column)


# ---------------------------------------------------------------- server


def _lsp_diagnostic(types, d: Diagnostic, lines: list[str], path: str):
    """One compiler diagnostic as an LSP diagnostic; one from another file (a data file) sits at the top."""
    same_file = d.path in (None, path, "<string>")
    (sl, sc), (el, ec) = _lsp_range(lines, d.span if same_file else None)
    msg = d.message if same_file or d.path is None else f"{d.location()}: {d.message}"
    extra = []
    if d.example_state is not None:
        extra.append(f"example state: {format_state(d.example_state)}")
    extra += [f"note: {n}" for n in d.notes]
    extra += [f"note: {label} (line {sp.line}, column {sp.column})" for sp, label in d.related]
    if d.hint:
        extra.append(f"hint: {d.hint}")
    return types.Diagnostic(
        range=types.Range(start=types.Position(line=sl, character=sc), end=types.Position(line=el, character=ec)),
        message="\n".join([msg] + extra),
        severity=types.DiagnosticSeverity.Warning if d.severity == "warning" else types.DiagnosticSeverity.Error,
        code=d.code, source="mdpdsl")


def _lsp_hover(types, an: Analysis, hit: tuple, line: int):
    """The hover of the word ``hit`` (``(name, start, end)``) on ``line``, or ``None``."""
    text = an.hover(hit[0])
    if text is None:
        return None
    src = an.text.splitlines()[line]
    rng = types.Range(start=types.Position(line=line, character=_index_to_utf16(src, hit[1])),
                      end=types.Position(line=line, character=_index_to_utf16(src, hit[2])))
    return types.Hover(contents=types.MarkupContent(kind=types.MarkupKind.Markdown, value=text), range=rng)


def _lsp_definition(types, an: Analysis, hit: tuple, uri: str):
    """Where the word ``hit`` is declared, as an LSP location in the same document, or ``None``."""
    d = an.definition(hit[0])
    if d is None:
        return None
    (sl, sc), (el, ec) = _lsp_range(an.text.splitlines(), d.span)
    return types.Location(uri=uri, range=types.Range(start=types.Position(line=sl, character=sc),
                                                     end=types.Position(line=el, character=ec)))


def build_server(data_root: Optional[str] = None):
    """The pygls :class:`~pygls.lsp.server.LanguageServer` with mdpdsl's features registered.

    ``data_root``: every document's data files must resolve inside it (see :func:`analyse`).
    """
    from lsprotocol import types
    from pygls.lsp.server import LanguageServer
    from pygls.uris import to_fs_path

    from .. import __version__

    server = LanguageServer("mdpdsl", __version__)
    analyses: dict[str, Analysis] = {}

    def run(uri: str, version: Optional[int]) -> None:
        doc = server.workspace.get_text_document(uri)
        fs = to_fs_path(uri) if uri.startswith("file:") else None
        path = fs or uri
        base = str(Path(fs).parent) if fs else None
        an = analyse(doc.source, path, base, previous=analyses.get(uri), data_root=data_root)
        analyses[uri] = an
        lines = doc.source.splitlines()
        diags = [_lsp_diagnostic(types, d, lines, path) for d in an.diagnostics]
        server.text_document_publish_diagnostics(types.PublishDiagnosticsParams(uri=uri, diagnostics=diags, version=version))

    @server.feature(types.TEXT_DOCUMENT_DID_OPEN)
    def did_open(ls, params: types.DidOpenTextDocumentParams):
        run(params.text_document.uri, params.text_document.version)

    @server.feature(types.TEXT_DOCUMENT_DID_CHANGE)
    def did_change(ls, params: types.DidChangeTextDocumentParams):
        run(params.text_document.uri, params.text_document.version)

    @server.feature(types.TEXT_DOCUMENT_DID_SAVE)
    def did_save(ls, params: types.DidSaveTextDocumentParams):
        run(params.text_document.uri, None)

    @server.feature(types.TEXT_DOCUMENT_DID_CLOSE)
    def did_close(ls, params: types.DidCloseTextDocumentParams):
        analyses.pop(params.text_document.uri, None)
        server.text_document_publish_diagnostics(types.PublishDiagnosticsParams(uri=params.text_document.uri, diagnostics=[]))

    def lookup(params):
        an = analyses.get(params.text_document.uri)
        if an is None:
            return None, None
        hit = an.word_at(params.position.line, params.position.character)
        return an, hit

    @server.feature(types.TEXT_DOCUMENT_HOVER)
    def hover(ls, params: types.HoverParams):
        an, hit = lookup(params)
        return None if hit is None else _lsp_hover(types, an, hit, params.position.line)

    @server.feature(types.TEXT_DOCUMENT_DEFINITION)
    def definition(ls, params: types.DefinitionParams):
        an, hit = lookup(params)
        return None if hit is None else _lsp_definition(types, an, hit, params.text_document.uri)

    _register_editing_features(server, types, analyses, lookup)
    return server


def _register_editing_features(server, types, analyses: dict, lookup) -> None:
    """Completion, formatting, document symbols, references, rename and semantic tokens (see :mod:`.lsp_features`)."""
    _register_text_features(server, types, analyses)
    _register_symbol_features(server, types, analyses, lookup)


def _span_range(types, an, span):
    """The LSP range of a source span of the analysed document ``an``."""
    (sl, sc), (el, ec) = _lsp_range(an.text.splitlines(), span)
    return types.Range(start=types.Position(line=sl, character=sc), end=types.Position(line=el, character=ec))


def _register_text_features(server, types, analyses: dict) -> None:
    """Completion, formatting and semantic tokens: features over the document's text."""
    from . import lsp_features as features

    @server.feature(types.TEXT_DOCUMENT_COMPLETION, types.CompletionOptions(trigger_characters=["[", "("]))
    def completion(ls, params: types.CompletionParams):
        an = analyses.get(params.text_document.uri)
        if an is None:
            return None
        lines = an.text.splitlines()
        line = params.position.line
        col = _utf16_to_index(lines[line], params.position.character) + 1 if line < len(lines) else 1
        items = [types.CompletionItem(label=c.label, kind=types.CompletionItemKind(_COMPLETION_KINDS.get(c.kind, 6)),
                                      detail=c.detail)
                 for c in features.completions(an, line + 1, col)]
        return types.CompletionList(is_incomplete=False, items=items)

    @server.feature(types.TEXT_DOCUMENT_FORMATTING)
    def formatting(ls, params: types.DocumentFormattingParams):
        an = analyses.get(params.text_document.uri)
        text = server.workspace.get_text_document(params.text_document.uri).source
        out = features.formatted(text, an.path if an is not None else params.text_document.uri)
        if out is None or out == text:
            return []  # a document that does not parse is left alone (its diagnostics say why)
        lines = text.splitlines()
        end = types.Position(line=len(lines), character=0)
        return [types.TextEdit(range=types.Range(start=types.Position(line=0, character=0), end=end), new_text=out)]

    legend = types.SemanticTokensLegend(token_types=list(features.TOKEN_TYPES),
                                        token_modifiers=list(features.TOKEN_MODIFIERS))

    @server.feature(types.TEXT_DOCUMENT_SEMANTIC_TOKENS_FULL, legend)
    def semantic_tokens_full(ls, params: types.SemanticTokensParams):
        an = analyses.get(params.text_document.uri)
        if an is None:
            return types.SemanticTokens(data=[])
        return types.SemanticTokens(data=_encode_tokens(an.text.splitlines(), features.semantic_tokens(an)))


def _register_symbol_features(server, types, analyses: dict, lookup) -> None:
    """Document symbols, references and rename: features over the names the analysis found."""
    from pygls.exceptions import JsonRpcInvalidParams

    from . import lsp_features as features

    def rng(an, span):
        return _span_range(types, an, span)

    @server.feature(types.TEXT_DOCUMENT_DOCUMENT_SYMBOL)
    def document_symbol(ls, params: types.DocumentSymbolParams):
        an = analyses.get(params.text_document.uri)
        if an is None:
            return None

        def convert(sym):
            return types.DocumentSymbol(name=sym.name, kind=types.SymbolKind(_SYMBOL_KINDS.get(sym.kind, 13)),
                                        detail=sym.detail or None, range=rng(an, sym.span),
                                        selection_range=rng(an, sym.selection),
                                        children=[convert(c) for c in sym.children] or None)

        return [convert(sym) for sym in features.document_symbols(an)]

    @server.feature(types.TEXT_DOCUMENT_REFERENCES)
    def references(ls, params: types.ReferenceParams):
        an, hit = lookup(params)
        if hit is None or hit[0] not in an.definitions:
            return None
        spans = features.references(an, hit[0], params.context.include_declaration)
        return [types.Location(uri=params.text_document.uri, range=rng(an, s)) for s in spans]

    @server.feature(types.TEXT_DOCUMENT_PREPARE_RENAME)
    def prepare_rename(ls, params: types.PrepareRenameParams):
        an, hit = lookup(params)
        if hit is None or hit[0] not in an.definitions:
            return None
        why = features.check_new_name(an, hit[0], hit[0])
        if why is not None:
            raise JsonRpcInvalidParams(why)
        src = an.text.splitlines()[params.position.line]
        return types.Range(start=types.Position(line=params.position.line, character=_index_to_utf16(src, hit[1])),
                           end=types.Position(line=params.position.line, character=_index_to_utf16(src, hit[2])))

    @server.feature(types.TEXT_DOCUMENT_RENAME)
    def rename(ls, params: types.RenameParams):
        an, hit = lookup(params)
        if hit is None or hit[0] not in an.definitions:
            return None
        why = features.check_new_name(an, hit[0], params.new_name)
        if why is not None:
            raise JsonRpcInvalidParams(why)
        edits = [types.TextEdit(range=rng(an, s), new_text=params.new_name) for s in features.rename_spans(an, hit[0])]
        return types.WorkspaceEdit(changes={params.text_document.uri: edits})


def _encode_tokens(lines: list[str], tokens) -> list[int]:
    """LSP's relative encoding of ``(line, column, length, type, modifiers)`` tokens (UTF-16 columns)."""
    from .lsp_features import TOKEN_MODIFIERS, TOKEN_TYPES

    types_ = {t: i for i, t in enumerate(TOKEN_TYPES)}
    bits = {m: 1 << i for i, m in enumerate(TOKEN_MODIFIERS)}
    data: list[int] = []
    prev_line, prev_col = 0, 0
    for line, col, length, ty, mods in tokens:
        src = lines[line - 1]
        start = _index_to_utf16(src, col - 1)
        width = _index_to_utf16(src, col - 1 + length) - start
        li = line - 1
        data += [li - prev_line, start - prev_col if li == prev_line else start, width, types_[ty],
                 sum(bits[m] for m in mods)]
        prev_line, prev_col = li, start
    return data


# LSP CompletionItemKind and SymbolKind numbers (the protocol's enumerations).
_COMPLETION_KINDS = {"keyword": 14, "param": 21, "set": 13, "const": 21, "formula": 3, "state": 6, "action": 2,
                     "reward": 10, "label": 23, "enum": 20, "local": 6, "function": 3}
_SYMBOL_KINDS = {"param": 14, "set": 10, "enum": 22, "const": 14, "table": 18, "formula": 12, "state": 13,
                 "family": 18, "action": 6, "reward": 7, "label": 24, "condition": 24}


def serve(data_root: Optional[str] = None) -> None:
    """Run the language server on stdin/stdout until the client exits (``data_root``: see :func:`build_server`)."""
    build_server(data_root).start_io()
