"""The language server, driven over stdio like an editor would (JSON-RPC with Content-Length framing)."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("pygls", reason="pygls is not installed (pip install 'mdpdsl[lsp]')")

from mdpdsl.lsp import analyse  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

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


class Client:
    def __init__(self):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "mdpdsl.cli", "lsp"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        self.messages: queue.Queue = queue.Queue()
        self.next_id = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        out = self.proc.stdout
        while True:
            headers = {}
            while True:
                line = out.readline()
                if not line:
                    return
                line = line.decode().strip()
                if not line:
                    break
                k, v = line.split(":", 1)
                headers[k.lower()] = v.strip()
            body = out.read(int(headers["content-length"]))
            self.messages.put(json.loads(body))

    def send(self, obj):
        data = json.dumps(obj).encode()
        self.proc.stdin.write(f"Content-Length: {len(data)}\r\n\r\n".encode() + data)
        self.proc.stdin.flush()

    def request(self, method, params, timeout=30):
        self.next_id += 1
        rid = self.next_id
        self.send({"jsonrpc": "2.0", "id": rid, "method": method, "params": params})
        return self.wait(lambda m: m.get("id") == rid and "method" not in m, timeout)

    def notify(self, method, params):
        self.send({"jsonrpc": "2.0", "method": method, "params": params})

    def wait(self, pred, timeout=30):
        while True:
            msg = self.messages.get(timeout=timeout)
            if pred(msg):
                return msg

    def diagnostics(self, uri, version=None, timeout=30):
        msg = self.wait(lambda m: m.get("method") == "textDocument/publishDiagnostics" and m["params"]["uri"] == uri
                        and (version is None or m["params"].get("version") == version), timeout)
        return msg["params"]["diagnostics"]

    def close(self):
        try:
            self.request("shutdown", None, timeout=10)
            self.notify("exit", None)
            self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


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
