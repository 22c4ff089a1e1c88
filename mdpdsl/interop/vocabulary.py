"""The words of the ``.mdp`` language, grouped the way editors colour them.

The Pygments lexer, the language server's completion and semantic tokens, and
(through a test) the TextMate grammar in ``editors/`` all take their words from
here, so the highlighters agree.  Every grammar keyword
(:data:`mdpdsl.parse.KEYWORDS`) is in one of the groups (tested); the groups
also hold words the language is gaining (``label``, ``else:`` defaults, the
probability functions: see the language reference), so the editors know them
before and after the grammar does.
"""

from __future__ import annotations

__all__ = ["DECLARATIONS", "CONSTANTS", "WORD_OPERATORS", "TAGS", "TYPES", "BUILTINS", "CONTROL", "ALL_WORDS"]

#: Words that start a declaration (or a part of one).
DECLARATIONS = ("mdp", "discount", "param", "set", "const", "formula", "state", "init", "action", "terminal",
                "reward", "goal", "heuristic", "label")

#: Literal constants.
CONSTANTS = ("true", "false")

#: Operators spelled as words.
WORD_OPERATORS = ("and", "or", "not", "in", "div")

#: Component and reward tags, and the clock modifier.
TAGS = ("telemetry", "tracking", "tgts", "obst", "clock")

#: Domain types.
TYPES = ("bool",)

#: Functions and aggregates.
BUILTINS = ("min", "max", "abs", "sqrt", "floor", "ceil", "round", "real", "exp", "log", "pow", "poisson_pmf",
            "binomial_pmf", "poisson_sf", "binomial_sf", "sum", "exists", "forall", "count")

#: The other keywords: control words inside declarations.
CONTROL = ("when", "on", "if", "then", "else", "for", "skip", "load", "column", "rows", "leg", "finish", "arrive")

#: Every word above.
ALL_WORDS = frozenset(DECLARATIONS + CONSTANTS + WORD_OPERATORS + TAGS + TYPES + BUILTINS + CONTROL)
