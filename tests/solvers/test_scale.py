"""Scale: the streamed exact solve equals the in-memory one; memory guard; many targets bi-level."""

import json

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.errors import MdpdslError
from mdpdsl.memory import estimate, parse_size
from mdpdsl.policy import load_policy
from mdpdsl.solvers import solve


@pytest.mark.parametrize("params", [
    {"N": 12, "TARGETS": 3},
    {"N": 10, "T": 20, "TARGETS": 5},
    {"N": 8, "TARGETS": 8},
])
def test_streamed_backward_equals_in_memory_backward(params, tmp_path):
    path = EXAMPLES / "rover_targets.mdp"
    full = solve(mdpdsl.compile_file(path, params), "backward")
    mir = mdpdsl.check_file(path, params)
    streamed = solve(mir, "backward", keep_values="all")
    assert np.array_equal(np.asarray(streamed.values), full.values)
    assert np.array_equal(streamed.actions, full.actions)
    compact = solve(mir, "backward", keep_values="initial", actions_dir=str(tmp_path / "acts"))
    assert compact.value_at_init() == full.value_at_init()
    assert set(compact.values.layers) == {0}
    files = sorted((tmp_path / "acts").glob("actions_*.npy"))
    L = compact.values.layer_size
    assert len(files) == full.values.size // L
    for f in files[:: max(1, len(files) // 5)]:
        t = int(f.stem.split("_")[1])
        assert np.array_equal(np.load(f), full.actions[t * L:(t + 1) * L])
    with pytest.raises(MdpdslError) as e:
        compact.value({"x": 1, "y": 1, "t": 5})
    assert e.value.diagnostics[0].code == "E802"
    # only the initial layer's values travel in the saved policy
    again = load_policy(compact.save(tmp_path / "p.npz"))
    assert again.value_at_init() == full.value_at_init()


def test_bilevel_with_many_targets_matches_flat():
    params = {"TARGETS": 5, "T": 60}  # the targets live on the 50x50 grid
    mir = mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", params)
    flat = solve(mir, "backward", keep_values="initial").value_at_init()
    bl = mdpdsl.compile_file(EXAMPLES / "rover_targets.mdp", params).bilevel()
    bl.solve()
    assert flat > 10
    assert bl.value_at_init() >= 0.95 * flat


def test_memory_model_refuses_with_alternatives(cli):
    r = cli("solve", EXAMPLES / "rover_targets.mdp", "-p", "TARGETS=10", "--backend", "vi", "--max-memory", "4G")
    assert r.returncode == 1 and "E601" in r.stderr and "--backend backward" in r.stderr and "--bilevel" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("solve", EXAMPLES / "rover_targets.mdp", "-p", "TARGETS=15", "--max-memory", "8G")
    assert r.returncode == 1 and "E601" in r.stderr and "--bilevel" in r.stderr
    m = mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", {"TARGETS": 10})
    streamed = estimate(m, "backward-streamed").bytes
    full = estimate(m, "backward").bytes
    assert streamed < 2 * 2**30 < 8 * 2**30 < full  # 2.6e8 states: streaming fits, the full matrix does not
    assert parse_size("8G") == 8 * 2**30 and parse_size("512M") == 512 * 2**20


def test_streamed_solve_through_the_cli_with_an_at_state(cli, tmp_path):
    r = cli("solve", EXAMPLES / "rover_targets.mdp", "-p", "N=12", "-p", "TARGETS=3", "--keep-values", "initial",
            "--at", "x=2,y=3,t=7", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    full = solve(mdpdsl.compile_file(EXAMPLES / "rover_targets.mdp", {"N": 12, "TARGETS": 3}), "backward")
    assert out["value"] == full.value("x=2,y=3,t=7")
