"""The language server, driven over stdio like an editor would (JSON-RPC with Content-Length framing)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from support.lsp_client import Client
from support.paths import EXAMPLES

pytest.importorskip("pygls", reason="pygls is not installed (pip install 'mdpdsl[lsp]')")

from mdpdsl.lsp import analyse  # noqa: E402

GOOD = """mdp demo
discount 0.9
param N = 4
state x : 1..N init 1
state done : bool init false
action step : x' = min(x + 1, N), done' = x == N
reward r : 1 when done
terminal when done and x == N
"""
# Line 6 (0-based 5), column of 'y': an unknown name.
BAD = GOOD.replace("x' = min(x + 1, N)", "x' = min(y + 1, N)")
# Line 4 (0-based 3): a syntax error at '=' where ':' is expected.
SYNTAX = GOOD.replace("state x : 1..N", "state x = 1..N")
# Valid syntax and names, but an update leaves the domain (found by the per-state checks).
DOMAIN = GOOD.replace("min(x + 1, N)", "x + 1")


@pytest.fixture()
def client(tmp_path):
    c = Client()
    res = c.request("initialize", {"processId": os.getpid(), "rootUri": tmp_path.as_uri(), "capabilities": {}})
    caps = res["result"]["capabilities"]
    assert caps["hoverProvider"] and caps["definitionProvider"]
    c.notify("initialized", {})
    yield c
    c.close()


def open_doc(client, path: Path, text: str, version=1):
    path.write_text(text)
    uri = path.as_uri()
    client.notify("textDocument/didOpen", {"textDocument": {"uri": uri, "languageId": "mdp", "version": version, "text": text}})
    return uri


def test_diagnostic_at_the_right_line_and_column(client, tmp_path):
    uri = open_doc(client, tmp_path / "bad.mdp", BAD)
    diags = client.diagnostics(uri)
    assert len(diags) == 1
    d = diags[0]
    col = BAD.splitlines()[5].index("y + 1")
    assert d["range"]["start"] == {"line": 5, "character": col}
    assert d["range"]["end"] == {"line": 5, "character": col + 1}
    assert d["code"] == "E200" and d["source"] == "mdpdsl" and d["severity"] == 1
    assert "'y'" in d["message"]

    # Fix it: the diagnostics clear.
    client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": 2},
                                             "contentChanges": [{"text": GOOD}]})
    assert client.diagnostics(uri, version=2) == []

    # A syntax error, then a model error only the per-state checks find.
    client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": 3},
                                             "contentChanges": [{"text": SYNTAX}]})
    (d,) = client.diagnostics(uri, version=3)
    assert d["code"] == "E100" and d["range"]["start"] == {"line": 3, "character": SYNTAX.splitlines()[3].index("=")}
    client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": 4},
                                             "contentChanges": [{"text": DOMAIN}]})
    (d,) = client.diagnostics(uri, version=4)
    assert d["code"] == "E400" and d["range"]["start"]["line"] == 5 and "example state" in d["message"]


def test_hover_and_definition(client, tmp_path):
    text = (EXAMPLES / "rover_visit.mdp").read_text()
    uri = open_doc(client, tmp_path / "rover_visit.mdp", text)
    (tmp_path / "data").mkdir()
    for f in (EXAMPLES / "data").iterdir():
        (tmp_path / "data" / f.name).write_bytes(f.read_bytes())
    # The data files were copied after didOpen: re-send so the analysis sees them.
    client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": 2}, "contentChanges": [{"text": text}]})
    assert client.diagnostics(uri, version=2) == []
    lines = text.splitlines()
    # Hover on 'visited' where it is used in an update.
    use = next(i for i, l in enumerate(lines) if l.startswith("action up"))
    col = lines[use].index("visited[k]'")
    res = client.request("textDocument/hover", {"textDocument": {"uri": uri}, "position": {"line": use, "character": col + 2}})
    value = res["result"]["contents"]["value"]
    assert "state visited[targets] : bool" in value
    assert "16,800 states" in value and "3 components" in value and "tag `tracking`" in value
    # Hover on the clock component's declaration shows its range.
    decl = next(i for i, l in enumerate(lines) if l.startswith("state t "))
    res = client.request("textDocument/hover", {"textDocument": {"uri": uri}, "position": {"line": decl, "character": 6}})
    assert "domain `1..21`" in res["result"]["contents"]["value"] and "clock" in res["result"]["contents"]["value"]
    # Go to the definition of the formula 'collect'.
    col = lines[use].index("collect(k)")
    res = client.request("textDocument/definition", {"textDocument": {"uri": uri}, "position": {"line": use, "character": col + 1}})
    target = next(i for i, l in enumerate(lines) if l.startswith("formula collect"))
    assert res["result"]["uri"] == uri
    assert res["result"]["range"]["start"] == {"line": target, "character": lines[target].index("collect")}
    # Nothing under the cursor: null.
    res = client.request("textDocument/definition", {"textDocument": {"uri": uri}, "position": {"line": use, "character": 0}})
    assert res["result"] is None or res["result"]["range"]["start"]["line"] != use


def test_analysis_keeps_definitions_while_the_text_is_broken():
    good = analyse(GOOD)
    assert good.diagnostics == [] and good.validated and good.n_states == 8
    broken = analyse(GOOD + "\naction oops : x' = \n", previous=good)
    assert broken.diagnostics and broken.diagnostics[0].code in ("E100", "E101")
    assert broken.definition("done").kind == "state"
    assert "domain `bool`" in broken.hover("done")
    assert "value `4`" in good.hover("N")
    assert good.hover("nothing") is None
    assert good.word_at(5, 7) == ("step", 7, 11)


# ---------------------------------------------------------------- editing features (one request each)

FAMILY = """mdp fam
discount 0.9
param N = 3
set sites = {a, b}
const cost[sites] = {a: 1, b: 2}
state x : 1..N init 1
state seen[k in sites] : bool init false
formula here(k) = x == cost[k]
action step : x' = min(x + 1, N), (for k in sites: seen[k]' = seen[k] or here(k))
reward r[k in sites] : cost[k] when here(k) and not seen[k]
terminal when x == N
"""


@pytest.fixture()
def caps(tmp_path):
    c = Client()
    client_caps = {"textDocument": {"rename": {"prepareSupport": True}}}  # RenameOptions need it (LSP spec)
    res = c.request("initialize", {"processId": os.getpid(), "rootUri": tmp_path.as_uri(), "capabilities": client_caps})
    c.notify("initialized", {})
    yield res["result"]["capabilities"]
    c.close()


def test_capabilities(caps):
    assert caps["completionProvider"]["triggerCharacters"] == ["[", "("]
    assert caps["documentFormattingProvider"] and caps["documentSymbolProvider"] and caps["referencesProvider"]
    assert caps["renameProvider"] == {"prepareProvider": True}
    from mdpdsl.interop.lsp_features import TOKEN_MODIFIERS, TOKEN_TYPES

    legend = caps["semanticTokensProvider"]["legend"]
    assert legend == {"tokenTypes": list(TOKEN_TYPES), "tokenModifiers": list(TOKEN_MODIFIERS)}
    assert caps["semanticTokensProvider"]["full"]


def pos(text: str, needle: str, nth: int = 0, offset: int = 0) -> dict:
    lines = text.splitlines()
    found = [(i, line.index(needle)) for i, line in enumerate(lines) if needle in line]
    line, col = found[nth]
    return {"line": line, "character": col + offset}


def test_completion(client, tmp_path):
    text = FAMILY + "reward extra : co"
    uri = open_doc(client, tmp_path / "c.mdp", text)
    client.diagnostics(uri)
    res = client.request("textDocument/completion", {"textDocument": {"uri": uri},
                                                     "position": {"line": text.count("\n"), "character": 17}})
    items = {i["label"]: i for i in res["result"]["items"]}
    assert {"cost", "const", "count", "column"} <= set(items) and "x" not in items  # filtered by the prefix 'co'
    assert items["cost"]["kind"] == 21 and "const cost[sites]" in items["cost"]["detail"]
    # At an empty prefix inside the reward family: names in scope, components, tables, -p-able parameters, locals.
    line = text.splitlines().index("reward r[k in sites] : cost[k] when here(k) and not seen[k]")
    res = client.request("textDocument/completion", {"textDocument": {"uri": uri}, "position": {"line": line, "character": 23}})
    items = {i["label"]: i for i in res["result"]["items"]}
    assert {"x", "seen", "cost", "here", "sites", "k", "a", "b", "min", "action", "label"} <= set(items)
    assert "-p N=VALUE" in items["N"]["detail"] and items["seen"]["kind"] == 6 and items["a"]["kind"] == 20


def test_formatting(client, tmp_path):
    messy = "mdp m\ndiscount   0.9\nstate x : 0..2   init 0\naction go : x' = min(x+1,2)\nreward r : 1\n"
    uri = open_doc(client, tmp_path / "f.mdp", messy)
    res = client.request("textDocument/formatting", {"textDocument": {"uri": uri},
                                                     "options": {"tabSize": 4, "insertSpaces": True}})
    (edit,) = res["result"]
    assert edit["range"]["start"] == {"line": 0, "character": 0}
    from mdpdsl.fmt import format_model
    from mdpdsl.parse import parse

    assert edit["newText"] == format_model(parse(messy))
    # A formatted document, or one that does not parse, gets no edits.
    client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": 2},
                                             "contentChanges": [{"text": SYNTAX}]})
    client.diagnostics(uri, version=2)
    res = client.request("textDocument/formatting", {"textDocument": {"uri": uri}, "options": {"tabSize": 4, "insertSpaces": True}})
    assert res["result"] == []


def test_document_symbols(client, tmp_path):
    uri = open_doc(client, tmp_path / "s.mdp", FAMILY)
    client.diagnostics(uri)
    res = client.request("textDocument/documentSymbol", {"textDocument": {"uri": uri}})
    syms = {s["name"]: s for s in res["result"]}
    assert list(syms) == ["N", "sites", "cost", "x", "seen", "here", "step", "r", "terminal"]
    assert syms["sites"]["kind"] == 10 and [c["name"] for c in syms["sites"]["children"]] == ["a", "b"]
    assert syms["seen"]["kind"] == 18 and syms["x"]["kind"] == 13 and syms["here"]["kind"] == 12
    assert syms["cost"]["selectionRange"]["start"] == pos(FAMILY, "cost[sites]")


def test_references(client, tmp_path):
    uri = open_doc(client, tmp_path / "r.mdp", FAMILY)
    client.diagnostics(uri)
    res = client.request("textDocument/references", {"textDocument": {"uri": uri}, "position": pos(FAMILY, "seen", 1, 1),
                                                     "context": {"includeDeclaration": True}})
    starts = [(r["range"]["start"]["line"], r["range"]["start"]["character"]) for r in res["result"]]
    lines = FAMILY.splitlines()
    expect = [(i, m.start()) for i, line in enumerate(lines) for m in __import__("re").finditer(r"\bseen\b", line)]
    assert starts == expect and len(starts) == 4  # declaration, update, read, reward guard
    res = client.request("textDocument/references", {"textDocument": {"uri": uri}, "position": pos(FAMILY, "seen", 1, 1),
                                                     "context": {"includeDeclaration": False}})
    assert len(res["result"]) == 3
    # 'k' is bound locally in several declarations: not a declared name, no references.
    res = client.request("textDocument/references", {"textDocument": {"uri": uri}, "position": pos(FAMILY, "[k in sites]", 0, 1),
                                                     "context": {"includeDeclaration": True}})
    assert res["result"] is None


def test_rename(client, tmp_path):
    uri = open_doc(client, tmp_path / "n.mdp", FAMILY)
    client.diagnostics(uri)
    at = pos(FAMILY, "cost[k]", 0, 2)
    res = client.request("textDocument/prepareRename", {"textDocument": {"uri": uri}, "position": at})
    assert res["result"]["start"] == {"line": at["line"], "character": at["character"] - 2}
    res = client.request("textDocument/rename", {"textDocument": {"uri": uri}, "position": at, "newName": "price"})
    edits = res["result"]["changes"][uri]
    assert len(edits) == FAMILY.count("cost") == 3 and {e["newText"] for e in edits} == {"price"}
    # Apply the edits: the renamed model still compiles, to the same model.
    lines = FAMILY.splitlines()
    for e in sorted(edits, key=lambda e: (e["range"]["start"]["line"], -e["range"]["start"]["character"])):
        s, t = e["range"]["start"], e["range"]["end"]
        assert s["line"] == t["line"]
        line = lines[s["line"]]
        lines[s["line"]] = line[:s["character"]] + "price" + line[t["character"]:]
    import mdpdsl

    renamed = "\n".join(lines) + "\n"
    assert "cost" not in renamed and mdpdsl.compile(renamed).n_states == mdpdsl.compile(FAMILY).n_states
    # Refusals: a keyword, a name already declared.
    for new, why in [("state", "is a keyword"), ("here", "already declared"), ("2x", "is not a name")]:
        res = client.request("textDocument/rename", {"textDocument": {"uri": uri}, "position": at, "newName": new})
        assert "error" in res and why in res["error"]["message"], (new, res)


def decode_tokens(data: list[int], legend: dict) -> list[tuple]:
    out, line, col = [], 0, 0
    for i in range(0, len(data), 5):
        dl, dc, length, ty, mods = data[i:i + 5]
        line += dl
        col = dc if dl else col + dc
        names = {m for b, m in enumerate(legend["tokenModifiers"]) if mods >> b & 1}
        out.append((line, col, length, legend["tokenTypes"][ty], names))
    return out


def test_semantic_tokens(client, tmp_path):
    from mdpdsl.interop.lsp_features import TOKEN_MODIFIERS, TOKEN_TYPES

    legend = {"tokenTypes": list(TOKEN_TYPES), "tokenModifiers": list(TOKEN_MODIFIERS)}  # advertised: test_capabilities
    uri = open_doc(client, tmp_path / "t.mdp", FAMILY)
    client.diagnostics(uri)
    res = client.request("textDocument/semanticTokens/full", {"textDocument": {"uri": uri}})
    toks = {(line, col): (ty, mods) for line, col, _n, ty, mods in decode_tokens(res["result"]["data"], legend)}
    step = pos(FAMILY, "action step")["line"]
    line = FAMILY.splitlines()[step]
    assert toks[(step, 0)] == ("keyword", set())
    assert toks[(step, line.index("step"))] == ("method", {"declaration"})
    assert toks[(step, line.index("x'"))] == ("variable", {"modification"})  # y' style
    assert toks[(step, line.index("seen[k]'"))] == ("variable", {"modification"})  # and visited[k]' the same way
    assert toks[(step, line.index("seen[k] or"))] == ("variable", set())  # an unprimed read
    assert toks[(step, line.index("min"))] == ("function", {"defaultLibrary"})
    assert toks[(step, line.index("here"))] == ("function", set())
    assert toks[(step, line.index("k in"))] == ("typeParameter", set())
    n = pos(FAMILY, "param N")["line"]
    assert toks[(n, 6)] == ("parameter", {"readonly", "declaration"})
    sites = pos(FAMILY, "set sites")["line"]
    assert toks[(sites, FAMILY.splitlines()[sites].index("a,"))] == ("enumMember", set())


def test_hover_on_a_document_that_never_parsed(client, tmp_path):
    broken = FAMILY.replace("state x : 1..N init 1", "state x : 1..N init")  # E103
    uri = open_doc(client, tmp_path / "h.mdp", broken)
    (d,) = client.diagnostics(uri)
    assert d["code"] == "E103"
    res = client.request("textDocument/hover", {"textDocument": {"uri": uri}, "position": pos(broken, "cost[k]", 0, 1)})
    assert "const cost[sites] = {a: 1, b: 2}" in res["result"]["contents"]["value"]
    res = client.request("textDocument/definition", {"textDocument": {"uri": uri}, "position": pos(broken, "here(k) and", 0, 1)})
    assert res["result"]["range"]["start"] == pos(broken, "here(k) =")


def test_lsp_without_the_extra_prints_the_install_hint():
    code = ("import sys, importlib.abc\n"
            "class Hide(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('pygls', 'lsprotocol'):\n"
            "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
            "sys.meta_path.insert(0, Hide())\n"
            "from mdpdsl.cli import main\n"
            "sys.exit(main(['lsp']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "pip install 'mdpdsl[lsp]'" in r.stderr and "internal error" not in r.stderr


def test_references_leave_out_names_bound_locally():
    from mdpdsl.interop.lsp_features import references

    text = ("mdp m\ndiscount 0.9\nparam k = 1\nset S = 0..2\nstate x : 0..3 init 0\n"
            "formula f(k) = k + 1\n"
            "action a[k in S] : x' = min(x + k, 3)\n"
            "reward r : sum k in S: k when x == k\n")
    an = analyse(text)
    assert an.diagnostics == []
    spans = references(an, "k")
    # The declaration and the one read outside every binder ('when x == k' is outside the aggregate).
    assert [(s.line, s.column) for s in spans] == [(3, 7), (8, 36)]


def test_long_deep_and_overflowing_documents_get_their_diagnostics_published(client, tmp_path):
    head = "mdp m\ndiscount 0.9\nstate x : 0..3\naction a : x' = min(x + 1, 3)\n"
    cases = {
        "long.mdp": (head + "reward r : " + " + ".join(["x"] * 5000) + "\n"
                     + "reward q : " + "".join(f"if x == {i % 4} then {i} else " for i in range(1000)) + "0\n", []),
        "deep.mdp": (head + "reward r : " + "x * (" * 3000 + "x" + ")" * 3000 + "\n", ["E602"]),
        "chain.mdp": (head + "formula f0 = x\n" + "".join(f"formula f{i} = f{i - 1} + 1\n" for i in range(1, 330))
                      + "reward r : f329\n", ["E602"]),
        "power.mdp": (head + "reward r : (x + 10) ^ 40\n", ["E407"]),
        "huge.mdp": ("mdp m\ndiscount 0.9\nstate s[k in 1..64] : bool\naction a : skip\n", []),
    }
    for name, (text, codes) in cases.items():
        uri = open_doc(client, tmp_path / name, text)
        assert [d["code"] for d in client.diagnostics(uri, timeout=120)] == codes, name


def test_hover_on_labels_and_builtins():
    from mdpdsl.interop.lsp import WORD_DOCS
    from mdpdsl.resolve.names import BUILTINS

    text = (GOOD + "label high = x >= 3\nlabel at[k in 1..N] = x == k\n"
            "reward tail : poisson_sf(x, 2)\n")
    an = analyse(text)
    assert an.diagnostics == [] and an.definitions["at"].kind == "label"
    assert "4 labels: `at[1]`, `at[2]`, `at[3]`, `at[4]`" in an.hover("at")
    assert "label `high`" in an.hover("high") and "label high = x >= 3" in an.hover("high")
    line = text.splitlines().index("reward tail : poisson_sf(x, 2)")
    word = an.word_at(line, len("reward tail : pois"))
    assert word[0] == "poisson_sf" and "P(X >= k)" in an.hover(word[0])
    assert "label NAME = CONDITION" in an.hover("label")
    assert set(BUILTINS) <= set(WORD_DOCS)  # every builtin has a hover
