"""Parsed model files, cached: a file that did not change is not parsed again.

Parsing with lark costs a process ~0.1 s — importing lark, loading its LALR
tables, lexing and building the tree — of a ``mdpdsl check`` that otherwise
takes about as long.  :func:`parse_file_text` keeps the syntax tree of a model
file's text in the ``ast`` directory of the cache (:mod:`mdpdsl.cache`),
named by a hash of the text, its path (spans name it) and the parser's own
sources (grammar, :mod:`mdpdsl.parse`, :mod:`mdpdsl.ast`), so any change to
either parses afresh.  Text with syntax errors is never cached (its
diagnostics come from the parser every time).  ``MDPDSL_PARSE_CACHE=0``
turns the cache off.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Optional

from . import cache

if TYPE_CHECKING:
    from .ast import Model

__all__ = ["parse_file_text", "MAX_ENTRIES"]

#: The cache keeps about this many parsed files (the oldest are removed).
MAX_ENTRIES = 256

_FORMAT = b"mdpdsl-ast-1"
_PARSER_HASH: Optional[bytes] = None


def _parser_hash() -> bytes:
    """A hash of everything that decides what a text parses to."""
    global _PARSER_HASH
    if _PARSER_HASH is None:
        here = Path(__file__).resolve().parent
        h = hashlib.sha256(_FORMAT)
        for source in (here / "parse.py", here / "ast.py", _grammar_path(here)):
            h.update(source.read_bytes() if source is not None and source.is_file() else b"?")
        _PARSER_HASH = h.digest()
    return _PARSER_HASH


def _grammar_path(here: Path) -> Optional[Path]:
    for candidate in (here / "grammars" / "mdp.lark", here.parent / "grammars" / "mdp.lark"):
        if candidate.is_file():
            return candidate
    return None


def parse_file_text(text: str, path: str) -> "Model":
    """``mdpdsl.parse.parse(text, path)``, from the cache when this text was parsed before.

    Raises
    ------
    MdpdslError
        Syntax errors, as :func:`mdpdsl.parse.parse` reports them.
    """
    directory = cache.directory("ast") if os.environ.get("MDPDSL_PARSE_CACHE", "1") != "0" else None
    entry = None
    if directory is not None:
        try:
            key = hashlib.sha256(_parser_hash() + b"\0" + path.encode() + b"\0" + text.encode("utf-8")).hexdigest()
        except (OSError, UnicodeEncodeError):
            key = None
        if key is not None:
            entry = directory / f"{key[:40]}.pickle"
            got = _load(entry)
            if got is not None:
                return got
    from .parse import parse

    tree = parse(text, path)
    if entry is not None and cache.publish(entry, lambda f: _dump(tree, f)):
        _prune(entry.parent)
    return tree


def _dump(tree, f) -> None:
    try:
        pickle.dump(tree, f, protocol=pickle.HIGHEST_PROTOCOL)
    except RecursionError as exc:  # a syntax tree nested deeper than pickle recurses: not cached
        raise OSError("the syntax tree is too deep to cache") from exc


def _load(entry: Path):
    try:
        with open(entry, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        return None
    except Exception:  # a damaged or stale entry: parse again (and drop it)
        try:
            entry.unlink()
        except OSError:
            pass
        return None


def _prune(directory: Path) -> None:
    try:
        entries = [e for e in os.scandir(directory) if e.name.endswith(".pickle")]
        if len(entries) <= MAX_ENTRIES:
            return
        entries.sort(key=lambda e: e.stat().st_mtime)
        for e in entries[:len(entries) - MAX_ENTRIES]:
            os.unlink(e.path)
    except OSError:
        pass
