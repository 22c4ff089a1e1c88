"""exact.load_kernels: the numba engine loads every kernel of the solve and the controller's evaluation right
after the flat step (LLVM's code mapped back once, before the rest is built), on the types they get later."""

import json
import subprocess
import sys

import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.bilevel.exact import flat_step, load_kernels, release_after
from mdpdsl.lower import llvmpages

EXAMPLES = ROOT / "examples"
#: In a fresh process (this one's kernels may have been called on other types by other tests): the kernels
#: of the solve and the evaluation after the flat step (``ctrl_steps``: the rollout decides), their types
#: after load_kernels and after the solve and the evaluation.
_SCRIPT = """
import json, sys
import mdpdsl
from mdpdsl.bilevel import derive, kernels
from mdpdsl.bilevel.exact import flat_step, load_kernels
LATER = ("low_reach", "low_solve", "low_solve_exits", "option_stops", "option_model", "hl_ensure", "hl_lookup",
         "ctrl_values", "ctrl_steps")
def signatures():
    return {n: sorted(str(s) for s in getattr(kernels, n).signatures) for n in LATER}
bl = derive(mdpdsl.check_file(sys.argv[1], json.loads(sys.argv[2])), engine="numba")
F, _goals = flat_step(bl)
load_kernels(bl, F)
loaded = signatures()
bl.solve()
bl.value_at_init()
print(json.dumps({"rollout": bl.rollout, "loaded": loaded, "after": signatures()}))
"""


@pytest.mark.parametrize("name, params", [
    ("rover_targets.mdp", {"TARGETS": 3, "N": 12}),  # a rollout: the controller's decisions are called too
    ("helicopter.mdp", {}),  # outcomes branch
])
def test_every_later_kernel_is_loaded_with_the_flat_step_on_the_types_it_is_called_with(name, params):
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(EXAMPLES / name), json.dumps(params)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["rollout"] > 0
    assert all(got["loaded"].values()), got["loaded"]
    assert got["after"] == got["loaded"]  # nothing was loaded later: no new types


def test_the_numpy_engine_loads_nothing_ahead():
    bl = derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {}), engine="numpy")
    F, _goals = flat_step(bl)
    load_kernels(bl, F)
    assert "_loaded_kernels" not in bl.__dict__


def test_after_a_phase_llvm_pages_are_released_only_if_a_kernel_was_loaded_since(monkeypatch):
    bl = derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {}), engine="numba")
    F, _goals = flat_step(bl)
    load_kernels(bl, F)
    calls = []
    monkeypatch.setattr(llvmpages, "release_llvm_pages", lambda: calls.append(1) or 0)
    release_after(bl)
    assert calls == []  # nothing loaded since: no read of /proc/self/smaps
    bl.__dict__["_kernel_signatures"] -= 1  # as if a kernel had been loaded on new types since
    release_after(bl)
    release_after(bl)
    assert calls == [1]
