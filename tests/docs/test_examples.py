"""Every example compiles, with the state, action and transition counts worked out by hand."""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import pytest
from support.paths import EXAMPLES, ROOT

import mdpdsl

# name -> (states, actions, transitions, reference)
EXPECTED = {
    # 2 states; a11 has two successors, a12 and a21 one each.
    "puterman.mdp": (2, 3, 4),
    # age 0..2; wait: fire or grow (2 successors everywhere), cut: 1.
    "forest.mdp": (3, 2, 3 * 2 + 3),
    # x 4 * y 3 * done 2.  9 ordinary cells x 4 moves x 3 outcomes = 108,
    # minus 12 merges (two outcomes blocked by a wall/edge both stay put),
    # plus `finish` in the two exit cells.
    "slippery_grid.mdp": (24, 5, 108 - 12 + 2),
    # X*Y*(T+1)*2^K = 10*10*21*8; every non-terminal state (t <= T) has 4
    # deterministic moves: 10*10*20*8*4.
    "rover_visit.mdp": (16_800, 4, 64_000),
    # 10*10*26*4^2; non-terminal 10*10*25*16 states x 5 deterministic actions.
    "rover_measure.mdp": (41_600, 5, 200_000),
    # 10*10*26*16 states, 4 moves + measure[a,b] + drill[a,b].  Transitions:
    # moves 99 non-exit cells * 25 t * 16 flags * 4 = 158,400; measure[k]:
    # 8 neighbour cells * 8 other-flag settings * 72 distinct (t, duration)
    # successors (t <= 23: 3 each, t = 24: 2, t = 25: 1) = 4,608 per target;
    # drill[k]: 1 cell * 4 settings * 72 = 288 per target.
    "rover_measure_drill.mdp": (41_600, 8, 158_400 + 2 * 4_608 + 2 * 288),
    # Its default (50x50, T=100, 10 targets: 2.6e8 states) is for streaming and the
    # bi-level split; compiled here with 3 targets on 12x12, T=24: 12*12*25*2^3,
    # non-terminal 12*12*24*8 states x 4 moves.
    "rover_targets.mdp": (28_800, 4, 110_592),
    # s 0..100, bet[1..50]; s = 1..99 allows min(s, 100 - s) bets (2 * (1 + ... + 49) + 50 = 2500),
    # each with two successors s + a != s - a.
    "gambler.mdp": (101, 50, 2 * 2500),
    # 21 x 21 states, move[-5..5]; move a is available when a <= n1 and -a <= n2, so state
    # (n1, n2) has min(5, n1) + min(5, n2) + 1 of them (sum over states: 21*90 + 21*90 + 441 =
    # 4221), each reaching all 21 x 21 evening counts (a Poisson day can end with any count).
    "jack_car_rental.mdp": (441, 11, 4221 * 441),
    # 4 sites x 2^2 sampled flags; 12 states are not terminal (not both sampled).  From base
    # each of 3 flights has 2 successors (the site, or base after an abort); from another site
    # fly[base] has 1 and the 2 other flights 2 each: per flag setting 6 + 3 * 5 = 21, times 3.
    # sample[rock] at crater and sample[fan] at delta where not yet sampled: 2 + 2.
    "site_survey.mdp": (16, 6, 3 * 21 + 4),
    # 12 sites * 11 battery * 26 t * 2^4 flags; actions fly[12 sites], sample[4], land, wait, over.
    # Non-terminal t = 0..24.  over at t = 24: 12*11*16 = 2,112.  For t = 0..23: wait everywhere
    # 12*11*16*24 = 50,688; land at base 11*16*24 = 4,224; sample[k] at its site with bat >= 1
    # 10*8*24 = 1,920 per target.  fly along each of the 20 edges, both ways, when t + flight <= 24
    # (25 - flight values of t) and bat >= drain (11 - drain values), 16 flags, 2 outcomes (arrive,
    # turn back): the edges' (25 - f)(11 - c) sum to 7*207 + 5*198 + 3*230 + 168 + 2*176 + 189 + 220
    # = 4,058, so 2*4,058*16*2 = 259,712.
    "helicopter.mdp": (54_912, 19, 2_112 + 50_688 + 4_224 + 4 * 1_920 + 259_712),
}

# Examples whose defaults are too large to compile whole in a test.
PARAMS = {"rover_targets.mdp": {"N": 12, "TARGETS": 3}}


def example_files():
    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(EXAMPLES, "*.mdp")))


def test_every_example_has_expected_counts():
    assert example_files() == sorted(EXPECTED), "add the new example's counts to EXPECTED"


@pytest.mark.parametrize("name", example_files())
def test_example_compiles(name):
    m = mdpdsl.compile_file(os.path.join(EXAMPLES, name), params=PARAMS.get(name))
    states, actions, transitions = EXPECTED[name]
    assert (m.n_states, m.n_actions, m.n_transitions) == (states, actions, transitions)
    assert m.P.shape == (states * actions, states)
    assert m.R.shape == m.mask.shape == (states, actions)
    # Rows are distributions exactly where an action is available.
    sums = m.P.sum(axis=1).reshape(states, actions)
    assert abs(sums - m.mask).max() < 1e-12
    assert not m.mask[m.terminal].any()
    assert abs(m.init_prob.sum() - 1.0) < 1e-12


@pytest.mark.parametrize("name", example_files())
def test_example_check_command(name):
    params = [f"-p{k}={v}" for k, v in PARAMS.get(name, {}).items()]
    out = subprocess.run([sys.executable, "-m", "mdpdsl.cli", "check", os.path.join(EXAMPLES, name), *params],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ok" in out.stdout


def test_design_example_compiles():
    # The literal example at the end of shared/design/language.md.
    m = mdpdsl.compile_file(os.path.join(ROOT, "tests", "fixtures", "design_example.mdp"))
    assert m.name == "rover_measure_drill"
    assert m.n_states == 10 * 10 * 26 * 4 * 4 == 41_600
    assert m.action_names == ["up", "down", "left", "right", "measure", "drill"]
    assert m.clock == "t"


def test_cli_compile_json_with_params():
    path = os.path.join(EXAMPLES, "rover_visit.mdp")
    out = subprocess.run([sys.executable, "-m", "mdpdsl.cli", "compile", path, "-p", "N=20", "--json"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    # T = 2N follows N: 20 * 20 * 41 * 2^3.
    assert report["states"] == 20 * 20 * 41 * 8
    assert report["actions"] == 4
    assert report["params"]["T"] == 40


@pytest.mark.parametrize("name, params, states", [
    ("rover_visit.mdp", {"N": 5, "K": 1}, 5 * 5 * 11 * 2),
    ("rover_measure.mdp", {"K": 3}, 10 * 10 * 26 * 4**3),
    ("rover_measure_drill.mdp", {"N": 12, "T": 30}, 12 * 12 * 31 * 16),
    ("forest.mdp", {"S": 10}, 10),
])
def test_example_parameters(name, params, states):
    m = mdpdsl.compile_file(os.path.join(EXAMPLES, name), params=params)
    assert m.n_states == states


def test_unknown_parameter_is_an_error():
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        mdpdsl.compile_file(os.path.join(EXAMPLES, "forest.mdp"), params={"SS": 4})
    assert exc.value.diagnostics[0].code == "E500"
