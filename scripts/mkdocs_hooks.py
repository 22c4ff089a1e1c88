"""MkDocs hooks: pages generated from the code when the site is built.

- ``cli.md`` is rendered from ``mdpdsl.cli.build_parser()`` (via
  :func:`mdpdsl.cli.docgen.cli_markdown`), so the CLI reference always matches the
  CLI, including commands added later through ``COMMAND_MODULES``.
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

    generated = {"cli.md": cli_markdown()}
    for name, text in PLACEHOLDERS.items():
        if files.get_file_from_path(name) is None:
            generated[name] = text
    for name, text in generated.items():
        existing = files.get_file_from_path(name)
        if existing is not None:
            files.remove(existing)
        files.append(File.generated(config, name, content=text))
    return files
