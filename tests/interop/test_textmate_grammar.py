"""The TextMate grammar (editors/textmate) and the VS Code extension (editors/vscode).

The grammar is tokenised with VS Code's own engine, ``vscode-textmate`` and
``vscode-oniguruma`` from npm (``make setup`` installs them into
editors/textmate/test/node_modules when npm is there); those tests skip only
when Node or the two packages are missing.  The checks that need no engine
always run: the grammar's words are :mod:`mdpdsl.interop.vocabulary`'s, and the
extension's files agree with the grammar.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from support.paths import ROOT

from mdpdsl.interop import vocabulary

GRAMMAR = ROOT / "editors" / "textmate" / "mdp.tmLanguage.json"
RUNNER = ROOT / "editors" / "textmate" / "test" / "tokenize.js"
MODULES = ROOT / "editors" / "textmate" / "test" / "node_modules"
VSCODE = ROOT / "editors" / "vscode"
EXAMPLES = sorted((ROOT / "examples").glob("*.mdp"))
# Models that parse (the golden syntax_* cases are syntax errors on purpose).
MODELS = EXAMPLES + sorted((ROOT / "tests" / "fixtures").glob("*.mdp")) + [
    p for p in sorted((ROOT / "tests" / "golden").glob("*.mdp")) if not p.name.startswith("syntax_")]

NODE = shutil.which("node")


def grammar() -> dict:
    return json.loads(GRAMMAR.read_text())


def test_grammar_is_source_mdp():
    g = grammar()
    assert g["scopeName"] == "source.mdp" and g["fileTypes"] == ["mdp"]
    for ref in re.findall(r'"include": "#([^"]+)"', GRAMMAR.read_text()):
        assert ref in g["repository"], ref


def keyword_words(scope: str) -> set[str]:
    (pattern,) = [p["match"] for p in grammar()["repository"]["keywords"]["patterns"] if p["name"] == scope]
    m = re.fullmatch(r"\\b\(\?:(.*)\)\\b", pattern)
    return set(m.group(1).split("|"))


@pytest.mark.parametrize("scope, words", [
    ("keyword.other.declaration.mdp", vocabulary.DECLARATIONS),
    ("keyword.control.mdp", vocabulary.CONTROL),
    ("keyword.operator.word.mdp", vocabulary.WORD_OPERATORS),
    ("constant.language.boolean.mdp", vocabulary.CONSTANTS),
    ("storage.modifier.tag.mdp", vocabulary.TAGS),
    ("support.type.mdp", vocabulary.TYPES),
    ("support.function.builtin.mdp", vocabulary.BUILTINS),
])
def test_grammar_words_are_the_vocabulary(scope, words):
    assert keyword_words(scope) == set(words)


def test_vscode_extension_files():
    pkg = json.loads((VSCODE / "package.json").read_text())
    (lang,) = pkg["contributes"]["languages"]
    (gram,) = pkg["contributes"]["grammars"]
    assert lang["id"] == gram["language"] == "mdp" and lang["extensions"] == [".mdp"]
    assert gram["scopeName"] == "source.mdp"
    assert (VSCODE / gram["path"]).read_text() == GRAMMAR.read_text(), "copy editors/textmate/mdp.tmLanguage.json"
    conf = json.loads((VSCODE / lang["configuration"]).read_text())
    assert conf["comments"]["lineComment"] == "//"
    assert "vscode-languageclient" in pkg["dependencies"] and pkg["main"] == "./extension.js"
    js = (VSCODE / "extension.js").read_text()
    assert 'require("vscode-languageclient/node")' in js and '"lsp"' in js
    if NODE:
        r = subprocess.run([NODE, "--check", str(VSCODE / "extension.js")], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr


needs_engine = pytest.mark.skipif(
    NODE is None or not (MODULES / "vscode-textmate").is_dir() or not (MODULES / "vscode-oniguruma").is_dir(),
    reason="vscode-textmate is not installed (npm ci --prefix editors/textmate/test, run by make setup)")


def tokenize(paths: list[Path]) -> dict[str, list[tuple[str, list[str]]]]:
    """``{path: [(token text, scopes), ...]}`` from vscode-textmate."""
    r = subprocess.run([NODE, str(RUNNER), str(GRAMMAR), *map(str, paths)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = {}
    for path, toks in json.loads(r.stdout).items():
        lines = Path(path).read_text().split("\n")
        out[path] = [(lines[no][a:b], scopes[1:]) for no, a, b, scopes in toks]
    return out


def tokenize_text(tmp_path: Path, text: str) -> list[tuple[str, list[str]]]:
    p = tmp_path / "t.mdp"
    p.write_text(text)
    return [t for t in tokenize([p])[str(p)] if t[0].strip()]


@needs_engine
def test_every_model_tokenises_without_an_invalid_token():
    for path, toks in tokenize(MODELS).items():
        bad = [(text, scopes) for text, scopes in toks if any(s.startswith("invalid") for s in scopes)]
        assert not bad, f"{path}: {bad[:5]}"
        assert any(s for _t, s in toks), path  # something was classified at all


@needs_engine
def test_invalid_characters_are_invalid(tmp_path):
    toks = tokenize_text(tmp_path, "action a when x > 1 && x < 3 : x' = 0;\n")
    assert [t for t, s in toks if "invalid.illegal.mdp" in s] == ["&", "&", ";"]


@needs_engine
def test_primed_family_members_like_primed_components(tmp_path):
    toks = tokenize_text(tmp_path, "action up : y' = 1, visited[k]' = visited[k] or at(k), m[f(a), b[1]]' = 2\n")
    primed = [t for t, s in toks if "variable.other.primed.mdp" in s]
    assert primed == ["y", "visited", "m"]
    assert [t for t, s in toks if "keyword.operator.prime.mdp" in s] == ["'", "'", "'"]
    reads = [t for t, s in toks if "variable.other.mdp" in s]
    assert "visited" in reads and "k" in reads  # the unprimed read and the index stay plain names


@needs_engine
def test_declarations_and_words(tmp_path):
    text = ("mdp rover\nheuristic reward : 1\nreward tgts drill[k in targets] : value[k] when at(k)\n"
            "reward tgts : 5\nlabel sampled[k in sites] = done[k]\nformula at(k) = x == tx[k]\n"
            'const c = load "data/{CASE}.csv" column v\nstate t : 1..T clock init 1\n')
    toks = tokenize_text(tmp_path, text)
    scope = {}
    for t, s in toks:
        scope.setdefault(t, s[-1] if s else None)
    assert scope["heuristic"] == scope["reward"] == "keyword.other.declaration.mdp"
    assert scope["tgts"] == "storage.modifier.tag.mdp" and scope["drill"] == "entity.name.reward.mdp"
    assert [s[-1] for t, s in toks if t == "tgts"][1] == "entity.name.reward.mdp"  # 'reward tgts : 5' names it tgts
    assert scope["sampled"] == "entity.name.label.mdp" and scope["label"] == "keyword.other.declaration.mdp"
    assert [s[-1] for t, s in toks if t == "at"] == ["entity.name.function.call.mdp", "entity.name.function.mdp"]
    assert scope["clock"] == "storage.modifier.tag.mdp"
    assert scope["{CASE}"] == "constant.other.placeholder.mdp" and scope["column"] == "keyword.control.mdp"
    every = "\n".join(sorted(vocabulary.ALL_WORDS))  # one a line: 'action x' would make x an action's name
    words = tokenize_text(tmp_path, f"// words\n{every}\n")[1:]
    assert {t for t, s in words if s[-1].startswith(("keyword", "constant", "storage", "support"))} == vocabulary.ALL_WORDS
