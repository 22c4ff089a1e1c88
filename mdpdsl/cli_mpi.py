"""``mdpdsl solve FILE --backend mpi`` under ``mpiexec``: rank 0 reports, every rank exits with the same code.

- Non-root ranks write nothing: their ``sys.stdout``/``sys.stderr`` go to
  ``/dev/null`` (a rank that aborts still reports on the real stderr).
- Every step that can fail on some ranks only (reading the model and its
  data files, building rows) is agreed on collectively, so a bad model ends
  every rank with exit code 1 and one copy of the diagnostics.
- Rank 0's exit code (e.g. 3: not converged, or 1: the output file cannot be
  written) is shared with every rank at the end.
"""

from __future__ import annotations

import json
import os
import sys

from .cli import EXIT_ERROR, EXIT_INTERNAL, Progress, parse_params
from .errors import MdpdslError, render


def solve_mpi(args, report) -> int:
    from .compiler import check_file
    from .lower import compile_ir
    from .solvers.base import get_backend, solve
    from .solvers.mpi import collective, guarded, world

    comm = world()
    rank = comm.Get_rank()
    if rank != 0:
        devnull = open(os.devnull, "w")
        sys.stdout = sys.stderr = devnull
    code = EXIT_ERROR
    try:
        # Deterministic checks (an unknown backend, a backend that cannot take the model) fail
        # identically on every rank; anything that may fail on some ranks only is agreed on.
        backend = get_backend(args.backend)
        mir = guarded(comm, lambda: collective(comm, check_file, args.file, parse_params(args.param),
                                               what="while reading the model"))
        bar = Progress(f"solving ({args.backend})") if rank == 0 else None
        build_seconds = 0.0
        try:
            if args.reachable:
                model = guarded(comm, lambda: collective(comm, compile_ir, mir, reachable=True, max_states=args.max_states,
                                                         what="while compiling the reachable model"))
                build_seconds = model.build_seconds
                policy = solve(model, args.backend, tol=args.tol, max_iter=args.max_iter, progress=bar)
            else:
                policy = solve(mir, args.backend, tol=args.tol, max_iter=args.max_iter, progress=bar,
                               max_states=args.max_states)
        finally:
            if bar is not None:
                bar.close()
        code = report(args, mir, policy, backend, build_seconds) if rank == 0 else 0
    except MdpdslError as exc:
        if rank == 0:
            _render(args, exc)
        code = EXIT_ERROR
    except Exception as exc:  # rank 0 failed while reporting: a bug; the others wait below
        if rank != 0 or os.environ.get("MDPDSL_DEBUG"):
            raise
        sys.stderr.write(f"mdpdsl: internal error: {type(exc).__name__}: {exc}\n"
                         "This is a bug in mdpdsl. Set MDPDSL_DEBUG=1 to see the traceback, and please report it.\n")
        code = EXIT_INTERNAL
    from mpi4py import MPI

    return int(comm.allreduce(int(code), op=MPI.MAX))


def _render(args, exc: MdpdslError) -> None:
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps({"ok": False, "diagnostics": [d.to_json() for d in exc.diagnostics]}, indent=2) + "\n")
    sys.stderr.write(render(exc.diagnostics, exc.sources) + "\n")
