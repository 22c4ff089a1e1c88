"""Stage 1: source text -> :class:`mdpdsl.ast.Model`.

The grammar lives in ``grammars/mdp.lark`` (shipped inside the wheel as
``mdpdsl/grammars/mdp.lark``).  Lark's LALR parser builds a parse tree that a
:class:`lark.Transformer` turns into the dataclass AST; lark's exceptions are
converted into :class:`~mdpdsl.errors.MdpdslError` with a caret and a hint.
"""

from __future__ import annotations

import difflib
import functools
import re
from importlib import resources
from pathlib import Path

import lark
from lark import Token, Transformer, v_args

from . import ast
from .errors import Diagnostic, MdpdslError, Span

__all__ = ["parse", "grammar_text", "KEYWORDS"]

KEYWORDS = frozenset(
    """mdp discount param set const load column formula state bool clock init when action
    terminal reward on goal heuristic leg finish arrive if then else and or not in for skip
    true false sum exists forall count min max rows div""".split()
)


def grammar_text() -> str:
    """Return the text of the language grammar (``grammars/mdp.lark``)."""
    try:
        return (resources.files("mdpdsl.grammars") / "mdp.lark").read_text(encoding="utf-8")
    except (FileNotFoundError, ModuleNotFoundError, NotADirectoryError):
        # A source checkout run without installing: the grammar sits beside the package.
        return (Path(__file__).resolve().parent.parent / "grammars" / "mdp.lark").read_text(encoding="utf-8")


@functools.lru_cache(maxsize=1)
def _parser() -> lark.Lark:
    options = dict(parser="lalr", lexer="contextual", propagate_positions=True, maybe_placeholders=True)
    try:
        # The LALR tables take ~0.2 s to build; lark caches them in the temp directory,
        # keyed by the grammar's hash, so every later process starts faster.
        return lark.Lark(grammar_text(), cache=True, **options)
    except OSError:  # an unwritable temp directory: build the tables every time
        return lark.Lark(grammar_text(), **options)


def _span_of(meta) -> Span:
    return Span(meta.line, meta.column, meta.end_line, meta.end_column)


def _tok_span(tok: Token) -> Span:
    return Span(tok.line, tok.column, tok.end_line, tok.end_column)


@v_args(meta=True)
class _ToAst(Transformer):
    # ---------------------------------------------------------------- literals
    def int_lit(self, meta, children):
        return ast.IntLit(int(children[0]), _span_of(meta))

    def real_lit(self, meta, children):
        return ast.RealLit(float(children[0]), str(children[0]), _span_of(meta))

    def true_lit(self, meta, children):
        return ast.BoolLit(True, _span_of(meta))

    def false_lit(self, meta, children):
        return ast.BoolLit(False, _span_of(meta))

    def name(self, meta, children):
        return ast.Name(str(children[0]), _span_of(meta))

    def action_var(self, meta, children):
        return ast.ActionVar(_span_of(meta))

    def args(self, meta, children):
        return list(children)

    def call(self, meta, children):
        fn, args = children
        return ast.Call(str(fn), args, _span_of(meta), _tok_span(fn))

    def index(self, meta, children):
        name, args = children
        return ast.Index(str(name), args, _span_of(meta), _tok_span(name))

    def tuple(self, meta, children):
        return ast.Tuple(list(children), _span_of(meta))

    # ---------------------------------------------------------------- operators
    def neg(self, meta, children):
        return ast.Unary("-", children[0], _span_of(meta))

    def not_(self, meta, children):
        return ast.Unary("not", children[0], _span_of(meta))

    def pow(self, meta, children):
        return ast.Binary("^", children[0], children[1], _span_of(meta))

    def binary(self, meta, children):
        left, op, right = children
        op = "//" if str(op) == "div" else str(op)  # integer (floored) division
        return ast.Binary(op, left, right, _span_of(meta))

    def and_(self, meta, children):
        return ast.Binary("and", children[0], children[1], _span_of(meta))

    def or_(self, meta, children):
        return ast.Binary("or", children[0], children[1], _span_of(meta))

    def compare(self, meta, children):
        left, op, right = children
        return ast.Compare(str(op), left, right, _span_of(meta))

    def member(self, meta, children):
        return ast.Member(children[0], children[1], _span_of(meta))

    def cond(self, meta, children):
        return ast.Cond(children[0], children[1], children[2], _span_of(meta))

    def aggregate(self, meta, children):
        kind, var, domain, body = children
        return ast.Aggregate(str(kind), str(var), domain, body, _span_of(meta))

    # ---------------------------------------------------------------- sets
    def set_named(self, meta, children):
        return ast.SetNamed(children[0], _span_of(meta))

    def set_range(self, meta, children):
        return ast.SetRange(children[0], children[1], _span_of(meta))

    def set_literal(self, meta, children):
        items = [c for c in children if c is not None]
        return ast.SetLiteral(items, _span_of(meta))

    # ---------------------------------------------------------------- declarations
    def start(self, meta, children):
        header, *items = children
        name, name_span = header
        return ast.Model(name, list(items), _span_of(meta), name_span)

    def header(self, meta, children):
        return (str(children[0]), _tok_span(children[0]))

    def discount_decl(self, meta, children):
        return ast.Discount(children[0], _span_of(meta))

    def param_decl(self, meta, children):
        name, expr = children
        return ast.Param(str(name), expr, _span_of(meta), _tok_span(name))

    def set_decl(self, meta, children):
        name, value = children
        return ast.SetDecl(str(name), value, _span_of(meta), _tok_span(name))

    def index_domain(self, meta, children):
        var, dom = children
        return (str(var) if var is not None else None, dom)

    def index_domains(self, meta, children):
        return list(children)

    def const_decl(self, meta, children):
        name, domains, value = children
        return ast.ConstDecl(str(name), domains or [], value, _span_of(meta), _tok_span(name))

    def mapping(self, meta, children):
        return ast.Mapping([c for c in children if c is not None], _span_of(meta))

    def map_entry(self, meta, children):
        key, value = children
        return ast.MapEntry(key, value, _span_of(meta))

    def key_name(self, meta, children):
        return str(children[0])

    def key_int(self, meta, children):
        return children[0]

    def key_tuple(self, meta, children):
        return tuple(children)

    def signed_int(self, meta, children):
        if len(children) == 1:
            return int(children[0])
        return -int(children[-1])

    def array(self, meta, children):
        return ast.ArrayLit([c for c in children if c is not None], _span_of(meta))

    def load(self, meta, children):
        path, column, rows = children
        return ast.Load(str(path)[1:-1], str(column) if column is not None else None, rows, _span_of(meta))

    def formula_params(self, meta, children):
        return [str(c) for c in children]

    def formula_decl(self, meta, children):
        name, params, body = children
        return ast.Formula(str(name), params or [], body, _span_of(meta), _tok_span(name))

    def binder(self, meta, children):
        var, dom = children
        return ast.Binder(str(var), dom, _span_of(meta))

    def dom_bool(self, meta, children):
        return ast.BoolDomain(_span_of(meta))

    def dom_set(self, meta, children):
        return children[0]

    def mod_clock(self, meta, children):
        return ("clock", _span_of(meta))

    def mod_init(self, meta, children):
        return ("init", children[0])

    def mod_tag(self, meta, children):
        return ("tag", (str(children[0]), _tok_span(children[0])))

    def state_decl(self, meta, children):
        name, binder, domain, *mods = children
        tags, clock, init = [], None, None
        for kind, value in mods:
            if kind == "clock":
                clock = value
            elif kind == "init":
                init = value
            else:
                tags.append(value)
        return ast.StateDecl(str(name), binder, domain, tags, clock, init, _span_of(meta), _tok_span(name))

    def init_decl(self, meta, children):
        return ast.InitDecl(children[0], _span_of(meta))

    def lvalue(self, meta, children):
        name = children[0]
        args = children[1] if len(children) > 1 else []
        return (str(name), args, _tok_span(name))

    def assignment(self, meta, children):
        (target, args, tspan), value = children
        return ast.Assign(target, args, value, _span_of(meta), tspan)

    def for_update(self, meta, children):
        var, dom, body = children
        updates = body if isinstance(body, list) else [body]
        return ast.ForUpdate(str(var), dom, updates, _span_of(meta))

    def skip(self, meta, children):
        return ast.Skip(_span_of(meta))

    def updates(self, meta, children):
        return list(children)

    def prob_outcome(self, meta, children):
        return ast.Outcome(children[0], children[1], _span_of(meta))

    def sure_outcome(self, meta, children):
        return ast.Outcome(None, children[0], _span_of(meta))

    def outcomes(self, meta, children):
        return list(children)

    def action_decl(self, meta, children):
        name, binder, guard, outcomes = children
        return ast.ActionDecl(str(name), binder, guard, outcomes, _span_of(meta), _tok_span(name))

    def terminal_decl(self, meta, children):
        return ast.TerminalDecl(children[0], _span_of(meta))

    def action_ref(self, meta, children):
        name, args = children
        return ast.ActionRef(str(name), args or [], _span_of(meta))

    def reward_on(self, meta, children):
        return list(children)

    def reward_decl(self, meta, children):
        first, second, binder, value, guard, on = children
        if second is None:
            tag, tag_span, name = None, None, first
        else:
            tag, tag_span, name = str(first), _tok_span(first), second
        return ast.RewardDecl(tag, tag_span, str(name), binder, value, guard, on or [], _span_of(meta), _tok_span(name))

    def goal_decl(self, meta, children):
        return ast.GoalDecl(children[0], children[1], _span_of(meta))

    def heuristic_discount(self, meta, children):
        return ast.HeuristicDiscount(str(children[0]), _span_of(meta), _tok_span(children[0]))

    def heuristic_reward(self, meta, children):
        return ast.HeuristicReward(children[0], _span_of(meta))

    def heuristic_leg(self, meta, children):
        return ast.HeuristicLeg(children[0], children[1], _span_of(meta))

    def heuristic_finish(self, meta, children):
        return ast.HeuristicFinish(children[0], _span_of(meta))

    def heuristic_arrive(self, meta, children):
        return ast.HeuristicArrive(children[0], children[1], _span_of(meta))


# Friendly names for the grammar's terminals, used in "expected ..." messages.
_TERMINAL_NAMES = {
    "NAME": "a name",
    "INT": "an integer",
    "FLOAT": "a number",
    "STRING": 'a "quoted path"',
    "COLON": "':'",
    "COMMA": "','",
    "LPAR": "'('",
    "RPAR": "')'",
    "LSQB": "'['",
    "RSQB": "']'",
    "LBRACE": "'{'",
    "RBRACE": "'}'",
    "EQUAL": "'='",
    "VBAR": "'|'",
    "QUOTE": "\"'\" (the prime of an update, as in x' = ...)",
    "COMPARE": "a comparison",
    "ADD_OP": "'+' or '-'",
    "MUL_OP": "'*' or '/'",
    "MINUS": "'-'",
    "CIRCUMFLEX": "'^'",
    "AGGREGATE": "an aggregate (sum, exists, forall, count)",
    "MINMAX": "'min' or 'max'",
    "__ANON_0": "'..'",
    "_INIT_WHEN": "'init when'",
    "$END": "the end of the file",
}

_DECL_STARTS = ["param", "set", "const", "formula", "state", "init", "action", "terminal", "reward", "goal", "heuristic", "discount"]
# Terminals that can start an expression, and the binary operators.
_EXPR_STARTS = {"INT", "FLOAT", "NAME", "LPAR", "MINUS", "TRUE", "FALSE", "IF", "NOT", "AGGREGATE", "MINMAX", "ACTION"}
_OPERATORS = {"ADD_OP", "MUL_OP", "DIV", "CIRCUMFLEX", "COMPARE", "AND", "OR", "IN"}
_DECL_TERMINALS = {d.upper() for d in _DECL_STARTS} | {"_INIT_WHEN"}
_DECLARATION = "a declaration (param, set, const, formula, state, action, reward, terminal, ...)"


def _expected_groups(expected: set[str]) -> tuple[list[str], set[str]]:
    """Summarise an expected-terminal set as phrases ("an expression", "an operator", ...).

    Returns the phrases and the terminals they do not cover.
    """
    exp = {e.upper() if e != "$END" else e for e in expected}
    groups = []
    if "INT" in exp and "NAME" in exp and "LPAR" in exp:
        if "BOOL" in exp:
            groups.append("a domain (bool, lo..hi, {a, b, ...} or a set's name)")
            exp -= {"BOOL", "LBRACE"}
        elif "SKIP" in exp or "FOR" in exp:
            groups.append("a probability or an update (x' = ..., for ..., skip)")
            exp -= {"SKIP", "FOR"}
        elif "LBRACE" in exp:
            groups.append("a value or a set")
            exp -= {"LBRACE"}
        else:
            groups.append("an expression")
        exp -= _EXPR_STARTS
    if len(exp & _OPERATORS) >= 2:
        groups.append("an operator")
        exp -= _OPERATORS
    if len(exp & _DECL_TERMINALS) >= 3:
        groups.append(_DECLARATION)
        exp -= _DECL_TERMINALS
    return groups, exp


def _describe_expected(expected: set[str]) -> list[str]:
    """Friendly, ordered descriptions of what the parser would have accepted."""
    groups, rest = _expected_groups(expected)
    out = []
    if "CLOCK" in rest:  # after a state's domain: a bare name is a tag
        out.append("'init'")
    for name in sorted(rest):
        if name == "$END":
            continue
        if name == "NAME" and "CLOCK" in rest:
            out.append("a tag (telemetry or tracking)")
        elif name in _TERMINAL_NAMES:
            out.append(_TERMINAL_NAMES[name])
        elif name.isupper():
            # Keyword terminals in lark are named after their text, upper-cased.
            out.append(f"'{name.lower()}'")
        else:
            out.append(name)
    out = sorted(set(out))
    # Punctuation and keywords first, then the broad groups, then the end of the file.
    out += groups
    if "$END" in rest:
        out.append(_TERMINAL_NAMES["$END"])
    return out


def _join_or(names: list[str]) -> str:
    return ", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else names[0]


def _code_chars(text: str):
    """(position, char) of the characters outside comments and strings."""
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch == "#" or text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if ch == '"':
            j = text.find('"', i + 1)
            nl = text.find("\n", i + 1)
            if j < 0 or (0 <= nl < j):
                i = n if nl < 0 else nl
            else:
                i = j + 1
            continue
        yield i, ch
        i += 1


def _unclosed_bracket(text: str) -> int | None:
    """Position of the innermost bracket left open at the end of ``text``."""
    pairs = {")": "(", "]": "[", "}": "{"}
    stack = []
    for pos, ch in _code_chars(text):
        if ch in "([{":
            stack.append((pos, ch))
        elif ch in pairs:
            if stack and stack[-1][1] == pairs[ch]:
                stack.pop()
            else:
                return None  # unbalanced the other way: no clear story to tell
    return stack[-1][0] if stack else None


def _line_col(text: str, pos: int) -> tuple[int, int]:
    line = text.count("\n", 0, pos) + 1
    return line, pos - (text.rfind("\n", 0, pos) + 1) + 1


_COLON_HINTS = {
    "state": "write ':' after the component name, as in 'state x : 1..10'",
    "action": "write ':' between the action's name (or guard) and its outcomes, as in 'action go when x < 9 : x' = x + 1'",
    "reward": "write ':' between the reward's name and its value, as in 'reward tgts bonus : 5 when done'",
    "goal": "write ':' before the goal condition, as in 'goal[k in targets] : done[k]'",
    "heuristic": "write ':' after the heuristic's head, as in 'heuristic reward : ...'",
}


def _current_keyword(text_before: str) -> str | None:
    """The keyword of the declaration being parsed (the last one starting a line)."""
    found = None
    for mo in re.finditer(r"(?m)^[ \t]*(" + "|".join(_DECL_STARTS) + r")\b", text_before):
        found = mo.group(1)
    return found


def _misspelled_keyword(token: Token, text_before: str) -> str | None:
    """A hint when the declaration's first word is a near-miss of a keyword (``actoin``)."""
    line_start = text_before.rfind("\n") + 1
    if token.type == "NAME" and text_before[line_start:].strip() == "":
        word = str(token)
    else:
        mo = re.match(r"[ \t]*([A-Za-z_][A-Za-z0-9_]*)\b", text_before[line_start:])
        if mo is None:
            return None
        word = mo.group(1)
    if word in KEYWORDS:
        return None
    close = difflib.get_close_matches(word, _DECL_STARTS, n=1, cutoff=0.75)
    if not close:
        return None
    return f"'{word}' is not a keyword; did you mean '{close[0]}'?"


def _hint_for(token: Token | None, expected: set[str], text_before: str, text: str = "") -> str | None:
    exp = {e.upper() if e != "$END" else e for e in expected}
    tok = str(token) if token is not None else ""
    at_end = token is not None and token.type == "$END"
    groups, _rest = _expected_groups(exp)
    open_pos = _unclosed_bracket(text_before)
    if open_pos is not None and (at_end or (token is not None and token.type in _DECL_TERMINALS)):
        line, col = _line_col(text_before, open_pos)
        return f"the '{text_before[open_pos]}' on line {line}, column {col} is never closed"
    if token is not None and not at_end:
        miss = _misspelled_keyword(token, text_before)
        if miss:
            return miss
    if "QUOTE" in exp:
        return "updates name the next value with a prime: write x' = ..."
    if tok == "=" and "COMPARE" in exp:
        return "use '==' to compare; '=' only appears in declarations and updates"
    if token is not None and token.type == "NAME" and "COMMA" in exp and text[token.end_pos: token.end_pos + 1] == "'":
        return "separate the updates of an outcome with ',' (and outcomes with '|')"
    if token is not None and token.type == "NAME" and "COLON" in exp and "IN" in exp and text[token.end_pos: token.end_pos + 1] == "'":
        return "write ':' between an outcome's probability and its updates, as in 0.5 : x' = 1"
    if "COLON" in exp and len(exp) <= 4:
        kw = _current_keyword(text_before)
        return _COLON_HINTS.get(kw, "expected ':' here")
    if "MDP" in exp:
        return "a model starts with its header, e.g. 'mdp rover'"
    if tok in ("&&", "&"):
        return "write 'and'"
    if tok in ("||",):
        return "write 'or'"
    if at_end:
        if "an expression" in groups or "an operator" in groups or exp & {"THEN", "ELSE"}:
            return "the file ended in the middle of an expression"
        return "the file ended in the middle of a declaration"
    return None


def _friendly_char(ch: str) -> str | None:
    return {
        "&": "use 'and' instead of '&&'",
        "|": "use 'or' instead of '||'",
        "!": "use 'not' (and '!=' for inequality)",
        "'": "a prime is only allowed right after a component name in an update (x' = ...)",
        ";": "declarations need no ';' — each starts with its keyword",
    }.get(ch)


def parse(text: str, path: str = "<string>") -> ast.Model:
    """Parse ``.mdp`` source text into an AST.

    Parameters
    ----------
    text:
        The model source.
    path:
        Shown in diagnostics; relative data-file paths are resolved against it.

    Raises
    ------
    MdpdslError
        With code ``E100``/``E101``/``E102`` on syntax errors.
    """
    if text.startswith("\ufeff"):  # a UTF-8 byte-order mark, as some editors write
        text = text[1:]
    try:
        tree = _parser().parse(text)
    except lark.exceptions.UnexpectedToken as exc:
        raise _token_error(exc, text, path) from None
    except lark.exceptions.UnexpectedCharacters as exc:
        raise _char_error(exc, text, path) from None
    except lark.exceptions.UnexpectedEOF:  # pragma: no cover - LALR reports UnexpectedToken($END)
        span = _end_span(text)
        raise MdpdslError(Diagnostic("E101", "unexpected end of file", span, path), {path: text}) from None
    try:
        model = _ToAst().transform(tree)
    except lark.exceptions.VisitError as exc:  # a transformer bug, not the user's
        raise exc.orig_exc from None
    model.path = path
    model.text = text
    return model


def _end_span(text: str) -> Span:
    lines = text.splitlines() or [""]
    return Span(len(lines), len(lines[-1]) + 1, len(lines), len(lines[-1]) + 2)


def _acceptable(exc, fallback) -> set[str]:
    """The terminals the parser would really accept at the error.

    ``exc.expected`` of an LALR parser also lists look-aheads of reductions that
    fail later; replaying the parser state (``accepts``) gives the exact set.
    """
    ip = getattr(exc, "interactive_parser", None)
    if ip is not None:
        try:
            got = set(ip.accepts())
        except Exception:  # pragma: no cover - best effort; fall back to lark's own list
            got = set()
        if got:
            return got
    return set(fallback or ())


def _token_error(exc: lark.exceptions.UnexpectedToken, text: str, path: str) -> MdpdslError:
    token = exc.token
    expected = _acceptable(exc, exc.expected)
    if token.type == "$END":
        span = _end_span(text)
        msg = "unexpected end of file"
        code = "E101"
        text_before = text
    else:
        span = _tok_span(token)
        msg = f"unexpected {_describe_token(token)}"
        code = "E100"
        text_before = text[: token.start_pos] if token.start_pos is not None else ""
    missing = _missing_value(token, text, path)
    if missing is not None:
        return MdpdslError(missing, {path: text})
    names = _describe_expected(expected)
    if names:
        msg += "; expected " + _join_or(names)
    hint = _hint_for(token, expected, text_before, text)
    return MdpdslError(Diagnostic(code, msg, span, path, hint=hint), {path: text})


# Words and symbols after which a value must follow (an expression, a domain, a set).
_NEEDS_VALUE_WORDS = {"init", "when", "then", "else", "in", "and", "or", "not", "on", "discount", "div"}
_NEEDS_VALUE_SYMBOLS = ("==", "!=", "<=", ">=", "..", "=", ":", ",", "(", "[", "{", "+", "-", "*", "/", "%", "^", "|",
                        "<", ">")
_LINE_START_DECL = re.compile(r"(?m)^[ \t]*(" + "|".join(_DECL_STARTS) + r")\b")


def _missing_value(token: Token, text: str, path: str) -> Diagnostic | None:
    """``E103`` when a declaration stopped before its value and the parser read the next declaration as that value.

    ``state done : bool init`` followed by ``reward r : 1`` parses ``reward`` as
    the initial value and fails later, at ``:``; the mistake is the missing
    value after ``init``.  Recognised when the last declaration keyword that
    starts a line before the error follows a word or symbol that needs a value.
    """
    end = token.start_pos if token.type != "$END" and token.start_pos is not None else len(text)
    # Only blanks precede such a keyword on its line, so it is never inside a comment or a string.
    starts = list(_LINE_START_DECL.finditer(text, 0, end))
    if not starts:
        return None
    kw = starts[-1]
    prev = _last_code_token(text, kw.start(1))
    if prev is None:
        return None
    word, pos = prev
    if not (word in _NEEDS_VALUE_WORDS or word in _NEEDS_VALUE_SYMBOLS):
        return None
    line, col = _line_col(text, pos + len(word))
    kw_line, _ = _line_col(text, kw.start(1))
    return Diagnostic("E103", f"expected a value after '{word}'", Span(line, col, line, col + 1), path,
                      hint=f"the value is missing: '{kw.group(1)}' on line {kw_line} starts the next declaration")


def _last_code_token(text: str, before: int) -> tuple[str, int] | None:
    """The last token before position ``before`` outside comments and strings: ``(text, position)``."""
    code = list(_code_chars(text[:before]))
    i = len(code) - 1
    while i >= 0 and code[i][1].isspace():
        i -= 1
    if i < 0:
        return None
    end = i
    if code[i][1].isalnum() or code[i][1] == "_":
        while i > 0 and (code[i - 1][1].isalnum() or code[i - 1][1] == "_") and code[i - 1][0] == code[i][0] - 1:
            i -= 1
        return "".join(ch for _, ch in code[i:end + 1]), code[i][0]
    two = "".join(ch for _, ch in code[max(i - 1, 0):i + 1])
    if i > 0 and code[i - 1][0] == code[i][0] - 1 and two in _NEEDS_VALUE_SYMBOLS:
        return two, code[i - 1][0]
    return code[i][1], code[i][0]


def _describe_token(token: Token) -> str:
    value = str(token)
    if token.type == "NAME":
        return f"name '{value}'"
    if token.type in ("INT", "FLOAT"):
        return f"number {value}"
    if value == "'":
        return "prime \"'\""
    if token.type == "STRING":
        return f"string {value}"
    if value.lower() in KEYWORDS:
        return f"keyword '{value}'"
    return f"'{value}'"


def _char_error(exc: lark.exceptions.UnexpectedCharacters, text: str, path: str) -> MdpdslError:
    ch = text[exc.pos_in_stream] if exc.pos_in_stream < len(text) else ""
    span = Span(exc.line, exc.column, exc.line, exc.column + 1)
    nxt = text[exc.pos_in_stream: exc.pos_in_stream + 2]
    if nxt in ("&&", "||"):
        span = Span(exc.line, exc.column, exc.line, exc.column + 2)
    hint = _friendly_char(ch)
    if hint is None and ch.isalpha() and not ch.isascii():
        hint = "names use ASCII letters, digits and '_' only"
    allowed = _acceptable(exc, getattr(exc, "allowed", None))
    if ch == '"':
        msg = "unterminated string"
        hint = "a string (a data-file path) must be closed with '\"' on the same line"
    elif ch == "'" or (allowed and ch not in "&|!;"):
        msg = f"unexpected character {ch!r}"
        names = _describe_expected(allowed)
        if names:
            msg += "; expected " + _join_or(names)
    else:
        msg = f"invalid character {ch!r}"
    return MdpdslError(Diagnostic("E102", msg, span, path, hint=hint), {path: text})
