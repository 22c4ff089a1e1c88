import os
import subprocess
import sys

import pytest
from support.paths import ROOT


def run_cli(*args, cwd=None, timeout=600):
    """Run the real ``mdpdsl`` CLI in a subprocess; returns CompletedProcess."""
    env = dict(os.environ)
    env.pop("MDPDSL_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "mdpdsl", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=timeout, env=env)


@pytest.fixture
def cli():
    return run_cli
