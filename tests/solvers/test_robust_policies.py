"""Saved policies and missions know the model they were solved for; reachable builds are sized as built.

Issue 15: ``simulate --policy`` checked only the state count (a policy solved with ``SHADOW=-5``
was used with ``SHADOW=-100``), ``plan`` refused a comment-only edit, and ``solve --reachable``
refused a one-state reachable model with a memory estimate of the full product.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl import MdpdslError
from mdpdsl.bilevel import derive
from mdpdsl.fingerprint import ir_fingerprint, model_fingerprint
from mdpdsl.fmt import format_model
from mdpdsl.parallel.memory import estimate, estimate_built
from mdpdsl.parse import parse
from mdpdsl.policy import load_policy
from mdpdsl.solvers.registry import solve

ROVER = (EXAMPLES / "rover_visit.mdp").read_text()


@pytest.fixture()
def rover(tmp_path):
    shutil.copytree(EXAMPLES / "data", tmp_path / "data")
    path = tmp_path / "rover.mdp"
    path.write_text(ROVER)
    return path


def fingerprint_of(path, text=None, **params):
    if text is not None:
        path.write_text(text)
    return ir_fingerprint(mdpdsl.check_file(path, params))


def test_the_fingerprint_is_of_the_semantics_not_the_text(rover):
    base = fingerprint_of(rover)
    assert fingerprint_of(rover, "// a comment on top\n" + ROVER.replace("\n", "   \n")) == base
    messy = ROVER.replace(" = ", "  =  ").replace(", ", " ,  ")  # the same model, not in canonical form
    formatted = format_model(parse(messy))
    assert formatted != messy and fingerprint_of(rover, messy) == base and fingerprint_of(rover, formatted) == base
    assert fingerprint_of(rover, ROVER, SHADOW=-100) != base
    assert fingerprint_of(rover, ROVER, SHADOW=-5) == base  # the default, given explicitly
    assert fingerprint_of(rover, ROVER.replace("param ROCK = -20", "param ROCK = -21")) != base
    assert "min(y + 1, N)" in ROVER
    assert fingerprint_of(rover, ROVER.replace("min(y + 1, N)", "min(y + 1, N - 1)")) != base


def test_the_fingerprint_covers_the_data_files(rover):
    base = fingerprint_of(rover, ROVER)
    data = rover.parent / "data" / "case010.csv"
    lines = data.read_text().splitlines()
    data.write_text("\n".join(lines[:1] + [",".join(lines[1].split(",")[:-1] + ["7"])] + lines[2:]) + "\n")
    assert fingerprint_of(rover) != base


def test_a_policy_carries_its_model_s_fingerprint_and_refuses_another(rover, tmp_path):
    model = mdpdsl.compile_file(rover)
    policy = solve(model, "backward")
    assert policy.model_fingerprint == model.fingerprint() == model_fingerprint(model.ir, model.n_states, model.n_actions)
    policy.save(tmp_path / "p.npz")
    loaded = load_policy(tmp_path / "p.npz")
    assert loaded.model_fingerprint == policy.model_fingerprint and loaded.model_params["SHADOW"] == -5
    assert loaded.check_fits(model) is None
    rover.write_text("// reformatted\n" + format_model(parse(ROVER)))
    assert loaded.check_fits(mdpdsl.compile_file(rover)) is None
    with pytest.raises(MdpdslError) as info:
        loaded.check_fits(mdpdsl.compile_file(rover, {"SHADOW": -100}), "p.npz")
    (d,) = info.value.diagnostics
    assert d.code == "E802" and d.message == "p.npz was solved for a different model"
    assert d.notes == ("parameter SHADOW was -5 when it was solved, it is -100 now",)
    # A streamed solve (no matrices) is stamped with the fingerprint of the full build.
    streamed = solve(model.ir, "backward")
    assert streamed.model_fingerprint == policy.model_fingerprint


def test_a_policy_of_another_build_or_an_older_file(rover, tmp_path):
    model = mdpdsl.compile_file(rover)
    policy = solve(model, "backward")
    with pytest.raises(MdpdslError):
        policy.check_fits(mdpdsl.compile_file(rover, reachable=True))
    policy.model_fingerprint, policy.model_params = None, {}
    policy.save(tmp_path / "old.npz")
    warning = load_policy(tmp_path / "old.npz").check_fits(model, "old.npz")
    assert "old.npz carries no model fingerprint" in warning


def test_cli_simulate_policy_checks_the_fingerprint(rover, tmp_path, cli):
    r = cli("solve", rover, "-o", tmp_path / "p.npz", "-p", "SHADOW=-5")
    assert r.returncode == 0, r.stderr
    r = cli("simulate", rover, "--policy", tmp_path / "p.npz", "-p", "SHADOW=-100", "-n", "5")
    assert r.returncode == 1 and "error[E802]" in r.stderr and "parameter SHADOW was -5" in r.stderr, r.stderr
    rover.write_text("// only a comment\n" + ROVER)
    r = cli("simulate", rover, "--policy", tmp_path / "p.npz", "-n", "5")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    rover.write_text(ROVER.replace("param ROCK = -20", "param ROCK = -2"))
    r = cli("simulate", rover, "--policy", tmp_path / "p.npz", "-n", "5")
    assert r.returncode == 1 and "parameter ROCK was -20 when it was solved, it is -2 now" in r.stderr, r.stderr
    rover.write_text(ROVER.replace("min(y + 1, N)", "min(y + 1, N - 1)"))
    r = cli("simulate", rover, "--policy", tmp_path / "p.npz", "-n", "5")
    assert r.returncode == 1 and "the model's expressions, its data files or its build" in r.stderr, r.stderr


def test_a_saved_model_keeps_its_fingerprint(rover, tmp_path):
    model = mdpdsl.compile_file(rover)
    model.save(tmp_path / "m.npz")
    loaded = mdpdsl.load(tmp_path / "m.npz")
    assert loaded.ir is None and loaded.fingerprint() == model.fingerprint()


def test_plan_accepts_a_comment_only_edit_and_refuses_other_parameters(rover, tmp_path, cli):
    r = cli("solve", rover, "--bilevel", "-o", tmp_path / "mission.npz")
    assert r.returncode == 0, r.stderr
    rover.write_text("// a comment\n" + ROVER)
    start = "x=2,y=9,t=5,visited[2]=true"
    r = cli("plan", rover, "--policy", tmp_path / "mission.npz", "--from", start)
    assert r.returncode == 0, r.stderr
    r = cli("plan", rover, "--policy", tmp_path / "mission.npz", "--from", start, "-p", "ROCK=-30")
    assert r.returncode == 1 and "solved for a different model" in r.stderr


def test_a_mission_of_the_older_format_loads_against_its_text(rover, tmp_path):
    mir = mdpdsl.check_file(rover)
    bl = derive(mir)
    bl.solve()
    bl.save(tmp_path / "mission.npz")
    # Rewrite it as format 1 wrote it: a fingerprint of the text and parameters.
    from mdpdsl.bilevel.io import _text_fingerprint

    with np.load(tmp_path / "mission.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta.update(format=1, fingerprint=_text_fingerprint(mir))
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    assert derive(mir).load(tmp_path / "old.npz").plan("x=2,y=9,t=5,visited[2]=true").legs
    rover.write_text("// a comment\n" + ROVER)
    with pytest.raises(MdpdslError) as info:
        derive(mdpdsl.check_file(rover)).load(tmp_path / "old.npz")
    assert "older mdpdsl" in info.value.diagnostics[0].notes[0]


HUGE_PRODUCT = """mdp big
discount 0.9
state a : 0..999999 init 0
state b : 0..999999 init 0
state c : 0..999 init 0
action stay : skip
reward r : 1
"""


def test_reachable_solves_are_sized_by_the_reachable_build(tmp_path, cli):
    f = tmp_path / "big.mdp"
    f.write_text(HUGE_PRODUCT)
    for command in (["solve", f, "--reachable", "--json"], ["simulate", f, "--reachable", "-n", "3", "--max-steps", "4"]):
        r = cli(*command, "--max-memory", "1G")
        assert r.returncode == 0, r.stderr
    r = cli("solve", f, "--max-memory", "1G")
    assert r.returncode == 1 and "error[E601]" in r.stderr
    model = mdpdsl.compile(HUGE_PRODUCT, reachable=True)
    assert model.n_states == 1
    assert estimate_built(model, "vi").bytes < 10_000 < estimate(model.ir, "vi").bytes
