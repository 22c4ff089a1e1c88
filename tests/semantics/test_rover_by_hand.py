"""The issue's "must show": for small rover instances (3x3 grid, T = 4, two
targets) the compiled P and R of rover_visit, rover_measure and
rover_measure_drill equal matrices built here by hand, entry by entry.

The expected matrices follow shared/reference/semantics.md (section 1: reward
timing, exits, time limit, out-of-bounds stay; 2.1/2.2: RoverWorld and
MRoverWorld rewards and transitions; 3: the shadow *generator loop*, not its
closed form, exits never shadowed, rocks overwrite, windows (1, first
obstructed t - 1)) with the encoding of the example files: the extra time
layer t = T + 1 plays the reference's null state (terminal, no actions) and
the step from an exit cell or from t = T goes there, with x, y and the flags
still updated as usual.
"""

from __future__ import annotations

import math
import os
import re
import shutil

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl

N, T = 3, 4
SHADOW, ROCK, MEASURE_REWARD = -5, -20, 2.0
MOVES = {"up": (0, 1), "down": (0, -1), "left": (-1, 0), "right": (1, 0), "measure": (0, 0)}

# (targets [(x, y, value)], exit, rock block lower-left corner)
CONFIGS = {
    # Rocks (3,1), (3,2) inside the grid, (4,1), (4,2) off it; (2,2) is near
    # both targets, (3,2) is a rock near both, the exit (3,3) is near target 2.
    "A": ([(2, 1, 50), (2, 3, 20)], (3, 3), (3, 1)),
    # The rock block covers the exit (3,3): rocks overwrite there too; target
    # 2 stands on a rock, so its window is empty (tf = 0: it never pays).
    "B": ([(3, 1, 10), (2, 2, 40)], (3, 3), (2, 2)),
    # The exit is target 1's cell (never shadowed: its window is the whole
    # mission); rocks (1,2), (1,3) inside, (0,2), (0,3) off the grid.
    "C": ([(1, 1, 40), (3, 3, 5)], (1, 1), (0, 2)),
}


def obstacle_grid(exit_xy, rock_ll):
    """The reference's obstacle generator (semantics.md section 3), by loops: {(x, y, t): value}."""
    grid = {(x, y, t): 0 for x in range(1, N + 1) for y in range(1, N + 1) for t in range(1, T + 1)}
    for i in range(1, N + 1):
        for x in range(N - i + 1, N + 1):
            for y in range(1, i + 1):
                for t in range(T - N + i, T + 1):
                    if (x, y) != exit_xy:
                        grid[x, y, t] = SHADOW
    rx, ry = rock_ll
    for x, y in [(rx, ry), (rx, ry + 1), (rx + 1, ry), (rx + 1, ry + 1)]:
        if 1 <= x <= N and 1 <= y <= N:
            for t in range(1, T + 1):
                grid[x, y, t] = ROCK
    return grid


def windows(targets, grid):
    """tf of each target: the step before its cell is first obstructed (T if never)."""
    out = []
    for x, y, _v in targets:
        first = next((t for t in range(1, T + 1) if grid[x, y, t] != 0), None)
        out.append(T if first is None else first - 1)
    return out


def move(x, y, name):
    dx, dy = MOVES[name]
    nx, ny = x + dx, y + dy
    return (nx, ny) if 1 <= nx <= N and 1 <= ny <= N else (x, y)


def compile_case(tmp_path, example, csv_name, config, extra=None):
    targets, (ex, ey), (rx, ry) = CONFIGS[config]
    shutil.copy(os.path.join(EXAMPLES, example), tmp_path / example)
    (tmp_path / "data").mkdir()
    rows = "".join(f"{x},{y},{v}\n" for x, y, v in targets)
    (tmp_path / "data" / csv_name).write_text("x,y,value\n" + rows)
    params = {"N": N, "T": T, "K": 2, "EX": ex, "EY": ey, "RX": rx, "RY": ry, **(extra or {})}
    return mdpdsl.compile_file(tmp_path / example, params=params)


def compare(m, P, R, terminal):
    S, A = m.n_states, m.n_actions
    for a in range(A):
        got = m.transition(a).toarray()
        bad = np.argwhere(got != P[a])
        assert bad.size == 0, (m.action_names[a], m.state(int(bad[0][0])), got[bad[0][0]].nonzero(), P[a][bad[0][0]].nonzero())
    bad = np.argwhere(m.R != R)
    assert bad.size == 0, (m.state(int(bad[0][0])), m.action_names[bad[0][1]], m.R[tuple(bad[0])], R[tuple(bad[0])])
    np.testing.assert_array_equal(m.terminal, terminal)
    np.testing.assert_array_equal(m.mask, ~terminal[:, None] & np.ones((S, A), dtype=bool))
    # Every non-terminal row is a distribution; terminal rows are empty.
    sums = np.asarray(m.P.sum(axis=1)).reshape(S, A)
    np.testing.assert_allclose(sums, np.where(m.mask, 1.0, 0.0), atol=1e-12)


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_rover_visit_by_hand(tmp_path, config):
    m = compile_case(tmp_path, "rover_visit.mdp", "case010.csv", config)
    targets, exit_xy, rock_ll = CONFIGS[config]
    grid = obstacle_grid(exit_xy, rock_ll)
    tf = windows(targets, grid)
    K = len(targets)
    assert m.action_names == ["up", "down", "left", "right"]
    assert m.n_states == N * N * (T + 1) * 2**K
    S, A = m.n_states, m.n_actions
    P = np.zeros((A, S, S))
    R = np.zeros((S, A))
    terminal = np.zeros(S, dtype=bool)
    for s in range(S):
        st = m.state(s)
        x, y, t = st["x"], st["y"], st["t"]
        visited = [st[f"visited[{k + 1}]"] for k in range(K)]
        if t == T + 1:
            terminal[s] = True
            continue
        at_window = [(x, y) == (tx, ty) and 1 <= t <= tf[k] for k, (tx, ty, _v) in enumerate(targets)]
        reward = sum(v for k, (_x, _y, v) in enumerate(targets) if not visited[k] and at_window[k])
        reward += grid[x, y, t]
        new_visited = [visited[k] or at_window[k] for k in range(K)]
        nt = T + 1 if (x, y) == exit_xy or t == T else t + 1
        for a, name in enumerate(m.action_names):
            R[s, a] = reward
            nx, ny = move(x, y, name)
            nxt = {"x": nx, "y": ny, "t": nt, **{f"visited[{k + 1}]": new_visited[k] for k in range(K)}}
            P[a, s, m.state_index(nxt)] += 1.0
    compare(m, P, R, terminal)
    # Initial distribution: x, y uniform, t = 1, nothing visited.
    init = sorted(m.state_index({"x": x, "y": y, "t": 1, "visited[1]": False, "visited[2]": False})
                  for x in range(1, N + 1) for y in range(1, N + 1))
    assert sorted(m.init_index.tolist()) == init
    np.testing.assert_allclose(m.init_prob, 1.0 / (N * N))


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_rover_measure_by_hand(tmp_path, config):
    m = compile_case(tmp_path, "rover_measure.mdp", "case012.csv", config)
    targets, exit_xy, rock_ll = CONFIGS[config]
    grid = obstacle_grid(exit_xy, rock_ll)
    tf = windows(targets, grid)
    K = len(targets)
    assert m.action_names == ["up", "down", "left", "right", "measure"]
    assert m.n_states == N * N * (T + 1) * 4**K
    S, A = m.n_states, m.n_actions
    P = np.zeros((A, S, S))
    R = np.zeros((S, A))
    terminal = np.zeros(S, dtype=bool)
    for s in range(S):
        st = m.state(s)
        x, y, t = st["x"], st["y"], st["t"]
        measured = [st[f"measured[{k + 1}]"] for k in range(K)]
        visited = [st[f"visited[{k + 1}]"] for k in range(K)]
        if t == T + 1:
            terminal[s] = True
            continue
        in_window = [(x, y) == (tx, ty) and 1 <= t <= tf[k] for k, (tx, ty, _v) in enumerate(targets)]
        near = [0 < math.hypot(x - tx, y - ty) < 2 for tx, ty, _v in targets]
        nt = T + 1 if (x, y) == exit_xy or t == T else t + 1
        for a, name in enumerate(m.action_names):
            # Reward (MRoverWorld): paying targets, the obstacle, the measurement bonus.
            reward, is_tgt, is_obstacle = 0.0, False, False
            for k, (_x, _y, v) in enumerate(targets):
                if not visited[k] and measured[k] and in_window[k]:
                    reward += v
                    is_tgt = True
            if grid[x, y, t] != 0:
                reward += grid[x, y, t]
                is_obstacle = True
            if name == "measure" and not is_tgt and not is_obstacle:
                reward += sum(MEASURE_REWARD for k in range(K) if near[k] and not measured[k])
            R[s, a] = reward
            # Transition: measure first, then visited (with the new measured flags), then move.
            new_measured = [measured[k] or (name == "measure" and near[k]) for k in range(K)]
            new_visited = [visited[k] or (in_window[k] and new_measured[k]) for k in range(K)]
            nx, ny = move(x, y, name)
            nxt = {"x": nx, "y": ny, "t": nt,
                   **{f"measured[{k + 1}]": new_measured[k] for k in range(K)},
                   **{f"visited[{k + 1}]": new_visited[k] for k in range(K)}}
            P[a, s, m.state_index(nxt)] += 1.0
    compare(m, P, R, terminal)


def test_configs_exercise_the_interesting_cases():
    # Guard against the configurations silently losing their point.
    w = {c: windows(CONFIGS[c][0], obstacle_grid(CONFIGS[c][1], CONFIGS[c][2])) for c in CONFIGS}
    # A: shadow onsets t = 3 and 4; B: onset t = 2 and a target on a rock;
    # C: the target on the exit is never shadowed (window = the whole mission).
    assert w == {"A": [2, 3], "B": [1, 0], "C": [4, 3]}
    gA = obstacle_grid((3, 3), (3, 1))
    assert gA[3, 1, 1] == ROCK and gA[3, 3, T] == 0 and gA[1, 1, T] == SHADOW and gA[2, 2, 2] == 0
    gB = obstacle_grid((3, 3), (2, 2))
    assert gB[3, 3, 1] == ROCK  # rocks overwrite even the exit


def test_shadow_generator_equals_closed_form():
    # semantics.md section 3: the generator loop == t >= T - N + max(N - x + 1, y), exits exempt.
    grid = obstacle_grid((3, 3), (-9, -9))
    for (x, y, t), v in grid.items():
        closed = t >= T - N + max(N - x + 1, y) and (x, y) != (3, 3)
        assert (v == SHADOW) == closed, (x, y, t)


# ----------------------------------------------------------------------------- rover_measure_drill

DRILL_TARGETS = {"a": (2, 1, 50), "b": (2, 3, 30)}


def compile_drill_small(tmp_path):
    text = open(os.path.join(EXAMPLES, "rover_measure_drill.mdp")).read()
    subs = {
        r"const tx\[targets\] = \{[^}]*\}": "const tx[targets] = {a: 2, b: 2}",
        r"const ty\[targets\] = \{[^}]*\}": "const ty[targets] = {a: 1, b: 3}",
        r"const value\[targets\] = \{[^}]*\}": "const value[targets] = {a: 50, b: 30}",
    }
    for pat, rep in subs.items():
        text, n = re.subn(pat, rep, text)
        assert n == 1, pat
    return mdpdsl.compile(text, params={"N": N, "T": T, "EX": 3, "EY": 3, "RX": 3, "RY": 1}, base_dir=tmp_path)


def test_rover_measure_drill_by_hand(tmp_path):
    m = compile_drill_small(tmp_path)
    names = ["up", "down", "left", "right", "measure[a]", "measure[b]", "drill[a]", "drill[b]"]
    assert m.action_names == names
    assert m.n_states == N * N * (T + 1) * 16
    exit_xy = (3, 3)
    rocks = {(3, 1), (3, 2)}
    S, A = m.n_states, m.n_actions
    P = np.zeros((A, S, S))
    R = np.zeros((S, A))
    mask = np.zeros((S, A), dtype=bool)
    terminal = np.zeros(S, dtype=bool)
    shadow = obstacle_grid(exit_xy, (-9, -9))  # the shadow alone (no rocks)
    for s in range(S):
        st = m.state(s)
        x, y, t = st["x"], st["y"], st["t"]
        if t == T + 1 or (x, y) == exit_xy:
            terminal[s] = True
            continue
        hazard = ROCK if (x, y) in rocks else (SHADOW if shadow[x, y, t] != 0 else 0)

        def nxt(st=st, **changes):
            base = dict(st)
            base.update(changes)
            return m.state_index(base)

        for a, name in enumerate(names):
            if name in MOVES:
                nx, ny = move(x, y, name)
                mask[s, a] = True
                R[s, a] = hazard
                P[a, s, nxt(x=nx, y=ny, t=t + 1)] += 1.0
                continue
            kind, k = name[:-3], name[-2]
            tx, ty, v = DRILL_TARGETS[k]
            if kind == "measure":
                ok = 0 < (x - tx) ** 2 + (y - ty) ** 2 < 4 and not st[f"measured[{k}]"]
                flag, bonus = f"measured[{k}]", MEASURE_REWARD
            else:
                ok = (x, y) == (tx, ty) and st[f"measured[{k}]"] and not st[f"drilled[{k}]"]
                flag, bonus = f"drilled[{k}]", v
            if not ok:
                continue
            mask[s, a] = True
            R[s, a] = bonus + hazard
            for d in (1, 2, 3):
                P[a, s, nxt(t=min(t + d, T + 1), **{flag: True})] += 1 / 3
    for a in range(A):
        np.testing.assert_allclose(m.transition(a).toarray(), P[a], rtol=0, atol=1e-15, err_msg=names[a])
    np.testing.assert_array_equal(m.R, R)
    np.testing.assert_array_equal(m.mask, mask)
    np.testing.assert_array_equal(m.terminal, terminal)
    # The model is interesting here: both measures, both drills and the
    # saturating clock (t = T - 1: two durations land on T + 1) all occur.
    assert mask.sum(axis=0)[4:].min() > 0
    s = m.state_index({"x": 2, "y": 1, "t": T - 1, "measured[a]": True, "measured[b]": False,
                       "drilled[a]": False, "drilled[b]": False})
    row = m.transition("drill[a]").toarray()[s]
    assert sorted(np.round(row[row > 0], 12)) == [round(1 / 3, 12), round(2 / 3, 12)]


def test_rover_measure_drill_is_decomposable():
    """No action or target reward of target k reads or writes another target's tracking state."""
    from mdpdsl import ir as mir

    model_ir = mdpdsl.check_file(os.path.join(EXAMPLES, "rover_measure_drill.mdp"))
    comps = model_ir.components
    tracking = {c.cid: c for c in comps if c.tag == "tracking"}
    assert {c.family for c in tracking.values()} == {"measured", "drilled"}
    telemetry = {c.name for c in comps if c.tag == "telemetry"}
    assert telemetry == {"x", "y", "t"}
    for a in model_ir.actions:
        read = set(mir.components_read(a.guard))
        written = set()
        for o in a.outcomes:
            read |= mir.components_read(o.prob)
            for cid, node in o.updates.items():
                written.add(cid)
                read |= mir.components_read(node)
        touched = {tracking[c].index for c in (read | written) if c in tracking}
        if a.index:
            assert touched == {a.index}, (a.name, touched)
        else:
            assert touched == set(), (a.name, touched)
    for r in model_ir.rewards:
        touched = {tracking[c].index for c in mir.components_read(r.value) if c in tracking}
        assert touched <= ({r.index} if r.index else set()), (r.name, touched)
        if r.tag == "tgts":
            assert r.index and r.actions is not None
            assert {model_ir.actions[a].index for a in r.actions} == {r.index}
        else:
            assert r.actions is None
