"""Shared by ``test_cli_golden.py`` and ``update_cli_goldens.py``: golden diagnostics of the command line itself.

``tests/golden`` pins the diagnostics of models; these cases pin what the CLI
says about its files and options (``E8xx``): outputs that cannot or may not be
written, damaged inputs, option values it refuses.  Each case runs the real
CLI (``python -m mdpdsl``) as a subprocess in a fresh scratch directory that
holds ``forest.mdp`` (from ``tests/golden_cli/``) and whatever the case's
``setup`` puts there; ``tests/golden_cli/NAME.txt`` holds the expected stderr.
Paths in the output are relative to the scratch directory (or fixed system
paths such as ``/dev/null``), so the goldens pass from any checkout.  Failures
whose text depends on the user (``/sys`` is "Permission denied" or "Operation
not permitted" depending on root) are tested in ``test_outputs.py`` instead.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from .paths import GOLDEN_CLI

GOLDEN_CLI_DIR = GOLDEN_CLI
MODEL = GOLDEN_CLI_DIR / "forest.mdp"


@dataclass(frozen=True)
class Case:
    """One golden case: the arguments after ``mdpdsl``, a ``setup(scratch_dir)`` and the exit status expected."""

    argv: tuple
    setup: Optional[Callable[[Path], None]] = None
    exit: int = 1
    env: dict = field(default_factory=dict)


def _solved_policy(d: Path, name: str = "policy.npz") -> Path:
    import mdpdsl
    from mdpdsl.solvers import solve

    path = d / name
    solve(mdpdsl.compile_file(d / "forest.mdp"), "vi").save(path)
    return path


def _truncated(d: Path) -> None:
    data = _solved_policy(d).read_bytes()
    (d / "truncated.npz").write_bytes(data[: len(data) // 3])


def _garbage(d: Path) -> None:
    (d / "garbage.npz").write_bytes(bytes(range(256)) * 4)


def _fifo(d: Path) -> None:
    os.mkfifo(d / "fifo.npz")


def _existing(d: Path) -> None:
    (d / "old.npz").write_bytes(b"what the user had")


def _directory(d: Path) -> None:
    (d / "out").mkdir()


def _outside_data(d: Path) -> None:
    (d / "outside.csv").write_text("1\n2\n3\n")
    (d / "models").mkdir()
    (d / "models" / "loads.mdp").write_text(
        "mdp loads\ndiscount 0.9\nconst W[1..3] = load \"../outside.csv\"\nstate k : 1..3 init 1\n"
        "action stay : k' = k\nreward r : W[k]\n")


CASES: dict[str, Case] = {
    # outputs that cannot be written
    "output_is_a_directory": Case(("solve", "forest.mdp", "-o", "out"), _directory),
    "output_is_a_device": Case(("solve", "forest.mdp", "--csv", "/dev/null")),
    "output_in_a_missing_directory": Case(("render", "forest.mdp", "--field", "-o", "figures/field.png")),
    "output_under_a_file": Case(("study", "forest.mdp", "--vary", "S=3,4", "-o", "forest.mdp/rows.csv")),
    # nothing the user has is lost
    "output_overwrites_the_model": Case(("solve", "forest.mdp", "-o", "forest.mdp")),
    "csv_overwrites_the_model": Case(("solve", "forest.mdp", "--csv", "forest.mdp", "--force")),
    "output_exists": Case(("compile", "forest.mdp", "-o", "old.npz"), _existing),
    # inputs that are not what they should be
    "policy_truncated": Case(("simulate", "forest.mdp", "--policy", "truncated.npz"), _truncated),
    "policy_garbage": Case(("simulate", "forest.mdp", "--policy", "garbage.npz"), _garbage),
    "policy_fifo": Case(("simulate", "forest.mdp", "--policy", "fifo.npz"), _fifo),
    "policy_dev_zero": Case(("simulate", "forest.mdp", "--policy", "/dev/zero")),
    "policy_directory": Case(("simulate", "forest.mdp", "--policy", "out"), _directory),
    "export_truncated_model": Case(("export", "truncated.npz", "-f", "drn", "-o", "forest.drn"), _truncated),
    "data_file_outside_the_data_root": Case(("study", "models/loads.mdp", "--vary", "k=1", "--data-root", "models"),
                                            _outside_data),
    # option values
    "simulate_negative_seed": Case(("simulate", "forest.mdp", "--seed", "-1"), exit=2),
    "study_negative_workers": Case(("study", "forest.mdp", "--vary", "S=3,4", "--workers", "-2", "--executor",
                                    "processes"), exit=2),
    "tolerance_nan": Case(("solve", "forest.mdp", "--tol", "nan"), exit=2),
    "max_states_zero": Case(("solve", "forest.mdp", "--max-states", "0"), exit=2),
    "parameter_given_twice": Case(("solve", "forest.mdp", "-p", "S=3", "-p", "S=4")),
    "state_component_given_twice": Case(("solve", "forest.mdp", "--at", "age=1,age=2")),
    "state_empty": Case(("solve", "forest.mdp", "--at", "")),
    "fidelity_without_bilevel": Case(("solve", "forest.mdp", "--fidelity", "optimistic")),
    "actions_dir_without_streaming": Case(("solve", "forest.mdp", "--actions-dir", "actions")),
    # messages that must fit the model
    "memory_limit_without_targets": Case(("solve", "forest.mdp", "--max-memory", "1K", "-p", "S=1000")),
}


def run(name: str) -> subprocess.CompletedProcess:
    """Run case ``name`` in a fresh scratch directory (removed afterwards)."""
    case = CASES[name]
    env = {k: v for k, v in os.environ.items() if k != "MDPDSL_DEBUG"}
    env.update(PYTHONIOENCODING="utf-8", COLUMNS="100", **case.env)  # argparse wraps its usage at COLUMNS
    with tempfile.TemporaryDirectory(prefix="mdpdsl-golden-") as tmp:
        scratch = Path(tmp)
        shutil.copy(MODEL, scratch / MODEL.name)
        if case.setup is not None:
            case.setup(scratch)
        return subprocess.run([sys.executable, "-m", "mdpdsl", *case.argv], cwd=scratch, env=env, capture_output=True,
                              text=True, encoding="utf-8", timeout=120)


def expected_path(name: str) -> Path:
    return GOLDEN_CLI_DIR / f"{name}.txt"
