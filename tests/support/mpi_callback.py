"""Run under mpiexec by the MPI tests: rank 1 fails in its progress callback (raise, or SIGKILL itself),
or every rank asks for the whole policy (gather)."""

import os
import signal
import sys

import mdpdsl
from mdpdsl.solvers import solve
from mdpdsl.solvers.mpi import world

comm = world()
how, backend, path = sys.argv[1], sys.argv[2], sys.argv[3]


def progress(done, total):
    if comm.Get_rank() == 1 and done == 2:
        if how == "raise":
            raise RuntimeError("boom in a progress callback")
        os.kill(os.getpid(), signal.SIGKILL)


if how == "gather":  # every rank gets the whole policy
    policy = solve(mdpdsl.check_file(path, {"N": "8"}), backend, gather="all")
    print("rank", comm.Get_rank(), "value", repr(policy.value_at_init()), policy.n_states, flush=True)
    sys.exit(0)
policy = solve(mdpdsl.check_file(path, {"N": "8"}), backend, progress=progress)
print("rank", comm.Get_rank(), "finished")
