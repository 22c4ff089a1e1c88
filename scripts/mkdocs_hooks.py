"""MkDocs hooks: pages generated from the code when the site is built, if they are not in ``docs/``.

- ``cli.md`` is committed (``python -m mdpdsl.cli.docgen cli > docs/cli.md``;
  ``tests/docs/test_docs.py`` fails when it is not what the CLI generates), so the
  site uses that file; only a checkout without it gets it rendered here from
  :func:`mdpdsl.cli.docgen.cli_markdown` -- the same text.
- ``language.md`` is written by the language's authors; until it exists in
  ``docs/``, a short generated page says so, so the navigation stays valid.
"""

from __future__ import annotations

from mkdocs.structure.files import File

PLACEHOLDERS = {
    "language.md": (
        "# Language reference\n\n"
        "!!! note \"Not written yet\"\n"
        "    The language reference (`docs/language.md`) is being written. Until it lands, the grammar\n"
        "    `grammars/mdp.lark` is the single source of truth for the syntax, and `examples/` shows\n"
        "    every construct in use.\n"
    ),
}


def on_files(files, config):
    from mdpdsl.cli.docgen import cli_markdown

    pages = dict(PLACEHOLDERS, **{"cli.md": None})
    for name, text in pages.items():
        if files.get_file_from_path(name) is None:
            files.append(File.generated(config, name, content=text if text is not None else cli_markdown()))
    return files
