"""The source distribution carries its tests: build it, install it in a fresh venv, run a subset of its tests there.

Slow (a fresh virtualenv with the ``test`` extra: numba, scipy, matplotlib...):
``pytest -m slow tests/docs/test_sdist.py``.  Needs ``build`` (in the ``test``
extra) and the package index.  The unpacked sdist's own ``mdpdsl/`` is removed
before its tests run, so they exercise the installed package, grammar included.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import venv

import pytest
from support.paths import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

#: Tests run from the installed sdist: diagnostics (goldens run ``python -m mdpdsl``), the formatter on the
#: shipped examples, the examples' state counts, the exporters.
SUBSET = ["tests/cli/test_golden.py", "tests/parse/test_fmt.py", "tests/parse/test_diagnostics.py",
          "tests/docs/test_examples.py", "tests/interop/test_export.py", "tests/interop/test_export_labels.py"]

MUST_HAVE = ["LICENSE", "tests/conftest.py", "tests/support/__init__.py", "tests/support/paths.py",
             "tests/support/ecosystem_helpers.py", "tests/support/dist_helpers.py", "tests/support/indep.py",
             "tests/support/golden_runner.py", "tests/golden/syntax_missing_value.mdp", "tests/golden/syntax_missing_value.txt",
             "tests/fixtures/design_example.mdp", "examples/rover_visit.mdp", "examples/data",
             "grammars/mdp.lark", "editors/textmate/mdp.tmLanguage.json"]


def run(cmd, **kw):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=1500, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_sdist_installs_and_its_tests_pass(tmp_path):
    pytest.importorskip("build", reason="build is not installed (pip install 'mdpdsl[test]')")
    run([sys.executable, "-m", "build", "--sdist", "--outdir", tmp_path / "dist", ROOT])
    (sdist,) = (tmp_path / "dist").glob("mdpdsl-*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
        tar.extractall(tmp_path / "src", filter="data")
    missing = [m for m in MUST_HAVE if m not in names]
    assert not missing, f"the sdist lacks {missing}"
    assert not [n for n in names if "node_modules" in n or "__pycache__" in n]
    (src,) = (tmp_path / "src").iterdir()
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "MDPDSL_DEBUG")}
    run([py, "-m", "pip", "install", "-q", f"{sdist}[test]"], env=env)
    # The tests must use the installed package: take the sources away.
    shutil.rmtree(src / "mdpdsl")
    shutil.rmtree(src / "grammars")
    where = run([py, "-I", "-c", "import mdpdsl, mdpdsl.parse as p; print(mdpdsl.__file__); print(len(p.grammar_text()))"],
                env=env, cwd=src)
    assert str(env_dir) in where.stdout.splitlines()[0]
    r = run([env_dir / "bin" / "pytest", "-q", "-p", "no:cacheprovider", *SUBSET], env=env, cwd=src)
    assert " passed" in r.stdout and " failed" not in r.stdout
    print("tests of the installed sdist:", r.stdout.strip().splitlines()[-1])  # shown with pytest -s
