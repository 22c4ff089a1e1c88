"""examples/site_survey.mdp: sets from CSV, a subset-indexed table, an element-valued table, a
mapping with ``else`` and a string parameter choosing the data -- its matrices rebuilt by hand here
from the data files' numbers, and its labels answered by Storm from the DRN export."""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.interop.export import export

SURVEY = os.path.join(EXAMPLES, "site_survey.mdp")

# The data of examples/data/survey4_*.csv, copied by hand.
SITES = ["base", "crater", "delta", "ridge"]
DIST = [[0, 5, 6, 5], [5, 0, 5, 3], [6, 5, 0, 8], [5, 3, 8, 0]]
VALUE = {"crater": 30, "delta": 50}
TARGETS = {"rock": "crater", "fan": "delta"}
ABORT = 0.1


def _hand_model():
    """``(P[a] as dict, R, mask, terminal)`` over states (pos, sampled[rock], sampled[fan]), pos fastest."""
    targets = list(TARGETS)
    # The first-declared component varies fastest: pos, then sampled[rock], then sampled[fan].
    states = [(p, (r, f)) for f, r, p in itertools.product((False, True), (False, True), SITES)]
    index = {s: i for i, s in enumerate(states)}
    actions = [f"fly[{s}]" for s in SITES] + [f"sample[{k}]" for k in targets]
    S, A = len(states), len(actions)
    P = np.zeros((A, S, S))
    R = np.zeros((S, A))
    mask = np.zeros((S, A), dtype=bool)
    terminal = np.array([all(fl) for _p, fl in states])
    for i, (pos, flags) in enumerate(states):
        if terminal[i]:
            continue
        for a, dest in enumerate(SITES):
            if dest == pos:
                continue
            mask[i, a] = True
            abort = 0.0 if dest == "base" else ABORT
            P[a, i, index[(dest, flags)]] += 1 - abort
            P[a, i, index[("base", flags)]] += abort
            R[i, a] = -DIST[SITES.index(pos)][SITES.index(dest)]
        for j, k in enumerate(targets):
            a = len(SITES) + j
            if pos == TARGETS[k] and not flags[j]:
                mask[i, a] = True
                new = list(flags)
                new[j] = True
                P[a, i, index[(pos, tuple(new))]] = 1.0
                R[i, a] = VALUE[TARGETS[k]]
    return states, actions, P, R, mask, terminal


def test_matrices_match_the_hand_built_model():
    m = mdpdsl.compile_file(SURVEY)
    states, actions, P, R, mask, terminal = _hand_model()
    assert m.action_names == actions
    order = [m.state_index({"pos": p, "sampled[rock]": r, "sampled[fan]": f}) for p, (r, f) in states]
    assert order == list(range(16))
    for a, name in enumerate(actions):
        np.testing.assert_allclose(m.transition(name).toarray(), P[a], atol=0, rtol=1e-15, err_msg=name)
    np.testing.assert_array_equal(m.R, R)
    np.testing.assert_array_equal(m.mask, mask)
    np.testing.assert_array_equal(m.terminal, terminal)
    np.testing.assert_array_equal(m.init_index, [0])  # base, nothing sampled


def test_declarations_resolve_to_subsets_elements_and_defaults():
    mir = mdpdsl.check_file(SURVEY)
    assert mir.sets["sites"].kind == "enum" and mir.sets["sites"].elements == SITES
    science = mir.sets["science"]
    assert science.kind == "values" and science.elem_ty == mdpdsl.ir.enum_ty("sites") and science.elements == [1, 2]
    assert mir.tables["value"].domains[0] is science and mir.tables["value"].array.tolist() == [30, 50]
    assert mir.tables["site_of"].ty == mdpdsl.ir.enum_ty("sites") and mir.tables["site_of"].array.tolist() == [1, 2]
    assert mir.tables["abort"].array.tolist() == [0.0, ABORT, ABORT, ABORT]
    assert mir.params["CASE"] == "survey4"
    assert sorted(mir.data_files) == ["data/survey4_dist.csv", "data/survey4_science.csv",
                                      "data/survey4_sites.csv", "data/survey4_targets.csv"]
    assert [lab.name for lab in mir.labels] == ["sampled_all"] + [f"at[{s}]" for s in SITES]


def test_the_string_parameter_chooses_the_data_set():
    m = mdpdsl.compile_file(SURVEY, params={"CASE": "survey5"})
    assert m.codec.component("pos").labels == ("base", "crater", "delta", "ridge", "dune")
    assert m.action_names[-3:] == ["sample[rock]", "sample[fan]", "sample[sand]"]
    assert m.n_states == 5 * 2**3
    s = m.state_index({"pos": "dune", "sampled[rock]": False, "sampled[fan]": False, "sampled[sand]": False})
    assert m.R[s, m.action_index("sample[sand]")] == 20
    assert m.R[s, m.action_index("fly[delta]")] == -2
    assert set(m.ir.data_files) == {f"data/survey5_{x}.csv" for x in ("sites", "science", "targets", "dist")}
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(SURVEY, params={"CASE": "nope"})
    assert {d.code for d in exc.value.diagnostics} == {"E502"}


def test_labels_are_on_the_model_and_saved_with_it(tmp_path):
    m = mdpdsl.compile_file(SURVEY)
    assert list(m.labels) == ["sampled_all", "at[base]", "at[crater]", "at[delta]", "at[ridge]"]
    np.testing.assert_array_equal(m.labels["sampled_all"], m.terminal)
    for i, s in enumerate(SITES):
        assert np.flatnonzero(m.labels[f"at[{s}]"]).tolist() == [i, i + 4, i + 8, i + 12]
    back = mdpdsl.load(m.save(tmp_path / "survey.npz"))
    assert list(back.labels) == list(m.labels)
    for name in m.labels:
        np.testing.assert_array_equal(back.labels[name], m.labels[name])
    assert mdpdsl.compile_file(os.path.join(EXAMPLES, "puterman.mdp")).labels == {}


def test_drn_labels_answer_storm_reachability(tmp_path):
    stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (pip install 'mdpdsl[storm]')")
    from support.ecosystem_helpers import storm_values

    m = mdpdsl.compile_file(SURVEY)
    drn = export(m, "drn", tmp_path / "survey.drn")["drn"]
    sm = stormpy.build_model_from_drn(str(drn))
    assert {"sampled_all", "at_base", "at_crater", "at_delta", "at_ridge", "init", "terminal"} <= set(sm.labeling.get_labels())
    assert list(sm.labeling.get_states("at_ridge")) == [3, 7, 11, 15]
    # From base with nothing sampled: fly to a site (0.9), sample, fly to the other (0.9), sample.
    start = int(m.init_index[0])
    assert storm_values(sm, 'Pmax=? [F<=3 "sampled_all"]')[start] == pytest.approx(0.0, abs=1e-12)
    assert storm_values(sm, 'Pmax=? [F<=4 "sampled_all"]')[start] == pytest.approx(0.81, abs=1e-12)
    assert storm_values(sm, 'Pmax=? [F "sampled_all"]')[start] == pytest.approx(1.0, abs=1e-12)


def test_gambler_label_in_storm_is_the_probability_of_winning(tmp_path):
    stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (pip install 'mdpdsl[storm]')")
    from support.ecosystem_helpers import storm_values

    m = mdpdsl.compile_file(os.path.join(EXAMPLES, "gambler.mdp"))
    sm = stormpy.build_model_from_drn(str(export(m, "drn", tmp_path / "g.drn")["drn"]))
    won = storm_values(sm, 'Pmax=? [F "won"]')
    for s, want in ((25, 0.16), (50, 0.4), (75, 0.64)):
        assert won[m.state_index({"s": s})] == pytest.approx(want, abs=1e-9)


def test_prism_explicit_and_language_exports_carry_the_labels(tmp_path):
    from support.ecosystem_helpers import read_prism_explicit

    m = mdpdsl.compile_file(SURVEY)
    export(m, "prism", tmp_path)
    lab = read_prism_explicit(tmp_path, "site_survey")["labels"]
    assert lab["sampled_all"] == [12, 13, 14, 15] and lab["at_delta"] == [2, 6, 10, 14]
    assert lab["init"] == [0] and lab["terminal"] == [12, 13, 14, 15]
    text = (export(m, "prism-lang", tmp_path / "s.prism")["prism"]).read_text()
    assert 'label "sampled_all" = (sampled_rock & sampled_fan);' in text
    assert 'label "at_crater" = (pos = 1);' in text


def test_prism_language_export_expands_families_and_successor_rewards(tmp_path):
    """Storm builds the PRISM-language export of a model with an outcome family and a reward on s'; same optimum."""
    stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (pip install 'mdpdsl[storm]')")
    from support.ecosystem_helpers import storm_values

    from mdpdsl.interop.naming import storm_property
    from mdpdsl.solvers import solve

    # The probability helpers have no PRISM counterpart: with a state-dependent argument they go in tables.
    m = mdpdsl.compile("mdp rental\ndiscount 0.9\nparam MAXC = 6\nset cars = 0..MAXC\nstate n : cars init 3\n"
                       "const pmf[r in cars] = poisson_pmf(r, 2)\nconst tail[r in cars] = poisson_sf(r, 2)\n"
                       "action rent : for r in cars: (if r < n then pmf[r] else if r == n then tail[n] "
                       "else 0) : n' = n - min(r, n)\n"
                       "action restock : 0.1 : skip | for a in 0..2: 0.9 * binomial_pmf(a, 2, 0.5) : n' = min(n + a, MAXC)\n"
                       "reward income : 10 * (n - n') on rent\nreward full : 1 when n' == MAXC\n"
                       "label empty = n == 0\n")
    program = stormpy.parse_prism_program(str(export(m, "prism-lang", tmp_path / "r.prism")["prism"]))
    opts = stormpy.BuilderOptions()
    opts.set_build_all_reward_models()
    opts.set_build_all_labels()
    sm = stormpy.build_model(program, options=opts)
    start = list(sm.initial_states)[0]
    V = solve(m, backend="pi").values
    assert storm_values(sm, storm_property(m))[start] == pytest.approx(V[m.state_index({"n": 3})], abs=1e-8)
    assert storm_values(sm, 'Pmax=? [F "empty"]')[start] == pytest.approx(1.0, abs=1e-9)
    assert m.ir.actions[0].outcomes[0].family is not None  # one IR outcome, spelled out only for PRISM
