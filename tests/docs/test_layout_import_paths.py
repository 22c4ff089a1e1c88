"""The package layout: every old public import path still works, the wheel lists every package,
and the CLI's modules form no cycle and use only public names of each other."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys

import pytest
from support.paths import ROOT

PACKAGE = ROOT / "mdpdsl"

#: (old module, public names it had before the move, where each lives now).
OLD_PATHS = [
    ("mdpdsl.export", ["FORMATS", "export"], "mdpdsl.interop.export"),
    ("mdpdsl.export", ["export_prism"], "mdpdsl.interop.prism"),
    ("mdpdsl.export", ["export_drn"], "mdpdsl.interop.drn"),
    ("mdpdsl.export", ["storm_property", "prism_identifier", "variable_names", "action_labels", "TERMINAL_LABEL",
                       "REWARD_NAME", "PRISM_KEYWORDS"], "mdpdsl.interop.naming"),
    ("mdpdsl.export_prism_lang", ["export_prism_lang", "prism_program"], "mdpdsl.interop.prism_lang"),
    ("mdpdsl.lsp", ["VALIDATE_MAX_STATES", "Definition", "Analysis", "analyse", "build_server", "serve"],
     "mdpdsl.interop.lsp"),
    ("mdpdsl.executors", ["EXECUTORS", "make_executor", "DaskExecutor", "as_executor", "is_thread_pool", "map_jobs",
                          "ModelSource", "model_source", "data_files"], "mdpdsl.parallel.executors"),
    ("mdpdsl.study", ["StudyJob", "run_study_job", "points", "study", "COLUMNS", "write_results"], "mdpdsl.parallel.study"),
    ("mdpdsl.memory", ["Estimate", "parse_size", "physical_memory", "estimate", "check_memory"], "mdpdsl.parallel.memory"),
    ("mdpdsl.docgen", ["subcommands", "cli_markdown", "main"], "mdpdsl.cli.docgen"),
    ("mdpdsl.model", ["atomic_write", "open_npz"], "mdpdsl.files"),
    ("mdpdsl.cli", ["EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_NOT_CONVERGED", "EXIT_INTERNAL", "EXIT_INTERRUPTED",
                    "COMMANDS", "command", "parse_params", "peak_memory_mb", "emit_json", "Progress", "fmt_count"],
     "mdpdsl.cli.common"),
    ("mdpdsl.cli", ["cmd_check", "cmd_compile", "cmd_fmt"], "mdpdsl.cli.check"),
]

#: Old paths of modules that need an optional extra.
OPTIONAL_PATHS = [
    ("mdpdsl.gym_env", ["ENV_ID", "MdpEnv", "make_env"], "mdpdsl.interop.gym_env", "gymnasium"),
    ("mdpdsl.pygments_lexer", ["MdpLexer"], "mdpdsl.interop.pygments_lexer", "pygments"),
]


def _same_objects(old: str, names: list[str], new: str) -> None:
    old_mod, new_mod = importlib.import_module(old), importlib.import_module(new)
    for name in names:
        assert getattr(old_mod, name) is getattr(new_mod, name), f"{old}.{name} is not {new}.{name}"


@pytest.mark.parametrize("old, names, new", OLD_PATHS, ids=lambda v: v if isinstance(v, str) else None)
def test_old_import_path_exposes_the_same_objects(old, names, new):
    _same_objects(old, names, new)


@pytest.mark.parametrize("old, names, new, extra", OPTIONAL_PATHS, ids=lambda v: v if isinstance(v, str) else None)
def test_old_import_path_of_an_optional_module(old, names, new, extra):
    pytest.importorskip(extra)
    _same_objects(old, names, new)


def test_gymnasium_id_through_the_old_module_path():
    gym = pytest.importorskip("gymnasium")
    env = gym.make("mdpdsl.gym_env:mdpdsl/Mdp-v0", path=str(ROOT / "examples" / "forest.mdp"))
    from mdpdsl.interop.gym_env import MdpEnv

    assert isinstance(env.unwrapped, MdpEnv)
    env.close()


def test_shims_only_re_export():
    """A module at an old path is a docstring and imports from the new home, nothing else."""
    for old in sorted({o for o, _, _ in OLD_PATHS + [p[:3] for p in OPTIONAL_PATHS]} - {"mdpdsl.cli", "mdpdsl.model"}):
        path = PACKAGE / (old.split(".", 1)[1] + ".py")
        tree = ast.parse(path.read_text())
        assert ast.get_docstring(tree), path
        for node in tree.body[1:]:
            allowed = (ast.ImportFrom, ast.Import, ast.Assign, ast.If)  # If: `python -m mdpdsl.docgen`
            assert isinstance(node, allowed), f"{path.name}:{node.lineno} does more than re-export"


@pytest.mark.parametrize("module", ["mdpdsl.cli", "mdpdsl.docgen", "mdpdsl.cli.docgen"])
def test_python_dash_m_entry_points(module):
    args = ["cli"] if "docgen" in module else ["check", str(ROOT / "examples" / "forest.mdp")]
    r = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert ("# CLI reference" in r.stdout) if "docgen" in module else (": ok (" in r.stdout)


def test_pyproject_lists_every_package():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"]) - {"mdpdsl.grammars"}
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")}
    assert on_disk == listed
    scripts = config["project"]["scripts"]
    assert scripts["mdpdsl"] == "mdpdsl.cli:main"
    for entry in [scripts["mdpdsl"], *config["project"]["entry-points"]["pygments.lexers"].values()]:
        module, _, attr = entry.partition(":")
        if module.endswith("pygments_lexer"):
            pytest.importorskip("pygments")
        assert callable(getattr(importlib.import_module(module), attr))


def _cli_imports() -> dict[str, list[tuple[str, list[str]]]]:
    """For each module of mdpdsl/cli: the CLI modules it imports (anywhere in it) and the names it takes."""
    out = {}
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        mod = path.stem
        found = []
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                target = node.module or "__init__"
                found.append((target, [a.name for a in node.names]))
        out[mod] = found
    return out


def test_cli_modules_form_no_cycle():
    graph = {m: {t for t, _ in deps} for m, deps in _cli_imports().items()}
    state: dict[str, int] = {}

    def visit(m, stack):
        if state.get(m) == 1:
            raise AssertionError("import cycle in mdpdsl/cli: " + " -> ".join(stack + [m]))
        if state.get(m) == 2:
            return
        state[m] = 1
        for t in sorted(graph.get(m, ())):
            visit(t, stack + [m])
        state[m] = 2

    for m in sorted(graph):
        visit(m, [])


def test_cli_modules_import_no_private_names_of_each_other():
    for mod, deps in _cli_imports().items():
        for target, names in deps:
            private = [n for n in names if n.startswith("_")]
            assert not private, f"mdpdsl/cli/{mod}.py imports {private} from .{target}"


def test_importing_the_cli_loads_nothing_heavy():
    code = ("import sys, mdpdsl.cli; mdpdsl.cli.build_parser(); "
            "print(' '.join(m for m in ('numba', 'scipy', 'matplotlib', 'networkx', 'gymnasium', 'pygls', 'distributed',"
            " 'mpi4py') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == []
