"""Speed-up and overhead of the distributed engines on this machine, as ratios to the local run.

    .venv/bin/python bench/distributed_bench.py            # both engines (about 2-4 minutes on 2 cores)
    .venv/bin/python bench/distributed_bench.py --quick    # smaller models
    .venv/bin/python bench/distributed_bench.py --only mpi

Dask (``--executor dask``, a LocalCluster of spawned worker processes on 127.0.0.1):

- a parameter study (``mdpdsl.parallel.study.study``) and the bi-level low-level solves,
  timed locally (thread pool, the default), with spawned processes and on Dask;
  the ratio is local time / engine time (> 1: faster than local);
- the per-sweep overhead: a sweep of tiny points (each solves in ~1 ms), whose
  time is almost all shipping jobs and results; printed per point, and as a
  ratio to the local sweep;
- what travels: bytes of one pickled job and one pickled result.

MPI (``mpiexec -n K``, K = 1, 2):

- ``mpi-backward`` vs the local streaming ``backward``, and ``mpi-vi`` vs the
  local ``numba`` value iteration (build + solve in both; the ratio is local / MPI);
- the per-sweep time of ``mpi-vi`` (one Bellman sweep + ghost exchange +
  residual reduction), and local sweep time / MPI sweep time;
- the launch overhead of ``mpiexec`` (process start, MPI init, imports).

Timings are medians of ``--repeat`` runs after one warm-up run.  Results of
every engine are checked to be identical to the local run (the script exits 1
if not).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
sys.path.insert(0, str(ROOT))


def median_time(fn, repeat):
    fn()  # warm-up (imports, JIT, worker start)
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def row(label, seconds, ref=None, note=""):
    ratio = "" if ref is None else f"{ref / seconds:7.2f}x"
    print(f"  {label:<44} {seconds:9.3f} s  {ratio:>8}  {note}")


# ---------------------------------------------------------------- Dask


def bench_dask(args):
    import mdpdsl
    from mdpdsl.bilevel import derive
    from mdpdsl.bilevel.core import LowLevelJob, run_low_level_job
    from mdpdsl.parallel.executors import make_executor, model_source
    from mdpdsl.parallel.study import StudyJob, run_study_job, study

    ok = True
    workers = args.workers
    t = time.perf_counter()
    dask = make_executor("dask", workers=workers)
    startup = time.perf_counter() - t
    procs = make_executor("processes", workers)
    try:
        print(f"\nDask: LocalCluster of {workers} spawned worker processes (start-up {startup:.2f} s); local = thread pool")
        Ns = [int(x) for x in args.study_n.split(",")]
        f = EXAMPLES / "rover_visit.mdp"

        def run_study(ex):
            return study(f, {"N": Ns}, backend="backward", executor=ex)

        t_loc, r_loc = median_time(lambda: run_study(None), args.repeat)
        t_pro, r_pro = median_time(lambda: run_study(procs), args.repeat)
        t_dsk, r_dsk = median_time(lambda: run_study(dask), args.repeat)
        same = [x["values_sha256"] for x in r_loc] == [x["values_sha256"] for x in r_pro] == [x["values_sha256"] for x in r_dsk]
        ok &= same
        print(f" parameter study: rover_visit N={','.join(map(str, Ns))} (backward), identical results: {same}")
        row("local (threads)", t_loc, t_loc)
        row(f"processes ({workers})", t_pro, t_loc)
        row(f"dask ({workers} workers)", t_dsk, t_loc)

        mir = mdpdsl.check_file(f, {"N": args.bilevel_n})

        def run_bl(ex):
            bl = derive(mir, executor=ex)
            bl.solve()
            return bl

        t_loc, a = median_time(lambda: run_bl(None), args.repeat)
        t_pro, b = median_time(lambda: run_bl(procs), args.repeat)
        t_dsk, c = median_time(lambda: run_bl(dask), args.repeat)
        same = all(np.array_equal(x.policy.values, y.policy.values) and np.array_equal(x.policy.values, z.policy.values)
                   for x, y, z in zip(a.lows, b.lows, c.lows, strict=True))
        ok &= same
        print(f" bi-level low-level solves: rover_visit N={args.bilevel_n}, {len(a.lows)} low levels, identical: {same}")
        row("local (threads)", t_loc, t_loc)
        row(f"processes ({workers})", t_pro, t_loc)
        row(f"dask ({workers} workers)", t_dsk, t_loc)

        tiny = EXAMPLES / "slippery_grid.mdp"
        slips = [f"{0.01 + 0.001 * i:.3f}" for i in range(args.tiny_points)]

        def run_tiny(ex):
            return study(tiny, {"SLIP": slips}, backend="vi", executor=ex)

        t_loc, _ = median_time(lambda: run_tiny(None), args.repeat)
        t_pro, _ = median_time(lambda: run_tiny(procs), args.repeat)
        t_dsk, _ = median_time(lambda: run_tiny(dask), args.repeat)
        n = len(slips)
        print(f" per-sweep overhead: {n} tiny points (slippery_grid, 24 states); ratio = local / engine")
        row("local (threads)", t_loc, t_loc, f"{t_loc / n * 1e3:.2f} ms per point")
        row(f"processes ({workers})", t_pro, t_loc, f"{t_pro / n * 1e3:.2f} ms per point")
        row(f"dask ({workers} workers)", t_dsk, t_loc, f"{t_dsk / n * 1e3:.2f} ms per point")

        src = model_source(mir)
        job = LowLevelJob(src.text, src.path, src.params, src.base_dir, 0, "backward", None, src.files)
        res = run_low_level_job(job)
        sjob = StudyJob(model_source(mir, params={}), {"N": args.bilevel_n})
        print(f" what travels: a low-level job {len(pickle.dumps(job)):,} B -> its result (matrices, policy, option model) "
              f"{len(pickle.dumps(res)):,} B; a study point {len(pickle.dumps(sjob)):,} B -> "
              f"{len(pickle.dumps(run_study_job(sjob))):,} B")
    finally:
        dask.shutdown()
        procs.shutdown()
    return ok


# ---------------------------------------------------------------- MPI


def mpi_worker(args):
    """Runs under mpiexec: warm up, then time one solve; rank 0 prints JSON."""
    import mdpdsl
    from mdpdsl.solvers import solve
    from mdpdsl.solvers.mpi import world

    comm = world()
    f = EXAMPLES / "rover_visit.mdp"
    solve(mdpdsl.check_file(f, {"N": args.mpi_n}), args.mpi_worker)  # warm-up: imports and JIT caches
    ts = []
    pol = None
    for _ in range(args.repeat):
        comm.Barrier()
        t = time.perf_counter()
        pol = solve(mdpdsl.check_file(f, {"N": args.mpi_n}), args.mpi_worker)
        comm.Barrier()
        ts.append(time.perf_counter() - t)
    if comm.Get_rank() == 0:
        np.save(args.out, np.concatenate([pol.values, pol.actions.astype(np.float64)]))
        print(json.dumps({"seconds": statistics.median(ts), "iterations": pol.iterations, "info": pol.info["mpi"]}))


def bench_mpi(args):
    import mdpdsl
    from mdpdsl.lower import compile_ir
    from mdpdsl.solvers import solve

    mpiexec = shutil.which("mpiexec", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    if mpiexec is None:
        print("\nMPI: mpiexec not found (pip install 'mdpdsl[mpi]'); skipped")
        return True
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    ok = True
    f = EXAMPLES / "rover_visit.mdp"
    mir = mdpdsl.check_file(f, {"N": args.mpi_n})
    from mdpdsl.lower import Lowering

    S = Lowering(mir).n_codes
    print(f"\nMPI: rover_visit N={args.mpi_n} ({S:,} states), times = check + build + solve inside the ranks; local = one process")
    t = time.perf_counter()
    subprocess.run([mpiexec, "-n", "2", sys.executable, "-c", "import mdpdsl.solvers.mpi as m; m.world()"], env=env,
                   check=True, capture_output=True, timeout=300)
    launch = time.perf_counter() - t
    # Every timed run checks the model afresh (the IR caches evaluations), locally and on the ranks.
    t_back, ref_b = median_time(lambda: solve(mdpdsl.check_file(f, {"N": args.mpi_n}), "backward"), args.repeat)

    def local_vi():
        return solve(compile_ir(mdpdsl.check_file(f, {"N": args.mpi_n})), "numba")

    t_vi, ref_v = median_time(local_vi, args.repeat)
    t_sweep_local = ref_v.seconds / ref_v.iterations
    for method, t_ref, ref, label in (("mpi-backward", t_back, ref_b, "backward (streamed)"),
                                      ("mpi-vi", t_vi, ref_v, "numba vi (compile + solve)")):
        print(f" {method} vs local {label}")
        row(f"local {label}", t_ref, t_ref, f"{ref.iterations} {'layers' if 'back' in method else 'sweeps'}")
        for n in (1, 2):
            out = Path(args.tmp) / f"mpi_{method}_{n}.npy"
            r = subprocess.run([mpiexec, "-n", str(n), sys.executable, __file__, "--mpi-worker", method,
                                "--mpi-n", str(args.mpi_n), "--repeat", str(args.repeat), "--out", str(out)],
                               env=env, capture_output=True, text=True, timeout=1200)
            if r.returncode != 0:
                print(r.stdout, r.stderr)
                return False
            res = json.loads(r.stdout.replace("\x1b[0m", "").strip().splitlines()[-1])
            got = np.load(out)
            same = np.array_equal(got, np.concatenate([ref.values, ref.actions.astype(np.float64)]))
            ok &= same
            info = res["info"]
            note = f"identical: {same}; build {info['build_seconds']:.2f} s, solve {info['solve_seconds']:.2f} s"
            if method == "mpi-vi":
                per = info["solve_seconds"] / res["iterations"]
                note += (f"; per sweep {per * 1e3:.2f} ms = {t_sweep_local / per:.2f}x local, ghosts/sweep "
                         f"{sum(info['ghost_values_per_sweep']):,}")
            else:
                note += f"; halo values {sum(info['ghost_values']):,}"
            row(f"mpiexec -n {n} {method}", res["seconds"], t_ref, note)
    print(f" mpiexec -n 2 launch overhead (start, MPI init, import): {launch:.2f} s")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["dask", "mpi"], default=None)
    ap.add_argument("--quick", action="store_true", help="smaller models")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--mpi-worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--mpi-n", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.mpi_worker:
        return mpi_worker(args)
    args.study_n = "10,12,14,16" if args.quick else "16,20,24,28"
    args.bilevel_n = 16 if args.quick else 30
    args.tiny_points = 40
    if args.mpi_n is None:
        args.mpi_n = 16 if args.quick else 36
    import tempfile

    print(f"distributed_bench on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
          f"(medians of {args.repeat} runs after a warm-up)")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        args.tmp = tmp
        if args.only in (None, "dask"):
            ok &= bench_dask(args)
        if args.only in (None, "mpi"):
            ok &= bench_mpi(args)
    print("\nall engines identical to the local run" if ok else "\nMISMATCH: an engine differed from the local run")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main() or 0)
