"""Dask executor on a real LocalCluster (2 spawned worker processes on 127.0.0.1).

Results must be identical to the local (thread-pool) run; a job that raises,
or a worker that dies, must surface as an MdpdslError — not a hang and not a
wrong answer.  Skipped only when the optional extra is missing.
"""

import json
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from support.paths import ROOT

distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install 'mdpdsl[dask]')")

import support.dist_helpers as H  # noqa: E402
from test_executors import _same_bilevel  # noqa: E402

import mdpdsl  # noqa: E402
from mdpdsl.bilevel import derive  # noqa: E402
from mdpdsl.errors import MdpdslError  # noqa: E402
from mdpdsl.executors import DaskExecutor, map_jobs  # noqa: E402
from mdpdsl.study import study  # noqa: E402

EXAMPLES = ROOT / "examples"

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def client():
    import dask

    # One retry after a worker dies (the default is 3), so the killed-worker tests stay fast.
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None)
    c = distributed.Client(cluster)
    c.wait_for_workers(2, timeout=120)
    yield c
    c.close()
    cluster.close()


def test_cluster_is_real_and_local(client):
    info = client.scheduler_info()
    assert len(info["workers"]) == 2
    assert all(addr.startswith("tcp://127.0.0.1:") for addr in info["workers"])
    import os

    pids = set(client.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids


def test_bilevel_on_dask_is_identical_to_local(client):
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {"N": 8})
    a = derive(mir)
    a.solve()
    b = derive(mir, executor=client)  # a Client is accepted as it is
    b.solve()
    _same_bilevel(a, b)


def test_cli_bilevel_with_a_scheduler_address(client, cli):
    addr = client.scheduler.address
    local = cli("solve", EXAMPLES / "rover_visit.mdp", "-p", "N=6", "--bilevel", "--json")
    remote = cli("solve", EXAMPLES / "rover_visit.mdp", "-p", "N=6", "--bilevel", "--json", "--executor", "dask",
                 "--scheduler", addr)
    assert local.returncode == 0 and remote.returncode == 0, remote.stderr
    a, b = json.loads(local.stdout), json.loads(remote.stdout)
    assert a["value_at_init"] == b["value_at_init"] and a["hl_value_at_init"] == b["hl_value_at_init"]
    r = cli("solve", EXAMPLES / "rover_visit.mdp", "--bilevel", "--scheduler", addr)
    assert r.returncode == 1 and "--scheduler only applies to --executor dask" in r.stderr


def test_study_on_dask_is_identical_to_local(client, cli):
    a = study(EXAMPLES / "rover_visit.mdp", {"N": [4, 7]}, backend="backward")
    b = study(EXAMPLES / "rover_visit.mdp", {"N": [4, 7]}, backend="backward", executor=client)
    for x, y in zip(a, b, strict=True):
        for k in ("params", "states", "value_at_init", "iterations", "values_sha256", "actions_sha256"):
            assert x[k] == y[k], k
    r = cli("study", EXAMPLES / "slippery_grid.mdp", "--vary", "SLIP=0.1,0.15,0.2", "--backend", "vi", "--json",
            "--executor", "dask", "--scheduler", client.scheduler.address)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["points"]
    mine = study(EXAMPLES / "slippery_grid.mdp", {"SLIP": ["0.1", "0.15", "0.2"]}, backend="vi")
    assert [x["values_sha256"] for x in rows] == [x["values_sha256"] for x in mine]


def test_a_model_error_on_a_worker_is_the_model_error(client):
    with pytest.raises(MdpdslError) as err:
        study(EXAMPLES / "slippery_grid.mdp", {"SLIP": ["0.1", "0.7"]}, backend="vi", executor=client)
    d = err.value.diagnostics[0]
    assert d.code == "E402" and "outside [0, 1]" in d.message
    assert any("while running the point SLIP=0.7" in n for n in d.notes)


def test_a_failing_job_is_named(client):
    with pytest.raises(MdpdslError) as err:
        map_jobs(H.fail_on, [1, 2, 3], client, labels=["a", "b", "c"], timeout=120)
    assert "c failed on a worker: ValueError: three is not allowed" in err.value.diagnostics[0].message


def test_identical_jobs_are_separate_tasks(client):
    # pure=False: resubmitting the same job runs it again (no cached result or error is reused).
    assert map_jobs(H.square, [3, 3, 3], client) == [9, 9, 9]
    ex = DaskExecutor(client)
    futs = [ex.submit(H.square, 2) for _ in range(2)]
    assert [f.result(timeout=60) for f in futs] == [4, 4]
    ex.shutdown()  # does not close a client it did not create
    assert client.status == "running"


def test_a_job_that_kills_its_worker_is_an_error_not_a_hang(client):
    t0 = time.monotonic()
    with pytest.raises(MdpdslError) as err:
        map_jobs(H.die, [1], client, labels=["the doomed job"], timeout=180)
    d = err.value.diagnostics[0]
    assert d.code == "E805" and "the worker running the doomed job died or was lost" in d.message
    assert "KilledWorker" in d.message
    assert time.monotonic() - t0 < 170
    client.wait_for_workers(2, timeout=120)  # the nannies restart the workers


def test_a_worker_killed_mid_job_gives_the_right_answer_or_an_error(client, tmp_path):
    import os
    import signal

    client.wait_for_workers(2, timeout=120)
    log = tmp_path / "pids.txt"
    log.touch()
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(map_jobs, H.slow_square_logging_pid, [(str(log), 12, 3.0)], client, timeout=180)
        deadline = time.monotonic() + 60
        while not log.read_text().strip() and time.monotonic() < deadline:
            time.sleep(0.05)
        victim = int(log.read_text().split()[0])
        os.kill(victim, signal.SIGKILL)
        try:
            result = fut.result(timeout=200)
        except MdpdslError as exc:  # also acceptable: a clear error
            assert exc.diagnostics[0].code == "E805"
        else:
            assert result == [144]  # the scheduler re-ran the job on a live worker
            pids = [int(p) for p in log.read_text().split()]
            assert len(pids) == 2 and pids[1] != victim
    client.wait_for_workers(2, timeout=120)
