"""The exporters' file layouts and error handling, without a model checker (see test_storm_roundtrip.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.ecosystem_helpers import read_prism_explicit
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl.cli import main
from mdpdsl.export import (
    TERMINAL_LABEL,
    action_labels,
    export,
    export_drn,
    export_prism,
    prism_identifier,
    storm_property,
    variable_names,
)
from mdpdsl.export_prism_lang import prism_program

# 3 cells on a line; 'stay' is only available in cell 2; cell 3 is terminal.
# The reward of 'go[fast]' differs from 'go[slow]', so it depends on the action.
SMALL = """
mdp line
discount 0.5
set speeds = {slow, fast}
state x : 1..3 init 1..2
state seen : bool init false
action go[s in speeds] : 0.25 : x' = min(x + 1, 3), seen' = true | 0.75 : x' = min(x + 2, 3)
action stay when x == 2 : seen' = not seen
reward step : -1
reward bonus : 3 when x == 2 on go[fast]
terminal when x == 3
"""


@pytest.fixture(scope="module")
def small():
    return mdpdsl.compile(SMALL)


def test_identifiers(small):
    assert prism_identifier("visited[1]") == "visited_1"
    assert prism_identifier("1abc") == "v_1abc"
    assert variable_names(small) == ["x", "seen"]
    assert action_labels(small) == ["go_slow", "go_fast", "stay"]
    assert storm_property(small) == 'R{"reward"}max=? [ Cdiscount=0.5 ]'


def test_prism_files(small, tmp_path):
    files = export_prism(small, tmp_path)
    assert {"tra", "sta", "lab", "trew", "props", "json"} <= set(files)
    f = read_prism_explicit(tmp_path, "line")
    S = small.n_states
    n_terminal = int(small.terminal.sum())
    assert f["S"] == S == 6
    assert f["C"] == int(small.mask.sum()) + n_terminal
    # Transition lines reproduce P exactly, choice by choice, with action labels.
    P = small.P.toarray()
    labels = action_labels(small)
    for s in range(S):
        avail = np.flatnonzero(small.mask[s])
        rows = f["src"] == s
        if small.terminal[s]:
            assert set(f["choice"][rows]) == {0}
            assert list(f["dst"][rows]) == [s] and list(f["prob"][rows]) == [1.0]
            assert {f["action"][i] for i in np.flatnonzero(rows)} == {TERMINAL_LABEL}
            continue
        for c, a in enumerate(avail):
            sel = rows & (f["choice"] == c)
            got = np.zeros(S)
            got[f["dst"][sel]] = f["prob"][sel]
            assert np.allclose(got, P[s * small.n_actions + a])
            assert {f["action"][i] for i in np.flatnonzero(sel)} == {labels[a]}
            # Transition rewards: R(s, a) on every successor.
            assert np.allclose(f["trew"][sel], small.R[s, a])
    assert sorted(f["labels"]["init"]) == sorted(small.init_index.tolist())
    assert sorted(f["labels"][TERMINAL_LABEL]) == np.flatnonzero(small.terminal).tolist()
    assert f["labels"]["deadlock"] == []
    sta = (tmp_path / "line.sta").read_text().splitlines()
    assert sta[0] == "(x,seen)"
    assert sta[1:] == [f"{i}:({small.state(i)['x']},{str(small.state(i)['seen']).lower()})" for i in range(S)]
    man = json.loads((tmp_path / "line.json").read_text())
    assert man["discount"] == 0.5 and man["actions"]["go_fast"] == "go[fast]"
    assert (tmp_path / "line.props").read_text().splitlines()[-1] == storm_property(small)


def test_state_rewards_refused_when_they_depend_on_the_action(small, tmp_path):
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        export_prism(small, tmp_path, rewards="state")
    assert exc.value.diagnostics[0].code == "E801"
    assert not any(tmp_path.iterdir())  # nothing written


def test_state_rewards_replace_a_stale_trew(tmp_path):
    m = mdpdsl.compile_file(EXAMPLES / "rover_visit.mdp")
    export_prism(m, tmp_path)
    assert (tmp_path / "rover_visit.trew").is_file()
    files = export_prism(m, tmp_path, rewards="state")
    assert not (tmp_path / "rover_visit.trew").exists()
    f = read_prism_explicit(tmp_path, "rover_visit")
    assert np.allclose(f["srew"], np.where(m.mask.any(axis=1), m.R.max(axis=1, initial=-np.inf, where=m.mask), 0))
    assert "srew" in files


def test_drn_layout(small, tmp_path):
    path = export_drn(small, tmp_path / "line.drn")
    text = path.read_text()
    assert "@type: MDP" in text
    assert "@reward_models\nreward step bonus\n" in text
    assert f"@nr_states\n{small.n_states}\n@nr_choices\n{int(small.mask.sum() + small.terminal.sum())}\n" in text
    blocks = text.split("@model\n")[1].split("state ")[1:]
    assert len(blocks) == small.n_states
    for s, block in enumerate(blocks):
        head = block.splitlines()[0].split()
        assert int(head[0]) == s
        assert ("init" in head) == (s in small.init_index)
        assert (TERMINAL_LABEL in head) == bool(small.terminal[s])
        assert f"//[x={small.state(s)['x']}\t& seen={str(small.state(s)['seen']).lower()}]" in block
    # The 'go[fast]' choice in x=2 carries total -1 + 3 and the split [-1, 3].
    s = small.state_index({"x": 2, "seen": False})
    block = blocks[s]
    assert "\taction go_fast [2, -1, 3]\n" in block
    assert "\taction stay [-1, -1, 0]\n" in block


def test_export_dispatch_and_errors(small, tmp_path):
    out = export(small, "drn", tmp_path / "d")
    assert out["drn"] == tmp_path / "d" / "line.drn"
    out = export(small, "prism-lang", tmp_path / "m.prism")
    assert out["prism"].read_text().startswith("// Generated by mdpdsl")
    for bad, code in [(lambda: export(small, "jani", tmp_path), "E804"),
                      (lambda: export(small, "drn", tmp_path, rewards="state"), "E804"),
                      (lambda: export(small, "prism", tmp_path, colour="red"), "E804"),
                      (lambda: export_prism(small, tmp_path, rewards="both"), "E804"),
                      (lambda: export(small, "prism", tmp_path / "no" / "such"), "E803")]:
        with pytest.raises(mdpdsl.MdpdslError) as exc:
            bad()
        assert exc.value.diagnostics[0].code == code


def test_prism_language_text(small):
    text = prism_program(small)
    assert "mdp\n" in text
    assert "x : [1..3];" in text and "seen : bool;" in text
    assert "[go_fast] !(x = 3) -> 0.25 : (x' = min((x + 1), 3)) & (seen' = true) + 0.75 : (x' = min((x + 2), 3));" in text
    assert "[stay] !(x = 3) & (x = 2) -> (seen' = (!seen));" in text
    assert "[terminal] (x = 3) -> true;" in text
    assert "init (x >= 1 & x <= 2) & !seen endinit" in text
    rewards = text.split('rewards "reward"\n')[1].split("endrewards")[0].splitlines()
    assert rewards == ["  [go_slow] true : (-1);", "  [go_fast] true : (-1) + ((x = 2) ? 3 : 0);", "  [stay] true : (-1);"]
    assert 'rewards "bonus"\n  [go_fast] true : ((x = 2) ? 3 : 0);\nendrewards' in text


def test_prism_language_needs_the_ir(small, tmp_path):
    small.save(tmp_path / "m.npz")
    loaded = mdpdsl.load(tmp_path / "m.npz")
    with pytest.raises(mdpdsl.MdpdslError) as exc:
        prism_program(loaded)
    assert exc.value.diagnostics[0].code == "E801"


def test_cli_export(tmp_path, capsys):
    assert main(["export", str(EXAMPLES / "rover_visit.mdp"), "--format", "prism", "-o", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "rover_visit.tra" in out and (tmp_path / "p" / "rover_visit.lab").is_file()
    assert main(["export", str(EXAMPLES / "rover_visit.mdp"), "-p", "N=5", "-f", "drn", "-o", str(tmp_path / "m.drn"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["states"] == 5 * 5 * 11 * 8 and Path(info["files"]["drn"]).is_file()
    # A compiled .npz can be exported too (explicit formats only).
    m = mdpdsl.compile(SMALL)
    m.save(tmp_path / "s.npz")
    assert main(["export", str(tmp_path / "s.npz"), "-f", "drn", "-o", str(tmp_path / "s.drn")]) == 0
    assert main(["export", str(tmp_path / "s.npz"), "-f", "prism-lang", "-o", str(tmp_path / "s.prism")]) == 1
    assert "E801" in capsys.readouterr().err
    assert main(["export", str(EXAMPLES / "rover_measure.mdp"), "-f", "prism", "--rewards", "state", "-o", str(tmp_path / "q")]) == 1
    assert "E801" in capsys.readouterr().err


def test_cli_export_usage_error():
    r = subprocess.run([sys.executable, "-m", "mdpdsl.cli", "export", "x.mdp", "--format", "nope", "-o", "d"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
