"""docs/results.md reports the run in docs/results: its tables are what bench/results_tables.py prints from it."""

import importlib.util
import re

from support.paths import ROOT

PAGE = ROOT / "docs" / "results.md"
RESULTS = ROOT / "docs" / "results"


def tables_module():
    spec = importlib.util.spec_from_file_location("results_tables", ROOT / "bench" / "results_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def marked_tables(text):
    """``{name: table text}`` for every ``<!-- generated: bench/results_tables.py NAME -->`` in the page."""
    out = {}
    for m in re.finditer(r"<!-- generated: bench/results_tables.py (\S+) -->\n((?:\|.*\n?)+)", text):
        out[m.group(1)] = m.group(2).strip()
    return out


def test_every_generated_table_is_on_the_page_and_matches_the_run():
    mod = tables_module()
    text = PAGE.read_text(encoding="utf-8")
    found = marked_tables(text)
    assert set(found) == set(mod.TABLES), "every table, once"
    for name, got in found.items():
        assert got == mod.generate(RESULTS, name).strip(), f"table {name} differs from bench/results_tables.py {name}"
    assert mod.runtime(RESULTS).splitlines()[0] in text


def test_every_figure_on_the_page_exists():
    text = PAGE.read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert len(images) >= 8
    for img in images:
        assert (PAGE.parent / img).is_file(), img
