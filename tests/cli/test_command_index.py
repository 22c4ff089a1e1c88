"""The CLI imports only the module of the command it runs (start-up time), and knows which one that is."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

from support.paths import EXAMPLES

from mdpdsl.cli import COMMAND_INDEX, COMMAND_MODULES, build_parser, command_of
from mdpdsl.cli.docgen import subcommands


def test_the_index_lists_every_registered_command_in_help_order():
    assert list(COMMAND_INDEX) == list(subcommands(build_parser()))
    assert set(COMMAND_INDEX.values()) == set(COMMAND_MODULES)


def parser_of_module(module: str):
    parser = argparse.ArgumentParser(prog="mdpdsl")
    importlib.import_module(module).register(parser.add_subparsers(dest="command"))
    return parser


def test_each_command_is_registered_by_the_module_the_index_names():
    for name, module in COMMAND_INDEX.items():
        alone = parser_of_module(module)
        assert name in subcommands(alone), (name, module)
        assert set(subcommands(build_parser(name))) == set(subcommands(alone))


def test_the_command_is_the_first_argument_only():
    assert command_of(["check", "m.mdp"]) == "check"
    assert command_of(["-h", "check"]) is None  # global help lists every command
    assert command_of(["nonsense"]) is None
    assert command_of([]) is None


def test_check_loads_no_other_command_module_and_an_unknown_command_lists_them_all():
    code = ("import sys; from mdpdsl.cli import main; code = main(['check', sys.argv[1]]); "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('mdpdsl.cli.')))); sys.exit(code)")
    r = subprocess.run([sys.executable, "-c", code, str(EXAMPLES / "rover_visit.mdp")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    loaded = r.stdout.split("\n")[-2].split()
    assert "mdpdsl.cli.check" in loaded
    assert not {"mdpdsl.cli.solve", "mdpdsl.cli.ecosystem", "mdpdsl.cli.study", "mdpdsl.cli.experiment"} & set(loaded)
    r = subprocess.run([sys.executable, "-m", "mdpdsl", "nonsense"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "invalid choice" in r.stderr and "experiment" in r.stderr and "check" in r.stderr
