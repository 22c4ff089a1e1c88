"""A Pygments lexer for the ``.mdp`` language.

Registered under the ``pygments.lexers`` entry point as ``mdp`` (file pattern
``*.mdp``), so ``pygmentize -l mdp``, Sphinx, and MkDocs' ``` ```mdp ```
fences highlight models once mdpdsl is installed.  The words are those of
:mod:`mdpdsl.interop.vocabulary` and :data:`mdpdsl.parse.KEYWORDS` (the
grammar's own), so the highlighters and the grammar cannot drift.
"""

from __future__ import annotations

from pygments.lexer import RegexLexer, bygroups, this, using, words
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

from .vocabulary import BUILTINS, CONSTANTS, CONTROL, DECLARATIONS, TAGS, TYPES, WORD_OPERATORS

__all__ = ["MdpLexer"]


def _other_keywords() -> tuple[str, ...]:
    from ..parse import KEYWORDS

    taken = set(DECLARATIONS) | set(CONSTANTS) | set(WORD_OPERATORS) | set(TAGS) | set(TYPES) | set(BUILTINS)
    return tuple(sorted((set(KEYWORDS) | set(CONTROL)) - taken))


class MdpLexer(RegexLexer):
    """Lexer for mdpdsl's ``.mdp`` model files.

    A primed component (``y'``, the next value in an update) is a
    ``Name.Variable`` followed by the prime as an ``Operator``; so is a primed
    family member (``visited[k]'``), whose index is lexed as usual.
    """

    name = "mdpdsl"
    aliases = ["mdp", "mdpdsl"]
    filenames = ["*.mdp"]
    mimetypes = ["text/x-mdpdsl"]

    tokens = {
        "root": [
            (r"\s+", Whitespace),
            (r"(//|#).*?$", Comment.Single),
            (r'"[^"\n]*"', String),
            (words(DECLARATIONS, suffix=r"\b"), Keyword.Declaration),
            (words(CONSTANTS, suffix=r"\b"), Keyword.Constant),
            (words(WORD_OPERATORS, suffix=r"\b"), Operator.Word),
            (words(TAGS, suffix=r"\b"), Keyword.Type),
            (words(TYPES, suffix=r"\b"), Keyword.Type),
            (words(BUILTINS, suffix=r"\b"), Name.Builtin),
            (words(_other_keywords(), suffix=r"\b"), Keyword),
            (r"([A-Za-z_][A-Za-z0-9_]*)(')", bygroups(Name.Variable, Operator)),
            (r"([A-Za-z_][A-Za-z0-9_]*)(\[)([^\[\]\n]*)(\])(')",
             bygroups(Name.Variable, Punctuation, using(this), Punctuation, Operator)),
            (r"[A-Za-z_][A-Za-z0-9_]*", Name),
            (r"[0-9]+\.[0-9]+([eE][-+]?[0-9]+)?|[0-9]+[eE][-+]?[0-9]+", Number.Float),
            (r"[0-9]+", Number.Integer),
            (r"\.\.|==|!=|<=|>=|[<>=+\-*/%^|]", Operator),
            (r"[()\[\]{},:]", Punctuation),
            (r".", Text),
        ]
    }
