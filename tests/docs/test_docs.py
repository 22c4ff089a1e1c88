"""The documentation site: it builds with ``mkdocs build --strict`` and every code block in docs/ runs.

Block rules (also stated in docs/index.md):

- ```` ```mdp ```` blocks compile as models (data files resolve against examples/);
- ```` ```python ```` blocks run, in order, one namespace per page;
- ```` ```console ````/```` ```sh ```` blocks: every ``$ command`` line runs and must exit 0
  (``mdpdsl`` in-process, anything else as a subprocess); the lines after a command that are
  not commands are expected output, each of which must appear in what the command printed;
- other languages are not run; ``<!-- docs-test: skip -->`` right before a block skips it, and
  ``<!-- docs-test: expect-error CODE -->`` before an ``mdp`` block requires that error.

Everything runs in a scratch directory that holds a link to the repository's examples/.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.cli import main as cli_main

DOCS = ROOT / "docs"
EXAMPLES = ROOT / "examples"

FENCE = re.compile(r"^(?P<indent>[ ]*)```(?P<info>[^\n`]*)\n(?P<body>.*?)^(?P=indent)```[ ]*$", re.M | re.S)
MARKER = re.compile(r"<!--\s*docs-test:\s*(?P<what>[^>]*?)\s*-->\s*$")
OPTIONAL = {"stormpy": "storm", "gymnasium": "gym", "pygls": "lsp", "pygments": "docs"}
RUN_LANGS = {"mdp", "python", "console", "sh", "shell", "bash"}


def code_blocks(path: Path):
    """``(line, lang, body, marker)`` for every fenced block of a Markdown file."""
    text = path.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        lang = m.group("info").strip().split()[0].lower() if m.group("info").strip() else ""
        before = text[:m.start()].rstrip("\n").splitlines()
        marker = MARKER.search(before[-1]) if before else None
        body = "\n".join(line[len(m.group("indent")):] for line in m.group("body").splitlines())
        out.append((text.count("\n", 0, m.start()) + 1, lang, body, marker.group("what") if marker else None))
    return out


PAGES = sorted(DOCS.glob("*.md"))


def test_block_parser_finds_blocks():
    blocks = code_blocks(DOCS / "getting-started.md")
    langs = [b[1] for b in blocks]
    assert "mdp" in langs and "python" in langs and "console" in langs
    assert any(b[3] == "skip" for b in blocks)


@pytest.fixture()
def scratch(tmp_path, monkeypatch):
    (tmp_path / "examples").symlink_to(EXAMPLES, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run_command(line: str) -> tuple[int, str]:
    argv = shlex.split(line)
    if argv[0] == "mdpdsl":
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli_main(argv[1:])
            except SystemExit as exc:  # --version, --help
                rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        return rc, out.getvalue() + err.getvalue()
    exe = shutil.which(argv[0], path=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    assert exe, f"{argv[0]} is not installed"
    r = subprocess.run([exe] + argv[1:], capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout + r.stderr


def run_console(body: str, where: str) -> int:
    ran = 0
    lines = body.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        i += 1
        if not line.startswith("$ "):
            continue
        rc, output = run_command(line[2:])
        assert rc == 0, f"{where}: `{line[2:]}` exited {rc}:\n{output}"
        ran += 1
        while i < len(lines) and not lines[i].startswith("$ "):
            expected = lines[i].strip()
            if expected:
                assert expected in output, f"{where}: `{line[2:]}` did not print {expected!r}; it printed:\n{output}"
            i += 1
    return ran


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_code_blocks_run(page, scratch):
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for line, lang, body, marker in code_blocks(page):
        where = f"{page.name}:{line}"
        if marker == "skip" or lang not in RUN_LANGS:
            continue
        if lang == "mdp":
            if marker and marker.startswith("expect-error"):
                code = marker.split()[1]
                with pytest.raises(mdpdsl.MdpdslError) as exc:
                    mdpdsl.compile(body, path=where, base_dir=EXAMPLES)
                assert code in [d.code for d in exc.value.diagnostics], f"{where}: expected {code}"
            else:
                try:
                    mdpdsl.compile(body, path=where, base_dir=EXAMPLES)
                except mdpdsl.MdpdslError as exc:
                    pytest.fail(f"{where}: the model does not compile:\n{exc}")
        elif lang == "python":
            try:
                exec(compile(body, where, "exec"), namespace)
            except ModuleNotFoundError as exc:
                if exc.name in OPTIONAL:
                    pytest.skip(f"{where} needs {exc.name}, which is not installed (pip install 'mdpdsl[{OPTIONAL[exc.name]}]')")
                raise
        else:
            run_console(body, where)


def test_cli_reference_covers_the_parser():
    from mdpdsl.cli import build_parser
    from mdpdsl.docgen import cli_markdown, subcommands

    parser = build_parser()
    md = cli_markdown(parser)
    subs = subcommands(parser)
    assert {"check", "compile", "fmt", "export", "lsp"} <= set(subs)
    for name, p in subs.items():
        assert f"## mdpdsl {name}\n" in md
        for action in p._actions:
            for opt in action.option_strings:
                if opt not in ("-h", "--help"):
                    assert f"`{opt}`" in md, (name, opt)
    assert cli_markdown() == md  # deterministic (fixed width, no terminal dependence)


def test_committed_cli_reference_is_current():
    """docs/cli.md is what the CLI generates (README, index and getting-started link to it)."""
    from mdpdsl.cli.docgen import cli_markdown

    assert (DOCS / "cli.md").read_text(encoding="utf-8") == cli_markdown(), (
        "docs/cli.md is stale: python -m mdpdsl.cli.docgen cli > docs/cli.md")


def test_no_blockquote_inside_a_list_item():
    """An indented '> ...' in a list item swallows the items after it into one blockquote (Python-Markdown)."""
    for page in PAGES:
        in_list = False
        for no, line in enumerate(page.read_text(encoding="utf-8").splitlines(), start=1):
            if re.match(r"^\s*([-*]|\d+\.) ", line):
                in_list = True
            elif not line.strip():
                continue
            elif not line.startswith(" "):
                in_list = False
            assert not (in_list and re.match(r"^ +> ", line)), f"{page.name}:{no}: blockquote inside a list item"


def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install 'mdpdsl[docs]')")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (pip install 'mdpdsl[docs]')")
    pytest.importorskip("material", reason="mkdocs-material is not installed (pip install 'mdpdsl[docs]')")
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(site)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300, env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))
    assert r.returncode == 0, r.stdout + r.stderr
    cli = (site / "cli" / "index.html").read_text()
    assert 'id="mdpdsl-export"' in cli and 'id="mdpdsl-lsp"' in cli
    # The lexical-structure bullets are list items, none swallowed by a blockquote.
    lang = (site / "language" / "index.html").read_text()
    lexical = lang.split('id="lexical-structure"')[1].split("<h3")[0]
    assert "<blockquote>" not in lexical and lexical.count("<li>") >= 6
    # ```mdp blocks are highlighted by mdpdsl's Pygments lexer (keywords get the "kd" class).
    assert '<span class="kd">discount</span>' in (site / "getting-started" / "index.html").read_text()
    assert "doc-function" in (site / "api" / "index.html").read_text()
