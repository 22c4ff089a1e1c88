"""Job functions for the executor tests: importable by spawned pool processes and Dask workers."""

import os
import time


def square(x):
    return x * x


def fail_on(x):
    if x == 3:
        raise ValueError("three is not allowed")
    return x


def die(x):
    """Kill the process running the job (as the OOM killer would)."""
    os._exit(17)


def slow_square_logging_pid(job):
    """Append this process's pid to a file, wait, then return the square (for killing a worker mid-job)."""
    path, x, seconds = job
    with open(path, "a") as f:
        f.write(f"{os.getpid()}\n")
    time.sleep(seconds)
    return x * x


def sleep(seconds):
    time.sleep(seconds)
    return seconds
