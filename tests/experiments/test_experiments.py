"""Smoke runs of ``mdpdsl experiment tradeoff|scaling`` and ``mdpdsl render``, with consistency checks.

Small settings (few caps, few episodes): the full reproduction is bench/reproduce_paper.sh.
"""

import contextlib
import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.cli import main as cli_main
from mdpdsl.experiments import policy_value, read_results, start_states
from mdpdsl.solvers import solve

EXAMPLES = ROOT / "examples"
VISIT = str(EXAMPLES / "rover_visit.mdp")
MEASURE = str(EXAMPLES / "rover_measure.mdp")

TRADEOFF_COLUMNS = ["solver", "cap", "compute_seconds", "mean", "std", "stderr", "n"]


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli_main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 10_000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def visit():
    m = mdpdsl.compile_file(VISIT)
    return m, solve(m, "backward")


@pytest.fixture(scope="module")
def tradeoff_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tradeoff")
    rc, stdout, err = run("experiment", "tradeoff", VISIT, "--sims", 60, "--seed", 3, "-o", out,
                          "--caps", "vi=1,10,21,40", "--caps", "bl_vi=1,10,40", "--caps", "bl_vi_ref=1,40",
                          "--caps", "qlearning=50,2000", "--caps", "sarsa=50")
    assert rc == 0, err
    return out, stdout


def test_tradeoff_writes_the_csv_and_the_figure(tradeoff_run):
    out, stdout = tradeoff_run
    with open(out / "results.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        body = list(reader)
    assert header[:7] == TRADEOFF_COLUMNS
    rows = read_results(out / "results.csv")
    assert [(r["solver"], r["cap"]) for r in rows] == [
        ("vi", 1), ("vi", 10), ("vi", 21), ("vi", 40), ("bl_vi", 1), ("bl_vi", 10), ("bl_vi", 40),
        ("bl_vi_ref", 1), ("bl_vi_ref", 40), ("qlearning", 50), ("qlearning", 2000), ("sarsa", 50)]
    assert len(body) == len(rows)
    assert all(r["n"] == 60 and r["compute_seconds"] > 0 and r["std"] >= 0 for r in rows)
    assert all(r["stderr"] == pytest.approx(r["std"] / np.sqrt(60), rel=1e-12) for r in rows)
    assert is_png(out / "tradeoff.png")
    assert "wrote" in stdout and "optimum" in stdout and stdout.count("\n") == 1  # one-line summary


def test_tradeoff_numbers_are_consistent(tradeoff_run, visit):
    out, _ = tradeoff_run
    model, opt = visit
    rows = {(r["solver"], r["cap"]): r for r in read_results(out / "results.csv")}
    summary = json.loads((out / "summary.json").read_text())
    optimum = opt.value_at_init()
    assert summary["optimum_value_at_init"] == pytest.approx(optimum, abs=1e-12)
    starts = start_states(model, 60, 3)
    assert summary["optimum_on_starts"] == pytest.approx(float(np.mean(opt.values[starts])), abs=1e-12)
    # vi at caps >= T + 1 = 21 sweeps is the exact optimum: its exact value is V*, and on this
    # deterministic model its sampled mean is V* averaged over the same start states.
    for cap in (21, 40):
        r = rows[("vi", cap)]
        assert r["exact_value"] == pytest.approx(optimum, abs=1e-9)
        assert r["mean"] == pytest.approx(summary["optimum_on_starts"], abs=1e-9)
        assert abs(r["mean"] - optimum) < 4 * r["stderr"]
        assert r["iterations"] == 21
    # ... and short caps are k-step lookaheads: worse, improving with the cap.
    assert rows[("vi", 1)]["exact_value"] < rows[("vi", 10)]["exact_value"] < optimum - 1
    # The exact bi-level controller is optimal on this model (targets interact only through their order).
    assert rows[("bl_vi", 40)]["exact_value"] == pytest.approx(optimum, rel=1e-12)
    assert rows[("bl_vi", 40)]["mean"] == pytest.approx(rows[("vi", 40)]["mean"], abs=1e-9)
    assert rows[("bl_vi", 1)]["exact_value"] < rows[("bl_vi", 10)]["exact_value"] < optimum
    # The reference's heuristic costs return (semantics.md 8.7: about 85 % of flat).
    ref = rows[("bl_vi_ref", 40)]
    assert 0.8 * optimum < ref["exact_value"] < 0.97 * optimum
    # Every policy's exact value is at most the optimum; the TD learners' episodes are their cap.
    assert all(r["exact_value"] <= optimum + 1e-9 for r in rows.values())
    assert rows[("qlearning", 2000)]["iterations"] == 2000
    assert rows[("qlearning", 2000)]["exact_value"] > rows[("qlearning", 50)]["exact_value"]
    # The recorded exact value of a vi row is the value of the policy gs returns with that cap.
    pol = solve(model, "gs", max_iter=10)
    v = policy_value(model, pol.actions)
    assert rows[("vi", 10)]["exact_value"] == pytest.approx(float(model.init_prob @ v[model.init_index]), abs=1e-12)


def test_tradeoff_resume_skips_finished_rows_and_refuses_other_settings(tmp_path):
    out = tmp_path / "run"
    rc, _, err = run("experiment", "tradeoff", VISIT, "--solvers", "vi", "--caps", "1,30", "--sims", 20, "-o", out)
    assert rc == 0, err
    first = read_results(out / "results.csv")
    rc, _, err = run("experiment", "tradeoff", VISIT, "--solvers", "vi", "--caps", "1,10,30", "--sims", 20, "-o", out,
                     "--resume")
    assert rc == 0, err
    rows = read_results(out / "results.csv")
    assert json.loads((out / "summary.json").read_text())["rows_run"] == 1
    assert rows[:2] == first and [r["cap"] for r in rows] == [1, 30, 10]
    config = json.loads((out / "config.json").read_text())
    assert config["caps"] == {"vi": [1, 30]} and config["resumed"] == [
        {k: v for k, v in config["resumed"][0].items()}] and config["resumed"][0]["caps"] == {"vi": [1, 10, 30]}
    rc, _, err = run("experiment", "tradeoff", VISIT, "--solvers", "vi", "--caps", "1,30", "--sims", 25, "-o", out,
                     "--resume")
    assert rc == 1 and "E804" in err and "sims" in err


def test_an_interrupted_tradeoff_keeps_its_finished_rows(tmp_path, monkeypatch):
    from mdpdsl.experiments import tradeoff

    real = tradeoff.SolverRuns.run
    calls = []

    def interrupt_third(self, solver, cap):
        if cap != 1 or calls:  # the untimed warm-up runs use cap 1
            calls.append(cap)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, solver, cap)

    monkeypatch.setattr(tradeoff.SolverRuns, "run", interrupt_third)
    out = tmp_path / "run"
    rc, _, err = run("experiment", "tradeoff", VISIT, "--solvers", "vi", "--caps", "2,5,8,12", "--sims", 10, "-o", out)
    assert rc == 130 and "interrupted" in err
    assert [r["cap"] for r in read_results(out / "results.csv")] == [2, 5]


def test_reference_bookkeeping_rows(tmp_path):
    from mdpdsl.bilevel.reference import ReferenceBiLevel

    out = tmp_path / "ref"
    rc, _, err = run("experiment", "tradeoff", MEASURE, "--solvers", "bl_vi_ref", "--reference-bookkeeping",
                     "--reference-timing", "per-episode", "--caps", "200", "--sims", 15, "--seed", 11, "-o", out)
    assert rc == 0, err
    (row,) = read_results(out / "results.csv")
    assert row["scoring"] == "reference-current"
    m = mdpdsl.compile_file(MEASURE)
    ref = ReferenceBiLevel(m.ir, max_iters=200)
    ref.solve()
    codes = m.codec.code_of_index(start_states(m, 15, 11))
    assert row["mean"] == pytest.approx(float(np.mean([ref.episode(int(c)).reward for c in codes])), abs=1e-12)
    # deterministic: the exact value is the mean over every initial state
    every = m.codec.code_of_index(m.init_index)
    assert row["exact_value"] == pytest.approx(float(np.mean([ref.episode(int(c)).reward for c in every])), abs=1e-12)
    assert row["compute_seconds"] > 0
    rc, _, err = run("experiment", "tradeoff", MEASURE, "--solvers", "bl_vi_ref", "--reference-timing", "per-episode",
                     "-o", tmp_path / "bad")
    assert rc == 1 and "--reference-bookkeeping" in err


def test_scaling_smoke(tmp_path):
    out = tmp_path / "scaling"
    rc, stdout, err = run("experiment", "scaling", VISIT, "--sizes", "10,12", "--sims", 30, "-o", out,
                          "--label", "{N}x{N}, T={T}")
    assert rc == 0, err
    rows = read_results(out / "results.csv")
    assert [(r["size"], r["solver"]) for r in rows] == [(10, "vi"), (10, "bl_vi"), (10, "bl_vi_ref"),
                                                        (12, "vi"), (12, "bl_vi"), (12, "bl_vi_ref")]
    with open(out / "results.csv", newline="") as f:
        header = next(csv.reader(f))
    assert {"size", "solver", "compute_seconds", "mean", "std", "stderr", "n"} <= set(header)
    for size in (10, 12):
        m = mdpdsl.compile_file(VISIT, {"N": size})
        opt = solve(m, "backward")
        by = {r["solver"]: r for r in rows if r["size"] == size}
        assert by["vi"]["label"] == f"{size}x{size}, T={2 * size}"
        assert by["vi"]["states"] == m.n_states
        assert by["vi"]["exact_value"] == pytest.approx(opt.value_at_init(), abs=1e-9)
        assert by["bl_vi"]["exact_value"] == pytest.approx(opt.value_at_init(), abs=1e-9)
        assert by["vi"]["mean"] == pytest.approx(float(np.mean(opt.values[start_states(m, 30, 0)])), abs=1e-9)
        assert by["bl_vi_ref"]["exact_value"] < opt.value_at_init()
        assert all(r["compute_seconds"] > 0 and r["n"] == 30 for r in by.values())
    assert is_png(out / "scaling.png")
    assert "at N=12" in stdout and stdout.count("\n") == 1


def test_render_episode_and_field(tmp_path):
    from mdpdsl.experiments.render import bilevel_episode, flat_episode, reward_field

    png = tmp_path / "episode.png"
    rc, stdout, err = run("render", MEASURE, "--from", "x=6,y=8", "--bilevel", "--fidelity", "declared", "-o", png)
    assert rc == 0, err
    assert is_png(png)
    # The reference's printed flat return from (6,8,1) (semantics.md 6.2a).
    assert "return 72.2308" in stdout
    m = mdpdsl.compile_file(MEASURE)
    s = m.state_index("x=6,y=8")
    assert flat_episode(m, s).ret == 72.2308159332722
    ep = bilevel_episode(m, s, fidelity="declared")
    # The reference's bi-level order from (6,8,1): target 1 (drilled at t=11), then target 2 (t=18).
    paid = [(st["x"], st["y"], st["t"]) for st, r in zip(m.codec.states(ep.states[:-1]), ep.rewards, strict=True) if r >= 50]
    assert paid == [(9, 2, 11), (9, 8, 18)]
    f = reward_field(m)
    tg = {t["target"]: t for t in f.targets()}
    assert tg["1"]["cells"] == [(9, 2)] and tg["1"]["until"] == 16 and tg["2"]["until"] == 22
    field = tmp_path / "field.png"
    rc, _, err = run("render", VISIT, "--field", "--times", "1,12,20", "-o", field)
    assert rc == 0, err
    assert is_png(field)
    rc, _, err = run("render", VISIT, "--field", "--times", "30", "-o", tmp_path / "field_30.png")
    assert rc == 1 and "E804" in err


def test_leg_extra_0_is_the_reference_heuristic_of_its_experiment1_data():
    # semantics.md 6.1: the stale high-level stepthrough from (6,7,1) under the old t + d heuristic.
    from mdpdsl.bilevel import derive

    bl = derive(mdpdsl.check_file(VISIT, {"LEG_EXTRA": 0}), fidelity="declared")
    bl.solve()
    code = bl.state_code("x=6,y=7")
    path = []
    for _ in range(3):
        b = int(bl.high.best_of([code])[0])
        tr, row = bl.high.transitions_of(code)
        code = int(tr.succ[tr.indptr[row * bl.n_options + b]])
        st = bl.codec.state(code)
        path.append((st["x"], st["y"], st["t"]))
    assert path == [(9, 2, 9), (9, 8, 15), (10, 10, 18)]


def test_render_clock_free_grid_models(tmp_path):
    """slippery_grid has no clock: --field draws its optimal value field, --from an episode over it."""
    import json

    from mdpdsl.experiments.value_field import arrow, value_field
    from mdpdsl.solvers import solve

    grid = str(EXAMPLES / "slippery_grid.mdp")
    field = tmp_path / "field.png"
    rc, stdout, err = run("render", grid, "--field", "-o", field)
    assert rc == 0, err
    assert is_png(field) and "value field" in stdout
    m = mdpdsl.compile_file(grid)
    pol = solve(m, "auto")
    vf = value_field(m, pol.values, pol.actions)
    assert vf.xs.tolist() == [1, 2, 3, 4] and vf.ys.tolist() == [1, 2, 3]
    start = m.state_index("x=1,y=1")
    assert vf.values[0, 0] == pol.values[start] and vf.states[0, 0] == start
    assert np.isnan(vf.values[1, 1]) and vf.actions[1][1] is None  # the wall: no live state
    assert vf.values[3, 2] == pytest.approx(1.0) and vf.values[3, 1] == pytest.approx(-1.0)  # the exits pay +1 / -1
    # Russell & Norvig's policy (Figure 17.2a): up from the start, right along the top row.
    assert arrow(vf.actions[0][0]) == "↑" and [arrow(vf.actions[i][2]) for i in range(3)] == ["→", "→", "→"]
    episode = tmp_path / "episode.png"
    rc, stdout, err = run("render", grid, "--from", "x=1,y=1", "--seed", "3", "--json", "-o", episode)
    assert rc == 0, err
    assert is_png(episode)
    (ep,) = json.loads(stdout)["episodes"]
    assert ep["steps"][0]["state"] == {"x": 1, "y": 1, "done": False} and ep["steps"][-1]["action"] == "finish"
    g, ret = 1.0, 0.0
    for st in ep["steps"]:
        ret += g * st["reward"]
        g *= m.discount
    assert ret == pytest.approx(ep["return"])
    for bad, msg in [(["--field", "--times", "1"], "--times needs a clock"), (["--from", "x=1,y=1", "--bilevel"], "--bilevel")]:
        rc, _, err = run("render", grid, *bad, "-o", tmp_path / "x.png")
        assert rc == 1 and msg in err
