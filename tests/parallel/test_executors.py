"""Executors without Dask: map_jobs (order, errors, dead workers, timeouts), shipped model sources,
spawned-process bi-level solves identical to threads, and ``mdpdsl study``."""

import json
import pickle
import shutil

import numpy as np
import pytest
import support.dist_helpers as H
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.errors import Diagnostic, MdpdslError
from mdpdsl.executors import DaskExecutor, ModelSource, make_executor, map_jobs, model_source
from mdpdsl.lower import compile_ir
from mdpdsl.solvers import solve
from mdpdsl.study import points, study

EXAMPLES = ROOT / "examples"

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def procs():
    ex = make_executor("processes", 2)
    yield ex
    ex.shutdown(cancel_futures=True)


def test_errors_survive_pickling():
    e = MdpdslError(Diagnostic("E804", "bad", hint="h", notes=("n",)), {"p": "text"})
    f = pickle.loads(pickle.dumps(e))
    assert f.diagnostics == e.diagnostics and f.sources == e.sources and str(f) == str(e)


def test_map_jobs_keeps_job_order_on_threads_and_processes(procs):
    assert map_jobs(H.square, range(10)) == [x * x for x in range(10)]
    assert map_jobs(H.square, range(10), procs) == [x * x for x in range(10)]
    assert map_jobs(H.square, [], procs) == []


def test_a_failing_job_is_named(procs):
    for ex in (None, procs):
        with pytest.raises(MdpdslError) as err:
            map_jobs(H.fail_on, [1, 2, 3, 4], ex, labels=["a", "b", "c", "d"])
        d = err.value.diagnostics[0]
        assert d.code == "E805" and "c failed on a worker" in d.message and "three is not allowed" in d.message


def test_a_dead_process_is_an_error_not_a_hang():
    ex = make_executor("processes", 1)
    try:
        with pytest.raises(MdpdslError) as err:
            map_jobs(H.die, [1, 2], ex, labels=["first", "second"], timeout=120)
        d = err.value.diagnostics[0]
        assert d.code == "E805" and "died or was lost" in d.message and "BrokenProcessPool" in d.message
    finally:
        ex.shutdown(cancel_futures=True)


def test_timeout_is_an_error():
    with pytest.raises(MdpdslError) as err:
        map_jobs(H.sleep, [0.0, 5.0], None, labels=["quick", "slow"], timeout=0.5)
    d = err.value.diagnostics[0]
    assert d.code == "E805" and "did not finish within 0.5 s" in d.message and "slow" in d.notes[0]


def test_executor_options_are_checked():
    with pytest.raises(MdpdslError) as err:
        make_executor("dsak")
    assert "did you mean 'dask'" in err.value.diagnostics[0].hint
    with pytest.raises(MdpdslError) as err:
        make_executor("processes", scheduler="tcp://127.0.0.1:8786")
    assert err.value.diagnostics[0].code == "E804"


def test_unreachable_scheduler_is_a_clear_error():
    pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install 'mdpdsl[dask]')")
    with pytest.raises(MdpdslError) as err:
        DaskExecutor.connect("tcp://127.0.0.1:9", connect_timeout=2)
    assert err.value.diagnostics[0].code == "E805" and "cannot reach the Dask scheduler" in err.value.diagnostics[0].message


def test_model_source_ships_data_files(tmp_path):
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    src = model_source(mir)
    assert set(src.files) == {"data/case010.csv"}
    assert src.files["data/case010.csv"] == (EXAMPLES / "data" / "case010.csv").read_bytes()
    # A worker without the caller's directory compiles from the shipped bytes alone.
    away = ModelSource(src.text, src.path, src.params, str(tmp_path / "nowhere"), src.files)
    a = mdpdsl.compile(mir.text, path=mir.path, base_dir=EXAMPLES)
    b = compile_ir(away.check())
    assert np.array_equal(a.P.data, b.P.data) and np.array_equal(a.R, b.R)
    # ... and without the files it cannot.
    with pytest.raises(MdpdslError) as err:
        ModelSource(src.text, src.path, src.params, str(tmp_path / "nowhere"), {}).check()
    assert err.value.diagnostics[0].code == "E502"


def _same_bilevel(a, b):
    assert a.value_at_init() == b.value_at_init()
    assert a.hl_value_at_init() == b.hl_value_at_init()
    assert len(a.lows) == len(b.lows)
    for la, lb in zip(a.lows, b.lows, strict=True):
        assert la.label == lb.label
        assert np.array_equal(la.policy.values, lb.policy.values)
        assert np.array_equal(la.policy.actions, lb.policy.actions)
        oa, ob = la.option, lb.option
        for f in ("reward", "duration", "stops"):  # the exact fidelity's options have no duration
            assert np.array_equal(getattr(oa, f, None), getattr(ob, f, None)), f
        if oa.end is None or ob.end is None:  # modelled lazily by the exact controller
            assert oa.end is None and ob.end is None
        else:
            assert (oa.end != ob.end).nnz == 0
        assert la.model.ir is la.spec.ir and lb.model.ir is lb.spec.ir


def test_bilevel_in_spawned_processes_is_identical(procs):
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": 8})
    a = derive(mir)
    a.solve()
    b = derive(mir, executor=procs)
    b.solve()
    _same_bilevel(a, b)


def test_a_low_level_error_on_a_worker_arrives_intact(procs, tmp_path):
    # A declared goal that no state satisfies: found by the worker that solves that low level.
    src = (EXAMPLES / "rover_visit.mdp").read_text()
    bad = src + "\ngoal[k in targets] : visited[k] and (k != 2 or x == N + 1)\n"
    f = tmp_path / "rover_bad.mdp"
    f.write_text(bad)
    shutil.copytree(EXAMPLES / "data", tmp_path / "data")
    bl = derive(mdpdsl.check_file(f), executor=procs)
    with pytest.raises(MdpdslError) as err:
        bl.solve()
    d = err.value.diagnostics[0]
    assert d.code == "E702" and "can never hold" in d.message
    assert any("while running the low-level solve of 2" in n for n in d.notes)


def test_points_are_the_cartesian_product():
    assert points({"N": [1, 2], "K": ["a", "b", "c"]}) == [
        {"N": 1, "K": "a"}, {"N": 1, "K": "b"}, {"N": 1, "K": "c"},
        {"N": 2, "K": "a"}, {"N": 2, "K": "b"}, {"N": 2, "K": "c"}]


def test_study_matches_one_solve_per_point(procs):
    rows = study(EXAMPLES / "rover_visit.mdp", {"N": [4, 6]}, backend="backward")
    again = study(EXAMPLES / "rover_visit.mdp", {"N": [4, 6]}, backend="backward", executor=procs)
    for r, q, n in zip(rows, again, (4, 6), strict=True):
        pol = solve(mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": n}), "backward")
        assert r["params"] == {"N": n} and r["states"] == pol.n_states
        assert r["value_at_init"] == pol.value_at_init() == q["value_at_init"]
        assert r["values_sha256"] == q["values_sha256"] and r["actions_sha256"] == q["actions_sha256"]
    assert rows[0]["values_sha256"] != rows[1]["values_sha256"]


def test_study_cli(cli, tmp_path):
    out = tmp_path / "rows.csv"
    r = cli("study", EXAMPLES / "slippery_grid.mdp", "--vary", "SLIP=0.1,0.2", "-p", "STEP=-0.04", "--backend", "vi",
            "-o", out)
    assert r.returncode == 0, r.stderr
    assert "0.1" in r.stdout and f"wrote {out}" in r.stdout
    lines = out.read_text().splitlines()
    assert lines[0].startswith("SLIP,states,value_at_init") and len(lines) == 3
    r = cli("study", EXAMPLES / "slippery_grid.mdp", "--vary", "SLIP=0.1,0.2", "--backend", "vi", "--json",
            "--executor", "processes", "--workers", "2")
    assert r.returncode == 0, r.stderr
    pts = json.loads(r.stdout)["points"]
    assert [p["params"] for p in pts] == [{"SLIP": "0.1"}, {"SLIP": "0.2"}]
    assert float(lines[1].split(",")[2]) == pts[0]["value_at_init"]
    # A bad point is named; the exit code is 1 and there is no traceback.
    r = cli("study", EXAMPLES / "slippery_grid.mdp", "--vary", "SLIP=0.1,0.7", "--backend", "vi")
    assert r.returncode == 1 and "while running the point SLIP=0.7" in r.stderr and "Traceback" not in r.stderr
    r = cli("study", EXAMPLES / "slippery_grid.mdp", "--vary", "SLIP=0.1", "-p", "SLIP=0.2")
    assert r.returncode == 1 and "both fixed" in r.stderr
