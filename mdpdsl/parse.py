"""Stage 1: source text -> :class:`mdpdsl.ast.Model`.

The grammar lives in ``grammars/mdp.lark`` (shipped inside the wheel as
``mdpdsl/grammars/mdp.lark``).  Lark's LALR parser builds a parse tree that a
:class:`lark.Transformer` turns into the dataclass AST; lark's exceptions are
converted into :class:`~mdpdsl.errors.MdpdslError` with a caret and a hint.
"""

from __future__ import annotations

import functools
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
    true false sum exists forall count min max rows""".split()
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
    return lark.Lark(
        grammar_text(),
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        maybe_placeholders=True,
    )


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
        return ast.Binary(str(op), left, right, _span_of(meta))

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
    "$END": "end of file",
}

_DECL_STARTS = ["param", "set", "const", "formula", "state", "init", "action", "terminal", "reward", "goal", "heuristic", "discount"]


def _describe_expected(expected: set[str]) -> list[str]:
    out = []
    for name in sorted(expected):
        if name in _TERMINAL_NAMES:
            out.append(_TERMINAL_NAMES[name])
        elif name.isupper():
            kw = name.lower()
            out.append(f"'{kw}'")
        else:
            out.append(name)
    # Keyword terminals in lark are named after their text, upper-cased.
    return sorted(set(out))


def _hint_for(token: Token | None, expected: set[str], text_before: str) -> str | None:
    exp = {e.upper() for e in expected}
    tok = str(token) if token is not None else ""
    if "COLON" in exp and token is not None and token.type in ("NAME",):
        if text_before.rstrip().split()[:1] == ["state"] or "STATE" in exp:
            pass
    if "COLON" in exp and len(exp) <= 4:
        return "expected ':' here (after the name of a state component, action or reward)"
    if "QUOTE" in exp:
        return "updates name the next value with a prime: write x' = ..."
    if tok == "=" and "COMPARE" in exp:
        return "use '==' to compare; '=' only appears in declarations and updates"
    if tok in ("&&", "&"):
        return "write 'and'"
    if tok in ("||",):
        return "write 'or'"
    if token is not None and token.type == "$END":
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
    try:
        tree = _parser().parse(text)
    except lark.exceptions.UnexpectedToken as exc:
        raise _token_error(exc, text, path) from None
    except lark.exceptions.UnexpectedCharacters as exc:
        raise _char_error(exc, text, path) from None
    except lark.exceptions.UnexpectedEOF as exc:  # pragma: no cover - LALR reports UnexpectedToken($END)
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


def _token_error(exc: lark.exceptions.UnexpectedToken, text: str, path: str) -> MdpdslError:
    token = exc.token
    expected = set(exc.expected or ())
    if token.type == "$END":
        span = _end_span(text)
        msg = "unexpected end of file"
        code = "E101"
    else:
        span = _tok_span(token)
        msg = f"unexpected {_describe_token(token)}"
        code = "E100"
    names = _describe_expected(expected)
    if names and len(names) <= 8:
        msg += "; expected " + (", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else names[0])
    elif names:
        if any(e.lower() in _DECL_STARTS for e in expected):
            msg += "; expected a declaration (param, set, const, formula, state, action, reward, terminal, ...)"
    hint = _hint_for(token, expected, text[: token.start_pos] if token.start_pos is not None else "")
    return MdpdslError(Diagnostic(code, msg, span, path, hint=hint), {path: text})


def _describe_token(token: Token) -> str:
    value = str(token)
    if token.type == "NAME":
        return f"name '{value}'"
    if token.type in ("INT", "FLOAT"):
        return f"number {value}"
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
    allowed = set(getattr(exc, "allowed", None) or ())
    if ch == '"':
        msg = "unterminated string"
    elif ch == "'" or (allowed and ch not in "&|!;"):
        msg = f"unexpected character {ch!r}"
        names = _describe_expected(allowed)
        if names and len(names) <= 8:
            msg += "; expected " + (", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else names[0])
    else:
        msg = f"invalid character {ch!r}"
    return MdpdslError(Diagnostic("E102", msg, span, path, hint=hint), {path: text})
