"""The Pygments lexer: registered for *.mdp and consistent with the grammar's keywords."""

from __future__ import annotations

import pytest
from support.paths import EXAMPLES

pytest.importorskip("pygments", reason="pygments is not installed (pip install 'mdpdsl[docs]')")

from pygments.lexers import get_lexer_by_name, get_lexer_for_filename  # noqa: E402
from pygments.token import Comment, Error, Keyword, Name, Number, Operator  # noqa: E402

from mdpdsl.parse import KEYWORDS  # noqa: E402
from mdpdsl.pygments_lexer import MdpLexer  # noqa: E402


def test_registered_through_the_entry_point():
    # Needs the package installed (pip install -e .), which is how tests run.
    assert isinstance(get_lexer_for_filename("rover.mdp"), MdpLexer)
    assert isinstance(get_lexer_by_name("mdp"), MdpLexer)


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.mdp")), ids=lambda p: p.name)
def test_examples_lex_without_errors_and_round_trip(path):
    text = path.read_text()
    toks = list(MdpLexer().get_tokens(text))
    assert not [v for t, v in toks if t is Error]
    expected = text if text.endswith("\n") else text + "\n"  # pygments ends the stream with a newline
    assert "".join(v for _, v in toks) == expected


def test_token_classes():
    text = "state x : 1..N telemetry init 1 // c\naction up when x < 3 : x' = min(x + 1, N)\nreward tgts r : 2.5 when not b\n"
    toks = [(t, v) for t, v in MdpLexer().get_tokens(text) if v.strip()]
    kinds = dict((v, t) for t, v in toks)
    assert kinds["state"] in Keyword and kinds["action"] in Keyword and kinds["reward"] in Keyword
    assert kinds["telemetry"] in Keyword and kinds["tgts"] in Keyword
    assert kinds["// c"] in Comment
    assert kinds["min"] in Name.Builtin
    assert kinds["2.5"] in Number.Float and kinds["1"] in Number.Integer
    assert kinds["'"] in Operator and kinds[".."] in Operator and kinds["not"] in Operator.Word
    assert kinds["x"] in Name


def test_every_grammar_keyword_is_highlighted_as_a_keyword():
    for kw in sorted(KEYWORDS):
        tok = [t for t, v in MdpLexer().get_tokens(kw) if v == kw]
        assert tok and (tok[0] in Keyword or tok[0] in Name.Builtin or tok[0] in Operator.Word), kw


def test_primed_family_members_are_highlighted_like_primed_components():
    text = "action up : y' = 1, visited[k]' = visited[k] or at(k), m[a, b + 1]' = 2\n"
    toks = [(t, v) for t, v in MdpLexer().get_tokens(text) if v.strip()]
    primed = [toks[i - 1] for i, (t, v) in enumerate(toks) if v == "'"]
    assert [t for t, v in toks if v == "'"] == [Operator] * 3
    # The primed name is a Name.Variable whether a ']' or the name itself is right before the prime.
    names = [v for t, v in toks if t is Name.Variable]
    assert names == ["y", "visited", "m"]
    assert primed[0] == (Name.Variable, "y") and primed[1][1] == "]"
    assert ("visited" in [v for t, v in toks if t is Name]), "the unprimed read stays a plain name"


def test_words_the_language_is_gaining_are_known():
    toks = dict((v, t) for t, v in MdpLexer().get_tokens("label ok = exp(x) > log(2) and poisson_pmf(1, 2) > 0\n"))
    assert toks["label"] in Keyword and toks["exp"] in Name.Builtin and toks["poisson_pmf"] in Name.Builtin


def test_vocabulary_covers_every_grammar_keyword():
    from mdpdsl.interop.vocabulary import ALL_WORDS

    assert set(KEYWORDS) <= ALL_WORDS, sorted(set(KEYWORDS) - ALL_WORDS)


def test_new_constructs_are_highlighted():
    text = ('label done = x == 3\nparam CASE = "a"\n'
            "action a : for r in 0..3: poisson_pmf(r, 2) + binomial_sf(r, 3, 0.5) : x' = r\n"
            "reward w : exp(1) + log(2) + pow(x', 2) + poisson_sf(1, 2) + binomial_pmf(1, 2, 0.5)\n")
    toks = [(t, v) for t, v in MdpLexer().get_tokens(text) if v.strip()]
    kinds = dict((v, t) for t, v in toks)
    assert kinds["label"] in Keyword and kinds["for"] in Keyword
    for fn in ("poisson_pmf", "poisson_sf", "binomial_pmf", "binomial_sf", "exp", "log", "pow"):
        assert kinds[fn] in Name.Builtin, fn
    assert not [v for t, v in toks if t is Error]
