"""Options and API arguments are checked, and messages fit where they are read (issue 15, part b).

- command-line values out of range are usage errors (exit 2), worded with the flag;
- options that only matter with another one are refused without it, not silently ignored;
- repeated ``-p`` parameters and state components, and empty states, are refused;
- the Python API checks its arguments too, and words its errors for Python (``params['N']=...``, ``seed``),
  not as command-line flags;
- ``data_root=`` / ``--data-root`` confine the data files of untrusted models.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from support.inprocess import run
from support.paths import ROOT
from support.texts import FOREST

import mdpdsl
from mdpdsl.errors import MdpdslError
from mdpdsl.parallel.executors import make_executor
from mdpdsl.parallel.study import study
from mdpdsl.simulate import simulate
from mdpdsl.solvers import solve

EXAMPLES = ROOT / "examples"
ROVER = EXAMPLES / "rover_visit.mdp"





def diagnostic(result, code: str) -> str:
    rc, _, err = result
    assert rc == 1 and f"error[{code}]" in err, (rc, err)
    assert "internal error" not in err and "Traceback" not in err, err
    return err


@pytest.fixture
def forest(tmp_path, monkeypatch):
    (tmp_path / "forest.mdp").write_text(FOREST)
    monkeypatch.chdir(tmp_path)
    return tmp_path / "forest.mdp"


@pytest.fixture(scope="module")
def model():
    return mdpdsl.compile(FOREST)


# ---------------------------------------------------------------- values out of range: usage errors


@pytest.mark.parametrize("argv, says", [
    (("solve", "{m}", "--tol", "-1"), "argument --tol: a tolerance is a finite number > 0, not '-1'"),
    (("solve", "{m}", "--tol", "nan"), "argument --tol: a tolerance is a finite number > 0"),
    (("solve", "{m}", "--tol", "inf"), "argument --tol: a tolerance is a finite number > 0"),
    (("solve", "{m}", "--tol", "0"), "argument --tol"),
    (("solve", "{m}", "--max-iter", "-1"), "argument --max-iter: must be at least 1, not -1"),
    (("solve", "{m}", "--max-iter", "0"), "argument --max-iter: must be at least 1"),
    (("solve", "{m}", "--seed", "-1"), "argument --seed: a seed is a whole number >= 0"),
    (("solve", "{m}", "--max-states", "0"), "argument --max-states: must be a positive whole number"),
    (("solve", "{m}", "--max-states", "-5"), "argument --max-states"),
    (("solve", "{m}", "--max-states", "2.5"), "argument --max-states"),
    (("solve", "{m}", "--max-memory", "0"), "argument --max-memory: must be a positive memory size"),
    (("solve", "{m}", "--max-memory", "-1G"), "argument --max-memory"),
    (("simulate", "{m}", "--seed", "-1"), "argument --seed"),
    (("simulate", "{m}", "-n", "0"), "argument -n: must be at least 1"),
    (("simulate", "{m}", "--max-steps", "-1"), "argument --max-steps: must be at least 1"),
    (("simulate", "{m}", "--tol", "nan"), "argument --tol"),
    (("render", str(ROVER), "--from", "x=1,y=1", "--seed", "-1", "-o", "r.png"), "argument --seed"),
    (("study", "{m}", "--vary", "S=3,4", "--workers", "-2", "--executor", "processes"), "argument --workers"),
    (("study", "{m}", "--vary", "S=3,4", "--tol", "-1"), "argument --tol"),
    (("check", "{m}", "--max-states", "0"), "argument --max-states"),
    (("experiment", "tradeoff", "{m}", "-o", "d", "--sims", "0"), "argument --sims"),
])
def test_values_out_of_range_are_usage_errors(forest, argv, says):
    rc, out, err = run(*(a.replace("{m}", str(forest)) for a in argv))
    assert rc == 2 and says in err, err
    assert out == "" and "Traceback" not in err


def test_no_limit_is_spelled_the_same_for_states_and_memory(forest):
    for option in ("--max-states", "--max-memory"):
        for word in ("none", "inf", "unlimited"):
            rc, out, err = run("solve", forest, option, word, "--json")
            assert rc == 0, (option, word, err)
            assert json.loads(out)["states"] == 3


def test_the_memory_limit_hint_fits_the_model(forest):
    err = diagnostic(run("solve", ROVER, "--max-memory", "1K"), "E601")
    assert "fewer targets" in err and "a smaller grid" in err, err
    err = diagnostic(run("solve", forest, "--max-memory", "1K", "-p", "S=1000"), "E601")
    assert "targets" not in err and "grid" not in err and "fewer states" in err, err
    (forest.parent / "plain.mdp").write_text("mdp plain\ndiscount 0.9\nstate k : 1..5000 init 1\n"
                                             "action up : k' = min(k + 1, 5000)\nreward r : 1 when k == 5000\n")
    err = diagnostic(run("solve", forest.parent / "plain.mdp", "--max-memory", "1K"), "E601")
    assert "a model with fewer states" in err and "(-p)" not in err, err


# ---------------------------------------------------------------- options that need another option


@pytest.mark.parametrize("argv, option", [
    (("solve", "{m}", "--fidelity", "optimistic"), "--fidelity"),
    (("solve", "{m}", "--executor", "processes"), "--executor"),
    (("solve", "{m}", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"), "--executor"),
    (("compile", "{m}", "--fidelity", "exact"), "--fidelity"),
    (("compile", "{m}", "--graph", "g.png"), "--graph"),
    (("compile", "{m}", "--executor", "threads"), "--executor"),
    (("simulate", "{m}", "--fidelity", "declared"), "--fidelity"),
    (("render", str(ROVER), "--from", "x=1,y=1", "--fidelity", "exact", "-o", "r.png"), "--fidelity"),
])
def test_bilevel_options_without_bilevel_are_refused(forest, argv, option):
    err = diagnostic(run(*(a.replace("{m}", str(forest)) for a in argv)), "E804")
    assert f"{option} only applies with --bilevel" in err and f"drop {option}" in err


def test_bilevel_options_with_bilevel_are_taken(forest):
    rc, out, err = run("solve", ROVER, "-p", "N=4", "--bilevel", "--fidelity", "exact", "--executor", "threads", "--json")
    assert rc == 0, err
    assert json.loads(out)["fidelity"] == "exact"


def test_scheduler_without_dask_keeps_its_command_line_wording(forest):
    err = diagnostic(run("study", forest, "--vary", "S=3,4", "--scheduler", "tcp://127.0.0.1:9"), "E804")
    assert "--scheduler only applies to --executor dask (not 'local')" in err


def test_actions_dir_needs_the_streamed_backward_solve(forest):
    err = diagnostic(run("solve", forest, "--actions-dir", "acts"), "E804")
    assert "the model has no clock" in err
    err = diagnostic(run("solve", forest, "--backend", "vi", "--actions-dir", "acts"), "E804")
    assert "the model has no clock" in err
    err = diagnostic(run("solve", ROVER, "-p", "N=4", "--backend", "vi", "--actions-dir", "acts"), "E804")
    assert "'vi' does not stream clock layers" in err
    err = diagnostic(run("solve", ROVER, "-p", "N=4", "--reachable", "--actions-dir", "acts"), "E804")
    assert "--reachable builds the model in memory" in err
    assert not (forest.parent / "acts").exists()


# ---------------------------------------------------------------- repeated and empty values


def test_a_parameter_given_twice_is_refused(forest):
    err = diagnostic(run("solve", forest, "-p", "S=3", "-p", "S=4"), "E804")
    assert "-p S is given twice (S=3 and S=4)" in err
    err = diagnostic(run("study", forest, "--vary", "p=0.1,0.2", "-p", "S=3", "-p", "S=4"), "E804")
    assert "given twice" in err


@pytest.mark.parametrize("at, says", [
    ("age=1,age=2", "'age' is given twice (age=1 and age=2)"),
    ("age=1, age =2", "'age' is given twice"),
    ("", "the state is empty"),
    (" , ", "the state is empty"),
])
def test_states_with_repeated_or_no_components_are_refused(forest, at, says):
    err = diagnostic(run("solve", forest, "--at", at), "E802")
    assert says in err, err


def test_empty_states_are_refused_everywhere(forest, model):
    err = diagnostic(run("plan", ROVER, "--policy", "nowhere.npz", "--from", ""), "E803")  # the mission first
    assert "no such file" in err
    err = diagnostic(run("render", ROVER, "-p", "N=4", "--from", "", "-o", "r.png"), "E802")
    assert "the state is empty" in err
    with pytest.raises(MdpdslError, match="the state is empty"):
        model.state_index("")
    with pytest.raises(MdpdslError, match="given twice"):
        model.state_index("age=0,age=1")


# ---------------------------------------------------------------- the Python API


@pytest.mark.parametrize("index, says", [
    (-1, "state index -1 is out of range: this model's states are 0..2"),
    (3, "state index 3 is out of range"),
    (1.5, "a state index is a whole number, not 1.5"),
    (True, "a state index is a whole number, not True"),
    (np.int64(-2), "state index -2 is out of range"),
    ("0", "a state index is a whole number, not '0'"),
])
def test_state_indices_are_checked(model, index, says):
    with pytest.raises(MdpdslError) as exc:
        model.state(index)
    assert exc.value.diagnostics[0].code == "E802" and says in exc.value.diagnostics[0].message


def test_state_indices_are_checked_by_policies_and_codecs(model):
    assert model.state(np.int64(2)) == {"age": 2} and model.state(0) == {"age": 0}
    policy = solve(model, "vi")
    with pytest.raises(MdpdslError, match="out of range"):
        policy.value(-1)
    with pytest.raises(MdpdslError, match="out of range"):
        policy.action(3)
    with pytest.raises(MdpdslError, match="out of range"):
        model.codec.states([0, 3])
    with pytest.raises(MdpdslError, match="whole numbers"):
        model.codec.states([0.5])
    assert model.codec.states([2, 0]) == [{"age": 2}, {"age": 0}]


@pytest.mark.parametrize("params", [["S=4"], [("S", 4)], ("S", 4), "S=4", 4])
@pytest.mark.parametrize("entry", ["compile", "check", "compile_file", "check_file"])
def test_params_must_be_a_mapping(tmp_path, params, entry):
    path = tmp_path / "forest.mdp"
    path.write_text(FOREST)
    fn = getattr(mdpdsl, entry)
    with pytest.raises(MdpdslError) as exc:
        fn(path, params) if entry.endswith("_file") else fn(FOREST, params=params)
    d = exc.value.diagnostics[0]
    assert d.code == "E804" and "params must be a mapping of parameter names to values" in d.message
    assert d.hint == "for example params={'N': 50, 'T': 8}"


def test_parameter_names_must_be_strings():
    with pytest.raises(MdpdslError, match="parameter names must be strings, not 1"):
        mdpdsl.compile(FOREST, params={1: 4})


def test_api_errors_are_worded_for_the_api(forest):
    with pytest.raises(MdpdslError) as exc:
        mdpdsl.compile(FOREST, params={"S": "ten", "Q": 1})
    messages = [d.message for d in exc.value.diagnostics]
    assert "params['S']='ten': 'ten' is not a valid int value for parameter 'S'" in messages
    assert "unknown parameter 'Q' (params['Q']=1)" in messages
    assert not any("-p" in m for m in messages)
    # The command line keeps its own wording.
    err = diagnostic(run("check", forest, "-p", "S=ten"), "E501")
    assert "-p S=ten: 'ten' is not a valid int value" in err


def test_simulate_checks_its_arguments(model):
    policy = solve(model, "vi")
    for kwargs, says in (({"seed": -1}, "seed must be a whole number >= 0, not -1"),
                         ({"n": 0}, "n must be a whole number >= 1, not 0"),
                         ({"n": 2.5}, "n must be a whole number >= 1, not 2.5"),
                         ({"max_steps": 0}, "max_steps must be a whole number >= 1, not 0"),
                         ({"max_steps": -1}, "max_steps must be")):
        with pytest.raises(MdpdslError) as exc:
            simulate(model, policy, **kwargs)
        d = exc.value.diagnostics[0]
        assert d.code == "E804" and says in d.message and "--" not in d.message, d.message
    assert simulate(model, policy, n=3, seed=2**70).n == 3  # numpy takes any seed >= 0


def test_solve_checks_its_arguments(model):
    for kwargs, says in (({"tol": -1.0}, "tol must be a finite number > 0, not -1.0"),
                         ({"tol": float("nan")}, "tol must be a finite number > 0"),
                         ({"tol": float("inf")}, "tol must be a finite number > 0"),
                         ({"tol": "small"}, "tol must be"),
                         ({"max_iter": 0}, "max_iter must be a whole number >= 1, not 0"),
                         ({"max_iter": 1.5}, "max_iter must be"),
                         ({"seed": -3}, "seed must be a whole number >= 0, not -3")):
        with pytest.raises(MdpdslError) as exc:
            solve(model, "vi", **kwargs)
        d = exc.value.diagnostics[0]
        assert d.code == "E804" and says in d.message and "--" not in d.message, d.message
    assert solve(model, "vi", tol=1e-6, max_iter=np.int64(10_000), seed=np.int64(0)).converged


def test_executors_check_their_arguments():
    for workers in (0, -2, 1.5, True):
        with pytest.raises(MdpdslError) as exc:
            make_executor("processes", workers=workers)
        d = exc.value.diagnostics[0]
        assert d.code == "E804" and "workers must be a whole number >= 1" in d.message, d.message
    with pytest.raises(MdpdslError) as exc:
        make_executor("threads", scheduler="tcp://127.0.0.1:9")
    assert "--" not in exc.value.diagnostics[0].message
    with pytest.raises(MdpdslError) as exc:
        study(EXAMPLES / "forest.mdp", {"S": [3]}, params={"S": 4})
    assert exc.value.diagnostics[0].message == "parameter S is both fixed (params) and varied (vary)"


# ---------------------------------------------------------------- data files of untrusted models


LOADS = """\
mdp loads
discount 0.9
param K = 1
const W[1..3] = load "{path}"
state k : 1..3 init 1
action stay : k' = k
reward r : W[k]
"""


@pytest.fixture
def tree(tmp_path):
    """``root/`` with a model directory and a data file, ``outside.csv`` beside it, and a link from inside to it."""
    root = tmp_path / "root"
    (root / "models").mkdir(parents=True)
    (root / "data.csv").write_text("1\n2\n3\n")
    (tmp_path / "outside.csv").write_text("7\n8\n9\n")
    (root / "models" / "link.csv").symlink_to(tmp_path / "outside.csv")
    return tmp_path


@pytest.mark.parametrize("path, inside", [
    ("../data.csv", True),
    ("../../outside.csv", False),
    ("{abs_outside}", False),
    ("link.csv", False),  # a symbolic link inside the root to a file outside it
    ("../models/../../outside.csv", False),
])
def test_a_data_root_confines_data_files(tree, path, inside):
    text = LOADS.replace("{path}", path.replace("{abs_outside}", str(tree / "outside.csv")))
    base = tree / "root" / "models"
    assert mdpdsl.check(text, base_dir=base).tables  # without a root: anything the user can read
    if inside:
        assert mdpdsl.compile(text, base_dir=base, data_root=tree / "root").n_states == 3
        return
    with pytest.raises(MdpdslError) as exc:
        mdpdsl.compile(text, base_dir=base, data_root=str(tree / "root"))
    d = exc.value.diagnostics[0]
    assert d.code == "E806" and "data file outside the data root" in d.message and d.span is not None
    assert mdpdsl.check(text, base_dir=base, data_root=[tree / "root", tree]).tables  # several roots


def test_a_missing_file_outside_the_root_is_not_probed(tree):
    # Outside the root, whether a file exists is not revealed: the root is checked first.
    text = LOADS.replace("{path}", "../../secret-that-does-not-exist.csv")
    with pytest.raises(MdpdslError) as exc:
        mdpdsl.check(text, base_dir=tree / "root" / "models", data_root=tree / "root")
    assert [d.code for d in exc.value.diagnostics] == ["E806"]


def test_study_with_a_data_root(tree, monkeypatch):
    model = tree / "root" / "models" / "loads.mdp"
    model.write_text(LOADS.replace("{path}", "../data.csv"))
    rows = study(model, {"K": [1, 2]}, data_root=tree / "root", backend="vi")
    assert [r["params"]["K"] for r in rows] == [1, 2]
    with pytest.raises(MdpdslError) as exc:
        study(model, {"K": [1, 2]}, data_root=tree / "root" / "models", backend="vi")
    assert exc.value.diagnostics[0].code == "E806"
    monkeypatch.chdir(tree)
    err = diagnostic(run("study", model, "--vary", "K=1,2", "--data-root", "root/models"), "E806")
    assert "../data.csv" in err
    rc, out, err = run("study", model, "--vary", "K=1,2", "--data-root", "root", "--json")
    assert rc == 0, err
    err = diagnostic(run("study", model, "--vary", "K=1", "--data-root", "nowhere"), "E803")
    assert "--data-root nowhere: no such directory" in err


def test_study_checks_the_data_files_of_every_point(tree):
    # The path depends on the varied parameter: each point's file is checked before it is read.
    (tree / "root" / "models" / "w1.csv").write_text("1\n2\n3\n")
    model = tree / "root" / "models" / "loads.mdp"
    model.write_text(LOADS.replace("{path}", "w{K}.csv"))
    (tree / "root" / "models" / "w2.csv").symlink_to(tree / "outside.csv")
    assert len(study(model, {"K": [1, 2]}, backend="vi")) == 2  # no root: both points run
    with pytest.raises(MdpdslError) as exc:
        study(model, {"K": [1, 2]}, data_root=tree / "root", backend="vi")
    assert exc.value.diagnostics[0].code == "E806" and "w2.csv" in exc.value.diagnostics[0].message


def test_the_language_server_confines_data_files(tree):
    pytest.importorskip("pygls", reason="pygls is not installed (pip install 'mdpdsl[lsp]')")
    from mdpdsl.interop.lsp import analyse

    text = LOADS.replace("{path}", "../../outside.csv")
    base = str(tree / "root" / "models")
    assert analyse(text, "m.mdp", base).diagnostics == []
    (d,) = analyse(text, "m.mdp", base, data_root=str(tree / "root")).diagnostics
    assert d.code == "E806"


def test_lsp_data_root_end_to_end(tree):
    pytest.importorskip("pygls", reason="pygls is not installed (pip install 'mdpdsl[lsp]')")
    doc = tree / "root" / "models" / "m.mdp"
    text = LOADS.replace("{path}", "../../outside.csv")
    doc.write_text(text)
    from support.lsp_client import Client

    c = Client("--data-root", str(tree / "root"))
    try:
        c.request("initialize", {"processId": os.getpid(), "rootUri": tree.as_uri(), "capabilities": {}}, timeout=60)
        c.notify("initialized", {})
        c.notify("textDocument/didOpen",
                 {"textDocument": {"uri": doc.as_uri(), "languageId": "mdp", "version": 1, "text": text}})
        (diag,) = c.diagnostics(doc.as_uri(), timeout=60)
        assert diag["code"] == "E806"
        assert diag["message"].startswith("data file outside the data root: ../../outside.csv"), diag["message"]
    finally:
        c.close()
