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

import contextlib
import os
import sys
from typing import Callable

from ..errors import MdpdslError, render
from .common import (
    EXIT_ERROR,
    EXIT_INTERNAL,
    Progress,
    emit_diagnostics_json,
    internal_error_message,
    parse_params,
)


def solve_mpi(args, report: Callable) -> int:
    """Solve on every rank of ``MPI.COMM_WORLD``; rank 0 calls ``report(args, mir, policy, backend, build_seconds)``.

    Returns
    -------
    int
        The exit code, the same on every rank (the largest any rank reached).
    """
    from ..solvers.mpi import world

    comm = world()
    rank = comm.Get_rank()
    if rank != 0:
        devnull = open(os.devnull, "w")
        sys.stdout = sys.stderr = devnull
    code = EXIT_ERROR
    try:
        code = _solve_and_report(comm, rank, args, report)
    except MdpdslError as exc:
        if rank == 0:
            if getattr(args, "json", False):
                emit_diagnostics_json(exc)
            sys.stderr.write(render(exc.diagnostics, exc.sources) + "\n")
        code = EXIT_ERROR
    except Exception as exc:  # rank 0 failed while reporting: a bug; the others wait below
        if rank != 0 or os.environ.get("MDPDSL_DEBUG"):
            raise
        sys.stderr.write(internal_error_message(exc))
        code = EXIT_INTERNAL
    from mpi4py import MPI

    return int(comm.allreduce(int(code), op=MPI.MAX))


def _solve_and_report(comm, rank: int, args, report: Callable) -> int:
    """The collective read and solve; rank 0's exit code from ``report``, 0 on the other ranks."""
    from ..compiler import check_file
    from ..lower import compile_ir
    from ..solvers.mpi import collective, guarded
    from ..solvers.registry import get_backend, solve

    # Deterministic checks (an unknown backend, a backend that cannot take the model) fail
    # identically on every rank; anything that may fail on some ranks only is agreed on.
    backend = get_backend(args.backend)
    mir = guarded(comm, lambda: collective(comm, check_file, args.file, parse_params(args.param),
                                           what="while reading the model"))
    build_seconds = 0.0
    with Progress(f"solving ({args.backend})") if rank == 0 else contextlib.nullcontext() as bar:
        if args.reachable:
            model = guarded(comm, lambda: collective(comm, compile_ir, mir, reachable=True, max_states=args.max_states,
                                                     what="while compiling the reachable model"))
            build_seconds = model.build_seconds
            policy = solve(model, args.backend, tol=args.tol, max_iter=args.max_iter, progress=bar)
        else:
            policy = solve(mir, args.backend, tol=args.tol, max_iter=args.max_iter, progress=bar,
                           max_states=args.max_states)
    return report(args, mir, policy, backend, build_seconds) if rank == 0 else 0
