import os
import subprocess
import sys

import pytest
from support.paths import ROOT


def _numba_cache_of_this_xdist_worker():
    """Give each pytest-xdist worker (``make test`` runs two) a numba cache directory of its own.

    Two processes that compile different signatures of one ``cache=True`` function at the same time can both
    take the same data file name (numba's index is read, extended and rewritten without a lock), and the loser's
    index then points at the winner's machine code.  The workers' subprocesses (the CLI, MPI ranks) inherit the
    directory.  A directory the caller set is kept, one level down per worker.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if not worker:
        return
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "mdpdsl-tests", "numba")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(base, worker)
    if "numba" in sys.modules:  # read at import: not the case when the workers start, but be sure
        sys.modules["numba"].core.config.reload_config()


_numba_cache_of_this_xdist_worker()


def pytest_collection_modifyitems(config, items):
    """Under ``--dist loadgroup``, keep the tests of a module that share a module- or session-scoped fixture on
    one worker, so that the fixture (a compiled model, a cluster, a hundred CLI runs) is built once, not once per
    worker.  Tests that already name a group keep it."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        # (a fixture of pytest or a plugin, such as tmp_path's session-wide factory, has no base id)
        if any(fd[-1].baseid and fd[-1].scope in ("module", "package", "session") for fd in defs if fd):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


def run_cli(*args, cwd=None, timeout=600):
    """Run the real ``mdpdsl`` CLI in a subprocess; returns CompletedProcess."""
    env = dict(os.environ)
    env.pop("MDPDSL_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "mdpdsl", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=timeout, env=env)


@pytest.fixture
def cli():
    return run_cli
