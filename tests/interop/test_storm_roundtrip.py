"""Round trips through Storm (stormpy): Storm's discounted optimum must equal ours.

Property checked (documented in :mod:`mdpdsl.export`)::

    R{"reward"}max=? [ Cdiscount=γ ]

i.e. max over policies of E[Σ_k γ^k R(s_k, a_k)], with Storm's min-max solver
precision set to 1e-12.  Our side is mdpdsl's own solver (``backward`` with a
clock, ``pi`` without), itself checked against the independent backward
induction / value iteration of ``ecosystem_helpers.optimal_values``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from support.paths import EXAMPLES

stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (pip install 'mdpdsl[storm]')")

from support.ecosystem_helpers import (  # noqa: E402
    optimal_values,
    storm_model_from_prism_explicit,
    storm_state_indices,
    storm_values,
    with_labels,
)

import mdpdsl  # noqa: E402
from mdpdsl.export import export, storm_property  # noqa: E402

TOL = 1e-6

INSTANCES = {
    "exp1": ("rover_visit.mdp", {}),
    "exp2": ("rover_measure.mdp", {}),
    "case013": ("rover_visit.mdp", {"N": 30, "T": 60}),
}

# A stochastic model with guards, enums, tables, families selected by a
# state-dependent index, builtins and 'action' in a reward, and no clock
# (so both sides run value iteration on a cyclic model).
CYCLIC = """
mdp cyc
discount 0.9
param N = 4
set modes = {idle, busy, broken}
set slots = 0..2
const cost[modes] = {idle: 0.5, busy: 2, broken: -3}
const bonus[slots, modes] = [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
state m : modes init {idle}
state k : 0..2 init 0..1
state c : -2..N
state f[s in slots] : 0..3 init 0
action work when m != broken : 0.7 : m' = busy, c' = min(c + 1, N), k' = (k + 1) % 3
                             | 0.3 : m' = broken, c' = max(c - 1, -2)
action fix when m == broken : m' = idle, c' = max(c - 2, -2), (for s in slots: f[s]' = min(f[s] + 1, 3))
action wait : k' = (k + 2) % 3, c' = max(min(c + 1, N), -2)
reward gain : cost[m] + bonus[k, m] / 4 when c >= 0
reward odd : floor(abs(c) / 2) + round(c / 4) + sqrt(c + 2) + ceil(c / 3) + c % 3 + 2 ^ k when k != 2 on wait
reward mode : if action == work then 1 else -1 when m == idle
reward sel : f[k] * 0.25
"""

# Stochastic durations with a clock and terminal states that are not a clock layer.
DRILL = """
mdp drill
discount 0.95
param N = 5
param T = 12
set targets = {a, b}
const tx[targets] = {a: 4, b: 2}
const ty[targets] = {a: 1, b: 4}
const value[targets] = {a: 50, b: 30}
state x : 1..N init 1..N
state y : 1..N init 1
state t : 1..T+1 clock init 1
state drilled[k in targets] : bool init false
formula at(k) = x == tx[k] and y == ty[k]
action up    : y' = min(y + 1, N), t' = t + 1
action down  : y' = max(y - 1, 1), t' = t + 1
action left  : x' = max(x - 1, 1), t' = t + 1
action right : x' = min(x + 1, N), t' = t + 1
action drill when exists k in targets: at(k) and not drilled[k] :
      1/2 : (for k in targets: drilled[k]' = drilled[k] or at(k)), t' = min(t + 1, T + 1)
    | 1/2 : (for k in targets: drilled[k]' = drilled[k] or at(k)), t' = min(t + 2, T + 1)
reward drilling[k in targets] : value[k] when at(k) and not drilled[k] on drill
reward rocks : -20 when (x, y) in {(3,3), (3,2)}
reward step : -1
terminal when t == T + 1 or (x == N and y == N)
"""


_cache: dict = {}

#: Parameters that make a shipped example small enough for every Storm check.
EXAMPLE_PARAMS = {"rover_targets": {"N": 6, "TARGETS": 3}}
EXAMPLE_NAMES = sorted(p.stem for p in EXAMPLES.glob("*.mdp"))


def instance(name):
    if name not in _cache:
        if name == "cyclic":
            m = mdpdsl.compile(CYCLIC)
        elif name == "drill":
            m = mdpdsl.compile(DRILL)
        elif name in INSTANCES:
            file, params = INSTANCES[name]
            m = mdpdsl.compile_file(EXAMPLES / file, params)
        else:  # a shipped example with its own parameters (small enough for these tests)
            m = mdpdsl.compile_file(EXAMPLES / f"{name}.mdp", EXAMPLE_PARAMS.get(name, {}))
        from mdpdsl.solvers import solve

        ours = solve(m, "backward" if m.layers is not None else "pi").values
        independent = optimal_values(m)
        assert np.max(np.abs(ours - independent)) <= 1e-9
        _cache[name] = (m, ours)
    return _cache[name]


def param_instances(names):
    return [pytest.param(n, marks=pytest.mark.slow) if n == "case013" else n for n in names]


def check_equal(model, V_ours, V_storm, storm_index=None):
    ours = V_ours if storm_index is None else V_ours[storm_index]
    diff = float(np.max(np.abs(V_storm - ours)))
    assert diff <= TOL, f"max |Storm - ours| = {diff:g}"
    return diff


@pytest.mark.parametrize("name", param_instances(["exp1", "exp2", "case013", "cyclic", "drill"]))
def test_drn_round_trip(name, tmp_path):
    model, V = instance(name)
    files = export(model, "drn", tmp_path)
    sm = stormpy.build_model_from_drn(str(files["drn"]))
    assert sm.nr_states == model.n_states
    assert sm.nr_choices == int(model.mask.sum() + model.terminal.sum())
    assert set(sm.initial_states) == set(model.init_index.tolist())
    if model.terminal.any():  # DRN declares a label by using it
        assert set(sm.labeling.get_states("terminal")) == set(np.flatnonzero(model.terminal).tolist())
    W = storm_values(sm, storm_property(model))
    check_equal(model, V, W)
    # The expected optimum from the (uniform) initial distribution.
    assert abs(W[model.init_index].mean() - float(model.initial @ V)) <= TOL


@pytest.mark.parametrize("name", ["exp1", "exp2", "cyclic", "drill"])
def test_prism_explicit_round_trip(name, tmp_path):
    model, V = instance(name)
    export(model, "prism", tmp_path)
    sm = storm_model_from_prism_explicit(tmp_path, model.name)
    assert sm.nr_states == model.n_states
    assert set(sm.initial_states) == set(model.init_index.tolist())
    W = storm_values(sm, storm_property(model))
    check_equal(model, V, W)


def test_prism_explicit_state_rewards_round_trip(tmp_path):
    model, V = instance("exp1")  # rover_visit's reward does not depend on the action
    files = export(model, "prism", tmp_path, rewards="state")
    assert "srew" in files and "trew" not in files
    sm = storm_model_from_prism_explicit(tmp_path, model.name)
    check_equal(model, V, storm_values(sm, storm_property(model)))


@pytest.mark.parametrize("name", ["exp1", "exp2", "cyclic", "drill"])
def test_prism_language_round_trip(name, tmp_path):
    model, V = instance(name)
    files = export(model, "prism-lang", tmp_path)
    program = stormpy.parse_prism_program(str(files["prism"]))
    opts = stormpy.BuilderOptions()
    opts.set_build_state_valuations()
    opts.set_build_all_reward_models()
    opts.set_build_all_labels()
    sm = stormpy.build_model(program, options=opts)
    idx = storm_state_indices(sm, model)
    assert len(set(idx.tolist())) == sm.nr_states
    # Storm builds the reachable part; its initial states are our initial support.
    assert set(idx[list(sm.initial_states)].tolist()) == set(model.init_index.tolist())
    assert np.all(model.terminal[idx[list(sm.labeling.get_states("terminal"))]])
    W = storm_values(sm, storm_property(model))
    check_equal(model, V, W, idx)
    # Every per-term structure is there and they add up to the total on every choice.
    total = np.asarray(sm.get_reward_model("reward").state_action_rewards)
    parts = [np.asarray(sm.get_reward_model(n).state_action_rewards) for n in sm.reward_models if n != "reward"]
    assert len(parts) == len(model.reward_parts)
    assert np.allclose(sum(parts), total)


def test_drn_reward_models_add_up(tmp_path):
    model, _ = instance("exp2")
    sm = stormpy.build_model_from_drn(str(export(model, "drn", tmp_path)["drn"]))
    names = [n for n in sm.reward_models if n != "reward"]
    assert sorted(names) == sorted(["drill_1", "drill_2", "measuring_1", "measuring_2", "hazard"])
    total = np.asarray(sm.get_reward_model("reward").state_action_rewards)
    assert np.allclose(sum(np.asarray(sm.get_reward_model(n).state_action_rewards) for n in names), total)


def test_round_trip_detects_a_wrong_reward(tmp_path):
    """Negative control: a model whose reward differs in one state-action pair gives a different optimum."""
    model, V = instance("exp1")
    s = int(model.init_index[0])
    R = model.R.copy()
    R[s, np.flatnonzero(model.mask[s])] += 1.0
    bad = dataclasses.replace(model, R=R)
    W = storm_values(stormpy.build_model_from_drn(str(export(bad, "drn", tmp_path)["drn"])), storm_property(bad))
    assert abs(W[s] - V[s] - 1.0) < TOL
    assert np.max(np.abs(W - V)) > 0.5


def storm_explicit_model(files):
    kinds = {"trew": "transition_rewards", "srew": "state_rewards"}
    rewards = {kinds[k]: str(v) for k, v in files.items() if k in kinds}
    return stormpy.build_model_from_explicit(str(files["tra"]), str(files["lab"]), choice_labeling=str(files["chlab"]),
                                             **rewards)


@pytest.mark.parametrize("name", ["puterman", "slippery_grid", "rover_measure", "forest"])
def test_storm_explicit_round_trip(name, tmp_path):
    """Storm's own explicit parser reads the storm-explicit files and agrees with ``mdpdsl solve``."""
    model, V = instance(name)
    files = export(model, "storm-explicit", tmp_path, reward_shift=True)
    manifest = json.loads(files["json"].read_text())
    sm = storm_explicit_model(files)
    assert sm.nr_states == model.n_states
    assert sm.nr_choices == int(model.mask.sum() + model.terminal.sum())
    assert set(sm.initial_states) == set(model.init_index.tolist())
    assert sm.has_choice_labeling()
    prop = files["props"].read_text().splitlines()[-1]
    W = storm_values(sm, prop)
    offset = manifest["value_offset"]
    assert (offset > 0) == bool((model.R[model.mask] < 0).any())  # forest's rewards are all >= 0: no shift
    check_equal(model, V, W - offset)


def test_storm_explicit_state_rewards_round_trip(tmp_path):
    model, V = instance("exp1")  # rover_visit's reward does not depend on the action
    files = export(model, "storm-explicit", tmp_path, rewards="state", reward_shift=True)
    assert "srew" in files and "trew" not in files
    sm = storm_explicit_model(files)
    W = storm_values(sm, files["props"].read_text().splitlines()[-1])
    check_equal(model, V, W - json.loads(files["json"].read_text())["value_offset"])


def storm_builds(model, tmp_path):
    """The model as Storm builds it from each format: ``{format: (storm model, our index of each Storm state)}``."""
    identity = np.arange(model.n_states)
    out = {}
    files = export(model, "storm-explicit", tmp_path / "se", reward_shift=True)
    out["storm-explicit"] = (storm_explicit_model(files), identity)
    options = stormpy.io.DirectEncodingParserOptions()
    options.build_choice_labeling = True
    out["drn"] = (stormpy.build_model_from_drn(str(export(model, "drn", tmp_path / "m.drn")["drn"]), options=options),
                  identity)
    program = stormpy.parse_prism_program(str(export(model, "prism-lang", tmp_path / "m.prism")["prism"]))
    opts = stormpy.BuilderOptions()
    opts.set_build_state_valuations()
    opts.set_build_all_labels()
    sm = stormpy.build_model(program, options=opts)
    out["prism-lang"] = (sm, storm_state_indices(sm, model))
    return out


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_labels_answer_properties_in_every_format(name, tmp_path):
    """``Pmax=? [F "terminal"]`` and a user label, on every example, from every format Storm reads."""
    model, _ = instance(name)
    model = with_labels(model)
    member = next(n for n in model.labels if n.startswith("at["))
    member_label = member.replace("[", "_").rstrip("]")
    reach = {}
    for fmt, (sm, idx) in storm_builds(model, tmp_path).items():
        labels = sm.labeling.get_labels()
        for ours, theirs in [("low", "low"), (member, member_label)]:
            got = sorted(idx[list(sm.labeling.get_states(theirs))].tolist())
            assert got == np.flatnonzero(model.labels[ours] & np.isin(np.arange(model.n_states), idx)).tolist(), fmt
        if fmt == "drn" and not model.terminal.any():
            # DRN declares a label only by putting it on a state (documented): no terminal state, no label.
            assert "terminal" not in labels
            continue
        assert "terminal" in labels
        W = storm_values(sm, 'Pmax=? [F "terminal"]')
        assert np.all(W[model.terminal[idx]] == 1.0)
        if not model.terminal.any():
            assert np.all(W == 0)
        reach[fmt] = dict(zip(idx.tolist(), W.tolist(), strict=True))
        assert storm_values(sm, 'Pmax=? [F "low"]').max() == 1.0
    # The formats agree (Storm builds only the reachable part of the PRISM language: compare there).
    for fmt, values in reach.items():
        assert all(abs(values[s] - reach["storm-explicit"][s]) < TOL for s in values), fmt


def test_drn_choice_labels_need_the_parser_option(tmp_path):
    model, _ = instance("cyclic")
    path = str(export(model, "drn", tmp_path / "m.drn")["drn"])
    assert not stormpy.build_model_from_drn(path).has_choice_labeling()
    options = stormpy.io.DirectEncodingParserOptions()
    options.build_choice_labeling = True
    sm = stormpy.build_model_from_drn(path, options=options)
    assert sm.has_choice_labeling()
    assert set(sm.choice_labeling.get_labels()) == {"work", "fix", "wait"}
