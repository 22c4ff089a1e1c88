"""exact.load_ahead / load_kernels: the numba engine loads every kernel of the solve and the controller's
evaluation when the split is derived, before the solve's clock (LLVM's code mapped back once, before anything
is built), on the types they get later; load_kernels alone does the same right after a flat step."""

import json
import os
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
#: of the flat step (the engine's and the model's generated ones), of the solve and of the evaluation
#: (``ctrl_steps``: the rollout decides), their types once the split is derived (or, with ``flat_step``,
#: after a flat step and load_kernels), and after the solve and the evaluation.
_SCRIPT = """
import json, sys
import mdpdsl
from mdpdsl.bilevel import derive, kernels
from mdpdsl.bilevel.exact import flat_step, load_kernels, step_kernel
LATER = ("low_reach", "low_solve", "low_solve_exits", "option_stops", "option_model", "hl_ensure", "hl_lookup",
         "ctrl_values", "ctrl_steps")
def signatures(names, space):
    return {n: sorted(str(s) for s in space[n].signatures) for n in names}
bl = derive(mdpdsl.check_file(sys.argv[1], json.loads(sys.argv[2])), engine="numba")
gen = step_kernel(bl)
step, step_names = vars(gen.module), sorted(gen.source.modes)
def loaded():
    return {**signatures(LATER + ("fill_chunk",), vars(kernels)), **signatures(step_names, step)}
if sys.argv[3] == "flat_step":
    F, _goals = flat_step(bl)
    load_kernels(bl, F)
ahead = loaded()
bl.solve()
bl.value_at_init()
print(json.dumps({"rollout": bl.rollout, "steps": step_names, "loaded": ahead, "after": loaded()}))
"""


@pytest.mark.parametrize("name, params", [
    ("rover_targets.mdp", {"TARGETS": 3, "N": 12}),  # a rollout: the controller's decisions are called too
    ("helicopter.mdp", {}),  # outcomes branch
])
@pytest.mark.parametrize("where", ["derive", "flat_step"])
def test_every_kernel_is_loaded_ahead_on_the_types_it_is_called_with(name, params, where):
    env = {**os.environ, "MDPDSL_KERNELS": "always"}  # the flat step by its generated kernel, as in a large split
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(EXAMPLES / name), json.dumps(params), where],
                       capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["rollout"] > 0
    assert got["steps"], "the flat step is the model's generated kernel"
    assert all(got["loaded"].values()), got["loaded"]
    assert got["after"] == got["loaded"]  # nothing was loaded later: no new types


def test_a_solve_after_derive_maps_no_llvm_code_back(monkeypatch):
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    bl = derive(mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", {"TARGETS": 3, "N": 12}), engine="numba")
    assert "_loaded_kernels" in bl.__dict__
    calls = []
    monkeypatch.setattr(llvmpages, "release_llvm_pages", lambda: calls.append(1) or 0)
    bl.solve()
    assert calls == []  # every kernel was loaded when derived: no phase reads /proc/self/smaps


def test_the_numpy_engine_loads_nothing_ahead():
    bl = derive(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {}), engine="numpy")
    assert "_loaded_kernels" not in bl.__dict__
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
