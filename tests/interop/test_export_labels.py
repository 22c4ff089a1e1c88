"""State labels in every export format, and Storm's explicit dialect, without a model checker.

The model's own labels (``label`` declarations, issue 14) are filled by hand here:
:func:`with_labels` sets ``model.labels`` and the IR's label list the way the
compiler will.  Storm reads the files in ``test_storm_roundtrip.py``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from support.ecosystem_helpers import read_prism_explicit, read_storm_explicit, with_labels
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.cli import main
from mdpdsl.interop.export import FORMATS, export
from mdpdsl.interop.labels import state_labels
from mdpdsl.interop.naming import label_names
from mdpdsl.interop.prism_lang import prism_program
from mdpdsl.interop.storm_explicit import export_storm_explicit


@pytest.fixture(scope="module")
def puterman():
    return with_labels(mdpdsl.compile_file(EXAMPLES / "puterman.mdp"))


@pytest.fixture(scope="module")
def drill():
    return mdpdsl.compile_file(EXAMPLES / "rover_measure_drill.mdp", {"N": 5, "T": 8})


def drn_state_labels(path: Path) -> dict[int, list[str]]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("state "):
            parts = line.split()
            out[int(parts[1])] = parts[2:]
    return out


def test_label_names_are_sanitised_and_never_builtin():
    assert label_names(["sampled[crater]", "deadlock", "init", "ok"], reserved=["terminal"]) == [
        "sampled_crater", "deadlock_2", "init_2", "ok"]
    assert label_names(["terminal", "a b"], reserved=["terminal"]) == ["terminal_2", "a_b"]


def test_the_labels_of_a_model_without_terminal_states(puterman):
    labels = state_labels(puterman)
    assert [lab.name for lab in labels] == ["init", "terminal", "low", "at_s2"]
    assert labels[0].states.tolist() == [True, True]
    assert not labels[1].states.any()  # terminal: declared, holds nowhere
    assert labels[3].source == "at[s2]" and labels[3].states.tolist() == [False, True]


def test_prism_and_storm_explicit_declare_every_label(puterman, tmp_path):
    export(puterman, "prism", tmp_path / "p")
    f = read_prism_explicit(tmp_path / "p", "puterman")
    assert f["labels"] == {"init": [0, 1], "deadlock": [], "terminal": [], "low": [0], "at_s2": [1]}
    export(puterman, "storm-explicit", tmp_path / "s", reward_shift=True)
    g = read_storm_explicit(tmp_path / "s", "puterman")
    assert g["labels"] == {"init": [0, 1], "deadlock": [], "terminal": [], "low": [0], "at_s2": [1]}
    man = json.loads((tmp_path / "s" / "puterman.json").read_text())
    assert man["labels"] == {"init": "init", "terminal": "terminal", "low": "low", "at_s2": "at[s2]"}


def test_drn_puts_labels_on_states_and_lists_the_empty_ones(puterman, tmp_path):
    files = export(puterman, "drn", tmp_path / "m.drn")
    path = files["drn"]
    props = files["props"].read_text()
    assert files["props"] == tmp_path / "m.props" and props.splitlines()[-1] == 'R{"reward"}max=? [ Cdiscount=0.95 ]'
    assert "build_choice_labeling = True" in props
    assert drn_state_labels(path) == {0: ["init", "low"], 1: ["init", "at_s2"]}
    text = path.read_text()
    assert "// State labels: init terminal low at_s2 (holding in no state, so absent below: terminal)" in text
    assert "build_choice_labeling = True" in text


def test_prism_language_labels(puterman):
    text = prism_program(puterman)
    assert 'label "terminal" = false;' in text
    assert 'label "low" = (s = 0);' in text and 'label "at_s2" = (s = 1);' in text
    no_nodes = dataclasses.replace(puterman, ir=dataclasses.replace(puterman.ir))
    no_nodes.labels = puterman.labels
    no_nodes.ir.labels = []  # arrays without IR conditions cannot be written as PRISM expressions
    with pytest.raises(mdpdsl.MdpdslError, match="label 'low' has no expression"):
        prism_program(no_nodes)


def test_goal_labels(drill, tmp_path):
    labels = {lab.name: lab for lab in state_labels(drill)}
    assert list(labels) == ["init", "terminal", "goal", "goal_a", "goal_b"]
    drilled = {k: drill.codec.values(np.arange(drill.n_states), f"drilled[{k}]") for k in "ab"}
    assert np.array_equal(labels["goal_a"].states, drilled["a"])
    assert np.array_equal(labels["goal_b"].states, drilled["b"])
    assert np.array_equal(labels["goal"].states, drilled["a"] & drilled["b"])
    assert labels["goal_a"].source == "goal[a]"
    text = prism_program(drill)
    assert 'label "goal_a" = drilled_a;' in text and 'label "goal" = (drilled_a & drilled_b);' in text
    export(drill, "prism", tmp_path)
    f = read_prism_explicit(tmp_path, drill.name)
    assert f["labels"]["goal"] == np.flatnonzero(drilled["a"] & drilled["b"]).tolist()


def test_a_model_loaded_from_npz_keeps_init_and_terminal(drill, tmp_path):
    drill.save(tmp_path / "m.npz")
    names = [lab.name for lab in state_labels(mdpdsl.load(tmp_path / "m.npz"))]
    assert names == ["init", "terminal"]  # goals are evaluated from the IR, which a saved model lacks


def test_storm_explicit_layout(puterman, tmp_path):
    files = export_storm_explicit(puterman, tmp_path, reward_shift=True)
    assert set(files) == {"tra", "lab", "chlab", "trew", "props", "json"}
    tra = (tmp_path / "puterman.tra").read_text().splitlines()
    assert tra == ["mdp", "0 0 0 0.5 a11", "0 0 1 0.5 a11", "0 1 1 1 a12", "1 0 1 1 a21"]
    # Shifted by +1: 5 -> 6, 10 -> 11, -1 -> 0 (dropped).
    assert (tmp_path / "puterman.trew").read_text().splitlines() == ["0 0 0 6", "0 0 1 6", "0 1 1 11"]
    assert (tmp_path / "puterman.chlab").read_text().splitlines() == [
        "#DECLARATION", "a11 a12 a21", "#END", "0 0 a11", "0 1 a12", "1 0 a21"]
    props = (tmp_path / "puterman.props").read_text()
    assert props.splitlines()[-1] == "Rmax=? [ Cdiscount=0.95 ]"
    assert "Storm's values = mdpdsl's + 20 (= 1 / (1 - 0.95))" in props
    man = json.loads((tmp_path / "puterman.json").read_text())
    assert man["reward_shift"] == 1 and man["value_offset"] == pytest.approx(20)


def test_storm_explicit_refuses_negative_rewards_without_a_shift(puterman, tmp_path):
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        export_storm_explicit(puterman, tmp_path / "x")
    d = exc.value.diagnostics[0]
    assert d.code == "E801" and "non-negative rewards" in d.message and "--format drn" in d.hint
    assert not (tmp_path / "x").exists()
    undiscounted = mdpdsl.compile_file(EXAMPLES / "puterman.mdp")
    undiscounted.discount = 1.0
    with pytest.raises(mdpdsl.MdpdslError, match="discount below 1"):
        export_storm_explicit(undiscounted, tmp_path / "y", reward_shift=True)


def test_storm_explicit_terminal_states_and_state_rewards(tmp_path):
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp", {"N": 4, "T": 6})  # reward depends on the state only
    export_storm_explicit(m, tmp_path, rewards="state", reward_shift=True)
    f = read_storm_explicit(tmp_path, m.name)
    assert f["labels"]["terminal"] == np.flatnonzero(m.terminal).tolist()
    offset = -min(float(m.R[m.mask].min()), 0.0)
    # Terminal states earn the offset too (their self-loop), so every value moves by offset / (1 - γ).
    expect = np.where(m.mask.any(axis=1), np.where(m.mask, m.R, -np.inf).max(axis=1), 0.0) + offset
    assert np.allclose(f["srew"], expect)
    assert not (tmp_path / f"{m.name}.trew").exists()
    term = np.flatnonzero(m.terminal)
    assert {f["choice_labels"][(int(s), 0)] for s in term} == {"terminal"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_export_creates_the_directory_of_a_file_target(fmt, puterman, tmp_path, capsys):
    target = {"drn": "newdir/X.drn", "prism-lang": "newdir/X.prism"}.get(fmt, "newdir")
    args = ["export", str(EXAMPLES / "puterman.mdp"), "-f", fmt] + (["--reward-shift"] if fmt == "storm-explicit" else [])
    assert main(args + ["-o", str(tmp_path / target)]) == 0
    assert (tmp_path / "newdir").is_dir() and any((tmp_path / "newdir").iterdir())
    # Only one missing level is created (a typo in a parent stays an error).
    assert main(args + ["-o", str(tmp_path / "no" / "such" / "X.drn")]) == 1
    assert "E803" in capsys.readouterr().err


def test_cli_options_that_do_not_apply(tmp_path, capsys):
    model = str(EXAMPLES / "puterman.mdp")
    assert main(["export", model, "-f", "drn", "--reward-shift", "-o", str(tmp_path / "a.drn")]) == 1
    assert "--reward-shift does not apply to --format drn (only to --format storm-explicit)" in capsys.readouterr().err
    assert main(["export", model, "-f", "storm-explicit", "-o", str(tmp_path / "s")]) == 1
    assert "E801" in capsys.readouterr().err


def test_declared_labels_survive_npz_and_an_older_file_has_none(tmp_path):
    """A saved model keeps its ``label`` declarations; an ``.npz`` from before labels existed loads with none."""
    gambler = mdpdsl.compile_file(EXAMPLES / "gambler.mdp")
    gambler.save(tmp_path / "g.npz")
    loaded = mdpdsl.load(tmp_path / "g.npz")
    assert list(loaded.labels) == ["won"] and (loaded.labels["won"] == gambler.labels["won"]).all()
    assert [lab.name for lab in state_labels(loaded)] == ["init", "terminal", "won"]
    with np.load(tmp_path / "g.npz") as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("label_")}
    meta = json.loads(bytes(arrays["meta"]).decode())
    del meta["labels"]
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez_compressed(tmp_path / "old.npz", **arrays)
    old = mdpdsl.load(tmp_path / "old.npz")
    assert old.labels == {}
    assert [lab.name for lab in state_labels(old)] == ["init", "terminal"]
