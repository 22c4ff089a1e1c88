"""The package's layering, checked on its import graph (issue 12).

Every ``import`` of an ``mdpdsl`` module counts — at module level and inside
functions alike (a function-level import is a dependency that merely runs
later); only ``if TYPE_CHECKING:`` blocks are left out.  The graph must have

- no cycle among library modules,
- no library module importing the command line (``mdpdsl.cli``),
- no import of another module's ``_private`` names,

except for the edges in :data:`ALLOWED_EDGES`, each with its reason.  And no
function over :data:`MAX_FUNCTION_LINES` lines or class over
:data:`MAX_CLASS_LINES` lines anywhere in the package, except those in
:data:`ALLOWED_LONG`, which say why at their top.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import pytest
from support.paths import ROOT

PACKAGE = ROOT / "mdpdsl"

#: Edges (importer, imported) that the rules allow anyway.  Keep this list short.
ALLOWED_EDGES = {
    # Convenience methods on the compiled model that hand it to a later stage
    # (``model.bilevel()``, ``model.to_env()``); the stages themselves never import upwards.
    ("mdpdsl.model", "mdpdsl.bilevel"): "CompiledModel.bilevel() convenience method",
    ("mdpdsl.model", "mdpdsl.gym_env"): "CompiledModel.to_env() convenience method",
    # Entry points and the old import path of the CLI's doc generator belong to the CLI.
    ("mdpdsl.__main__", "mdpdsl.cli"): "python -m mdpdsl runs the CLI",
    ("mdpdsl.docgen", "mdpdsl.cli.docgen"): "old public path of the CLI reference generator",
}


#: Longest function and class (lines from ``def``/``class`` to the last line, docstring included).
MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 600

#: Definitions that may stay longer: numba kernels (a kernel split in two passes its whole loop state between
#: the halves) and generated-code emitters.  Each carries a ``(Long: ...)`` reason at the top of its docstring.
ALLOWED_LONG = {
    "mdpdsl/bilevel/kernels.py::ctrl_values": "numba kernel: one loop over an explicit stack and its memo",
    "mdpdsl/bilevel/kernels.py::option_model": "numba kernel: a count pass and a fill pass share their loop state",
    "mdpdsl/bilevel/kernels.py::fill_chunk": "numba kernel: one fused pass over a chunk of the flat step (fill, rewards, "
                                             "events) keeping its first errors in the one-call-at-a-time order",
    "mdpdsl/bilevel/core.py::BiLevel": "the public face of every fidelity; its methods are short and delegate",
}



@dataclass(frozen=True)
class Import:
    importer: str
    imported: str  # a module
    name: str | None  # the name taken from it (``from X import name``), if not itself a module
    line: int


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    mods = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    mods["mdpdsl.grammars"] = ROOT / "grammars" / "__init__.py"  # package-dir mapping in pyproject
    return mods


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    """Every mdpdsl import in ``path`` (module level and inside functions; not under TYPE_CHECKING)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[Import] = []

    class Visitor(ast.NodeVisitor):
        def visit_If(self, node: ast.If) -> None:
            if _is_type_checking(node.test):
                for child in node.orelse:
                    self.visit(child)
                return
            self.generic_visit(node)

        def visit_Import(self, node: ast.Import) -> None:
            found.extend(Import(module, a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == "mdpdsl")

        def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if source.split(".")[0] != "mdpdsl":
                return
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                found.append(Import(module, sub, None, node.lineno) if sub in modules
                             else Import(module, source, alias.name, node.lineno))

    Visitor().visit(ast.parse(path.read_text(encoding="utf-8"), str(path)))
    return found


@pytest.fixture(scope="module")
def graph():
    modules = package_modules()
    edges = [imp for m, p in modules.items() for imp in imports_of(m, p, modules)]
    return modules, edges


def _allowed(imp: Import) -> bool:
    return (imp.importer, imp.imported) in ALLOWED_EDGES


def _where(imp: Import, modules) -> str:
    return f"{modules[imp.importer].relative_to(ROOT)}:{imp.line} imports {imp.imported}" + (
        f".{imp.name}" if imp.name else "")


def test_no_cycle_among_library_modules(graph):
    modules, edges = graph
    g = nx.DiGraph()
    g.add_nodes_from(modules)
    g.add_edges_from((e.importer, e.imported) for e in edges if e.importer != e.imported and not _allowed(e))
    cycles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    detail = []
    for c in cycles:
        members = set(c)
        detail += [_where(e, modules) for e in edges if e.importer in members and e.imported in members
                   and e.importer != e.imported and not _allowed(e)]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_library_never_imports_the_cli(graph):
    modules, edges = graph
    bad = [_where(e, modules) for e in edges
           if (e.imported == "mdpdsl.cli" or e.imported.startswith("mdpdsl.cli."))
           and not (e.importer == "mdpdsl.cli" or e.importer.startswith("mdpdsl.cli.")) and not _allowed(e)]
    assert not bad, "library modules importing the CLI:\n" + "\n".join(bad)


def test_no_private_names_across_modules(graph):
    modules, edges = graph
    bad = [_where(e, modules) for e in edges
           if e.name and e.name.startswith("_") and not e.name.startswith("__") and e.imported != e.importer
           and not _allowed(e)]
    assert not bad, "imports of another module's private names:\n" + "\n".join(bad)


def test_every_allowed_edge_still_exists(graph):
    """An exception that no longer matches anything must leave the list."""
    _, edges = graph
    present = {(e.importer, e.imported) for e in edges}
    stale = [f"{a} -> {b}" for (a, b) in ALLOWED_EDGES if (a, b) not in present]
    assert not stale, "stale entries in ALLOWED_EDGES:\n" + "\n".join(stale)


def test_the_checker_sees_function_level_imports_and_private_names(tmp_path):
    """The rules can fail: a function-level import and a private name are both found."""
    pkg = tmp_path / "mdpdsl" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "mdpdsl" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    src = pkg / "a.py"
    src.write_text("def f():\n    from .b import _hidden\n    from .. import other\n")
    modules = {"mdpdsl.sub.a": src, "mdpdsl.sub.b": pkg / "b.py", "mdpdsl.other": tmp_path / "mdpdsl" / "other.py"}
    got = imports_of("mdpdsl.sub.a", src, modules)
    assert Import("mdpdsl.sub.a", "mdpdsl.sub.b", "_hidden", 2) in got
    assert Import("mdpdsl.sub.a", "mdpdsl.other", None, 3) in got


# ---------------------------------------------------------------- long functions and classes


@dataclass(frozen=True)
class Definition:
    where: str  # "path::Qualified.name"
    kind: str  # "function" or "class"
    lines: int
    node: ast.AST


def definitions(path: Path, rel: str) -> list[Definition]:
    """Every function, method and class in ``path``, nested ones included, with its length in lines."""
    found: list[Definition] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                kind = "class" if isinstance(child, ast.ClassDef) else "function"
                found.append(Definition(f"{rel}::{name}", kind, child.end_lineno - child.lineno + 1, child))
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(path.read_text(encoding="utf-8"), str(path)), "")
    return found


def too_long(defs: list[Definition]) -> list[Definition]:
    return [d for d in defs if d.lines > (MAX_CLASS_LINES if d.kind == "class" else MAX_FUNCTION_LINES)]


@pytest.fixture(scope="module")
def long_definitions():
    return {d.where: d for p in sorted(PACKAGE.rglob("*.py"))
            for d in too_long(definitions(p, p.relative_to(ROOT).as_posix()))}


def test_no_long_functions_or_classes(long_definitions):
    bad = [f"{d.where}: {d.kind} of {d.lines} lines" for w, d in long_definitions.items()
           if w not in ALLOWED_LONG]
    assert not bad, (f"split these into named helpers (functions <= {MAX_FUNCTION_LINES} lines, classes <= "
                     f"{MAX_CLASS_LINES}):\n" + "\n".join(bad))


def reason_at_top(node: ast.AST) -> bool:
    """A ``(Long: ...)`` line among the first paragraphs of the docstring (summary line, then the reason)."""
    return "(Long:" in "\n".join((ast.get_docstring(node) or "").splitlines()[:4])


def test_allowed_long_definitions_say_why_at_their_top(long_definitions):
    missing = [w for w in ALLOWED_LONG if w in long_definitions and not reason_at_top(long_definitions[w].node)]
    assert not missing, "allowed long definitions without a '(Long: ...)' reason at the top:\n" + "\n".join(missing)


def test_every_allowed_long_definition_is_still_long(long_definitions):
    """An exception for something that is no longer long (or no longer exists) must leave the list."""
    stale = [w for w in ALLOWED_LONG if w not in long_definitions]
    assert not stale, "stale entries in ALLOWED_LONG:\n" + "\n".join(stale)


def test_the_length_check_finds_long_methods_and_nested_functions(tmp_path):
    """The rule can fail: a long method and a long nested function are both found, a short one is not."""
    body = "".join(f"        x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    src = tmp_path / "m.py"
    src.write_text(f"class C:\n    def long(self):\n{body}\n    def short(self):\n        pass\n"
                   f"def outer():\n    def inner():\n{body}")
    got = {d.where for d in too_long(definitions(src, "m.py"))}
    assert got == {"m.py::C.long", "m.py::outer", "m.py::outer.inner"}
