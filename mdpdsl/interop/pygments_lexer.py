"""A Pygments lexer for the ``.mdp`` language.

Registered under the ``pygments.lexers`` entry point as ``mdp`` (file pattern
``*.mdp``), so ``pygmentize -l mdp``, Sphinx, and MkDocs' ``` ```mdp ```
fences highlight models once mdpdsl is installed.  The keyword list is
:data:`mdpdsl.parse.KEYWORDS` (the grammar's own), so the two cannot drift.
"""

from __future__ import annotations

from pygments.lexer import RegexLexer, bygroups, words
from pygments.token import (
    Comment,
    Keyword,
    Name,
    Number,
    Operator,
    Punctuation,
    String,
    Text,
    Whitespace,
)

__all__ = ["MdpLexer"]

_DECLARATIONS = ("mdp", "discount", "param", "set", "const", "formula", "state", "init", "action", "terminal",
                 "reward", "goal", "heuristic", "label")
_CONSTANTS = ("true", "false")
_WORD_OPERATORS = ("and", "or", "not", "in")
_TAGS = ("telemetry", "tracking", "tgts", "obst", "clock")
_BUILTINS = ("min", "max", "abs", "sqrt", "floor", "ceil", "round", "real", "exp", "log", "pow", "poisson_pmf",
             "poisson_sf", "binomial_pmf", "binomial_sf", "sum", "exists", "forall", "count", "load")


def _other_keywords() -> tuple[str, ...]:
    from ..parse import KEYWORDS

    taken = set(_DECLARATIONS) | set(_CONSTANTS) | set(_WORD_OPERATORS) | set(_TAGS) | set(_BUILTINS)
    return tuple(sorted(k for k in KEYWORDS if k not in taken))


class MdpLexer(RegexLexer):
    """Lexer for mdpdsl's ``.mdp`` model files."""

    name = "mdpdsl"
    aliases = ["mdp", "mdpdsl"]
    filenames = ["*.mdp"]
    mimetypes = ["text/x-mdpdsl"]

    tokens = {
        "root": [
            (r"\s+", Whitespace),
            (r"(//|#).*?$", Comment.Single),
            (r'"[^"\n]*"', String),
            (words(_DECLARATIONS, suffix=r"\b"), Keyword.Declaration),
            (words(_CONSTANTS, suffix=r"\b"), Keyword.Constant),
            (words(_WORD_OPERATORS, suffix=r"\b"), Operator.Word),
            (words(_TAGS, suffix=r"\b"), Keyword.Type),
            (words(("bool",), suffix=r"\b"), Keyword.Type),
            (words(_BUILTINS, suffix=r"\b"), Name.Builtin),
            (words(_other_keywords(), suffix=r"\b"), Keyword),
            (r"([A-Za-z_][A-Za-z0-9_]*)(')", bygroups(Name.Variable, Operator)),
            (r"[A-Za-z_][A-Za-z0-9_]*", Name),
            (r"[0-9]+\.[0-9]+([eE][-+]?[0-9]+)?|[0-9]+[eE][-+]?[0-9]+", Number.Float),
            (r"[0-9]+", Number.Integer),
            (r"\.\.|==|!=|<=|>=|[<>=+\-*/%^|]", Operator),
            (r"[()\[\]{},:]", Punctuation),
            (r".", Text),
        ]
    }
