"""What every command of the ``mdpdsl`` command line shares.

Exit codes:

====  =====================================================================
0     success
1     the model, a data file, a state or an option is wrong (diagnostics printed)
2     the command line itself is malformed (usage printed by argparse)
3     a solver stopped before reaching its tolerance (result written, warning printed)
70    internal error (a bug in mdpdsl; set MDPDSL_DEBUG=1 for the traceback)
130   interrupted (Ctrl-C)
143   terminated (SIGTERM; temporary files are removed as on Ctrl-C)
====  =====================================================================

Also here: the :func:`command` registry, the argument helpers shared by
several commands (:func:`add_model_args`, :func:`parse_params`,
:func:`add_executor_args`, :func:`add_max_states_arg`, :func:`add_force_arg`,
the argparse types that validate numbers), the rules for output files
(:data:`OUTPUT_RULES`, :func:`check_outputs`), JSON output
(:func:`emit_json`), the :class:`Progress` bar, and the memory guard that
refuses a solve before it allocates (:func:`check_solve_memory`).  Command
modules import from here and from the library, never from each other's
private names.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import time
from typing import Callable, Optional, Sequence

from ..errors import Diagnostic, MdpdslError
from ..files import check_output, dumps_json

__all__ = [
    "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_NOT_CONVERGED", "EXIT_INTERNAL", "EXIT_INTERRUPTED",
    "COMMANDS", "command", "parse_params", "peak_memory_mb", "emit_json", "emit_diagnostics_json",
    "internal_error_message", "Progress", "add_model_args", "add_executor_args", "add_max_states_arg", "max_states",
    "fmt_count", "check_solve_memory", "EXIT_TERMINATED", "CommandLineParams", "positive_int", "seed_value",
    "tolerance", "add_force_arg", "check_outputs", "FORCE_HINT", "OUTPUT_RULES", "executor_choice", "refuse_without",
    "memory_size", "stat_text", "add_data_root_arg", "data_root", "OPTION_RULES", "check_built_memory",
]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NOT_CONVERGED, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 70, 130
EXIT_TERMINATED = 143

#: How the command line treats the files it writes (also in ``docs/cli.md``, generated from this text).
OUTPUT_RULES = """\
Every file mdpdsl writes (`-o`, `--csv`, `--graph`, `--actions-dir`, the files of `export`, `render`, `experiment`
and `study`) is written to a temporary file in the same directory and then moved over the target, so an
interrupted or failed write (Ctrl-C, SIGTERM, a full disk) leaves the old file as it was and no temporary file behind.

- **Inputs are never overwritten**: a command refuses to write to its model file, the data files the model loads
  or a policy it reads, also with `--force` (`error[E803]: refusing to overwrite ...: it is an input of this command`).
- **Existing files are kept**: a command refuses to replace a file that exists unless it is given `--force`
  (`experiment --resume` continues a run in its directory, replacing that run's files).
- **File modes**: a new file gets the mode your umask gives (`0666 & ~umask`, usually `0644`); a replaced file keeps
  its mode.
- Paths that cannot be written (an existing directory where a file is expected, a device or FIFO, a missing or
  read-only directory) are `E803` diagnostics, checked before the work starts where the path is known.
- `--json` output is standard JSON: a value that is not a finite number (NaN, infinity, an undefined standard
  deviation) is `null`.
- Data files: `load "..."` reads the path it is given, relative to the model's directory, and follows `..`,
  absolute paths and symbolic links with your rights, as any local program does.  For models you do not trust,
  `mdpdsl lsp --data-root DIR` and `mdpdsl study --data-root DIR` refuse (`E806`) every data file that does not
  resolve inside `DIR`.
"""

#: How the command line checks option values (also in ``docs/cli.md``).
OPTION_RULES = """\
- Counts (`-n`, `--max-iter`, `--max-steps`, `--workers`, `--sims`, `--repeat`) are whole numbers >= 1, seeds
  whole numbers >= 0, `--tol` a finite number > 0; `--max-states` and `--max-memory` take a positive size or
  `none` (also `inf`, `unlimited`) for no limit.  Anything else is a usage error (exit 2).
- Options that only mean something with another one are refused (`E804`), not silently ignored: `--fidelity`,
  `--executor`, `--scheduler` and `compile --graph` need `--bilevel`; `--actions-dir` needs the streamed
  backward solve (`--backend backward` without `--reachable`); `--scheduler` needs `--executor dask`.
- A parameter given twice (`-p N=3 -p N=4`), a state component given twice (`--at age=1,age=2`) and an empty
  state (`--at ""`) are refused (`E804`, `E802`).
"""

#: The hint of the diagnostic that refuses to replace an existing output.
FORCE_HINT = "pass --force to replace it, or choose another name"

#: Command functions by subcommand name, filled by :func:`command`.
COMMANDS: dict[str, Callable] = {}


def command(name: str):
    """Register the decorated ``fn(args) -> exit code`` as the function of subcommand ``name``."""

    def deco(fn):
        COMMANDS[name] = fn
        return fn

    return deco


# ---------------------------------------------------------------- arguments


def add_model_args(p: argparse.ArgumentParser) -> None:
    """The model file and its repeatable ``-p NAME=VALUE`` overrides (read them with :func:`parse_params`)."""
    p.add_argument("file", help="the .mdp model file")
    p.add_argument("-p", "--param", action="append", metavar="NAME=VALUE", default=[],
                   help="override a parameter (repeatable), e.g. -p N=50")


class CommandLineParams(dict):
    """Parameter overrides given as ``-p NAME=VALUE``: the resolver's messages spell them that way."""

    @staticmethod
    def spell(name: str, raw: object) -> str:
        return f"-p {name}={raw}"


def parse_params(items: Optional[Sequence[str]]) -> CommandLineParams:
    """``["N=50", "T=8"]`` -> ``{"N": "50", "T": "8"}`` (values stay text; the resolver types them).

    Raises
    ------
    MdpdslError
        ``E804`` for an item without ``=``, with an empty name, or naming a parameter given before.
    """
    out = CommandLineParams()
    for item in items or ():
        if "=" not in item:
            raise MdpdslError(Diagnostic("E804", f"-p {item}: expected NAME=VALUE", hint="for example -p N=50"))
        name, value = item.split("=", 1)
        name = name.strip()
        if not name:
            raise MdpdslError(Diagnostic("E804", f"-p {item}: the parameter name is empty"))
        if name in out:
            raise MdpdslError(Diagnostic("E804", f"-p {name} is given twice ({name}={out[name]} and {name}={value.strip()})",
                                         hint="give each parameter once"))
        out[name] = value.strip()
    return out


def add_executor_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--executor`` and ``--scheduler``; ``what`` says what runs there (read them with :func:`executor_choice`)."""
    p.add_argument("--executor", default=None, choices=["local", "threads", "processes", "dask"],
                   help=f"{what} (default local: a thread pool; "
                        "processes: spawned processes; dask: a Dask cluster, see --scheduler)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="with --executor dask: the Dask scheduler (default: start a local cluster on 127.0.0.1)")


def executor_choice(args) -> str:
    """The ``--executor`` asked for (default ``local``); ``E804`` for ``--scheduler`` without ``--executor dask``."""
    kind = getattr(args, "executor", None) or "local"
    if getattr(args, "scheduler", None) is not None and kind != "dask":
        raise MdpdslError(Diagnostic("E804", f"--scheduler only applies to --executor dask (not '{kind}')",
                                     hint="add --executor dask, or drop --scheduler"))
    return kind


def refuse_without(args, flag: str, *options: str) -> None:
    """``E804`` when one of ``options`` (attribute names, given unless ``None``) is set but ``flag`` is not.

    Options that only matter with ``--bilevel`` (``--fidelity``, ``--executor``, ...) are refused
    without it rather than silently ignored.
    """
    if getattr(args, flag.lstrip("-").replace("-", "_"), False):
        return
    for name in options:
        value = getattr(args, name, None)
        if value is not None and value is not False:  # 0 is given (``--rollout 0``), though 0 == False
            option = "--" + name.replace("_", "-")
            raise MdpdslError(Diagnostic("E804", f"{option} only applies with {flag}",
                                         hint=f"add {flag}, or drop {option}"))


#: Words that mean "no limit" to ``--max-states`` and ``--max-memory``.
NO_LIMIT = ("none", "inf", "unlimited")


def max_states(value: str) -> Optional[int]:
    """The argparse type of ``--max-states``: a positive count, or ``none``/``inf``/``unlimited`` for no limit."""
    if value.strip().lower() in NO_LIMIT:
        return None
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{value}' is not a number of states (or 'none' for no limit)") from None
    if not math.isfinite(v) or v != int(v) or v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive whole number of states (or 'none' for no limit), not '{value}'")
    return int(v)


def add_max_states_arg(p: argparse.ArgumentParser, help: str) -> None:
    """``--max-states N`` (default 50,000,000) with the command's own ``help``."""
    p.add_argument("--max-states", type=max_states, default=50_000_000, metavar="N", help=help)


def _whole_number(value: str, lowest: int, too_low: str) -> int:
    """``value`` as an int for argparse; ``too_low`` (formatted with ``v``) when it is below ``lowest``."""
    try:
        v = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{value}' is not a whole number") from None
    if v < lowest:
        raise argparse.ArgumentTypeError(too_low.format(v=v))
    return v


def positive_int(value: str) -> int:
    """The argparse type of counts (``-n``, ``--max-iter``, ``--workers``, ...): a whole number >= 1."""
    return _whole_number(value, 1, "must be at least 1, not {v}")


def nonnegative_int(value: str) -> int:
    """The argparse type of counts that may be zero (``--alternatives``): a whole number >= 0."""
    return _whole_number(value, 0, "must be at least 0, not {v}")


def seed_value(value: str) -> int:
    """The argparse type of ``--seed``: a whole number >= 0 (what numpy's generators take)."""
    return _whole_number(value, 0, "a seed is a whole number >= 0, not {v}")


def tolerance(value: str) -> float:
    """The argparse type of ``--tol``: a finite number > 0."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{value}' is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"a tolerance is a finite number > 0, not '{value}'")
    return v


def add_data_root_arg(p: argparse.ArgumentParser, when: str) -> None:
    """``--data-root DIR``: data files must resolve inside DIR (read it with :func:`data_root`)."""
    p.add_argument("--data-root", metavar="DIR", default=None,
                   help=f"{when}: refuse (E806) data files that do not resolve inside DIR, after '..' and symbolic "
                        "links (default: models may load any file you can read)")


def data_root(args) -> "str | None":
    """The ``--data-root`` directory, checked to exist (``E803`` otherwise); ``None`` when not given."""
    root = getattr(args, "data_root", None)
    if root is None:
        return None
    if not os.path.isdir(root):
        raise MdpdslError(Diagnostic("E803", f"--data-root {root}: no such directory"))
    return root


def add_force_arg(p: argparse.ArgumentParser) -> None:
    """``--force``: replace output files that exist (never the command's inputs)."""
    p.add_argument("--force", action="store_true",
                   help="replace output files that already exist (inputs are never overwritten)")


def check_outputs(*paths) -> None:
    """Refuse (``E803``) before the work starts when an output cannot or may not be written (``None``s skipped)."""
    for path in paths:
        if path is not None:
            check_output(path, probe=True)


def memory_size(text: str) -> float:
    """The argparse type of ``--max-memory``: ``8G``, ``512M``, ... in bytes, or ``none``/``inf``/``unlimited``."""
    from ..parallel.memory import parse_size

    if text.strip().lower() in NO_LIMIT:
        return math.inf
    try:
        size = parse_size(text)
    except Exception:
        raise argparse.ArgumentTypeError(f"'{text}' is not a memory size (e.g. 8G, 512M; 'none' for no limit)") from None
    if size < 1:
        raise argparse.ArgumentTypeError(f"must be a positive memory size (e.g. 8G; 'none' for no limit), not '{text}'")
    return size


# ---------------------------------------------------------------- output


def stat_text(value: Optional[float], spec: str) -> str:
    """``value`` formatted with ``spec``, or ``n/a`` where it is undefined (NaN or ``None``, e.g. the std of one episode)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return format(value, spec)


def episode_stats_text(res) -> str:
    """``mean M, std S, stderr E`` of a simulation result (``n/a`` where undefined, see :func:`stat_text`)."""
    return f"mean {res.mean:.6g}, std {stat_text(res.std, '.6g')}, stderr {stat_text(res.stderr, '.3g')}"


def fmt_count(n: int) -> str:
    """``1234567`` -> ``1,234,567``."""
    return f"{n:,}"


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far, in MiB.

    Read from ``VmHWM`` in ``/proc/self/status`` where there is one: Linux
    carries ``ru_maxrss`` over ``fork`` and ``exec``, so a process started
    by a large one (a benchmark, a test runner) would report its parent's peak.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def emit_json(obj) -> None:
    """Print ``obj`` as indented JSON on stdout (numpy values included)."""
    sys.stdout.write(dumps_json(obj) + "\n")


def emit_diagnostics_json(exc: MdpdslError) -> None:
    """Print a failure as ``{"ok": false, "diagnostics": [...]}`` on stdout (the ``--json`` form of an error)."""
    emit_json({"ok": False, "diagnostics": [d.to_json() for d in exc.diagnostics]})


def internal_error_message(exc: BaseException) -> str:
    """What the user sees instead of a traceback when mdpdsl has a bug."""
    return (f"mdpdsl: internal error: {type(exc).__name__}: {exc}\n"
            "This is a bug in mdpdsl. Set MDPDSL_DEBUG=1 to see the traceback, and please report it.\n")


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal.

    Call it as ``progress(done, total, note)``.  Use it as a context manager:
    the line is cleared when the block ends, also when it ends with an
    exception::

        with Progress("solving") as progress:
            solve(model, progress=progress)
    """

    def __init__(self, label: str, enabled: Optional[bool] = None):
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.drawn = False

    def __call__(self, done: float, total: float = 0, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1 and (not total or done < total):
            return
        self.last = now
        elapsed = now - self.t0
        if total:
            frac = min(max(done / total, 0.0), 1.0)
            width = 28
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            line = f"\r{self.label} [{bar}] {frac * 100:5.1f}% {elapsed:6.1f}s {note}"
        else:
            line = f"\r{self.label} {done:g} {elapsed:6.1f}s {note}"
        sys.stderr.write(line[:120].ljust(80))
        sys.stderr.flush()
        self.drawn = True

    def close(self) -> None:
        """Clear the bar's line, if it drew one (calling it again does nothing)."""
        if self.enabled and self.drawn:
            sys.stderr.write("\r" + " " * 100 + "\r")
            sys.stderr.flush()
            self.drawn = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


# ---------------------------------------------------------------- guards


def check_solve_memory(mir, backend: str, streamed: bool, limit, can_stream: bool = True) -> None:
    """Refuse (E601) before allocating when the estimated peak memory exceeds ``limit``.

    ``limit`` is in bytes (``None``: 80% of this machine's RAM).  The
    diagnostic suggests the ways of solving that would fit: streaming the
    clock layers (``--backend backward``) or the bi-level split.
    """
    from ..parallel.memory import check_memory, estimate, physical_memory

    limit = int(0.8 * physical_memory()) if limit is None else limit
    kind = ("matrixfree" if backend == "matrixfree" else "backward-streamed") if streamed else (
        "bilevel" if backend == "bilevel" else backend)
    est = estimate(mir, kind)
    if est.bytes <= limit:
        return
    alternatives = []
    if can_stream and kind != "backward-streamed" and mir.clock is not None:
        alternatives.append(f"--backend backward (streams clock layers: ~{estimate(mir, 'backward-streamed').text().split(' (')[0]})")
    if kind != "bilevel":
        try:
            alternatives.append(f"--bilevel (~{estimate(mir, 'bilevel').text().split(' (')[0]})")
        except Exception:  # the model has no bi-level split: suggest the others
            pass
    alternatives.append(_smaller_model(mir))
    check_memory(est, limit, "try " + ", or ".join(alternatives))


def _smaller_model(mir) -> str:
    """How to make this model smaller: fewer targets or a smaller grid only where it has them."""
    ways = []
    if mir.goal_set is not None or any(c.tag == "tracking" and c.index_set for c in mir.components):
        ways.append("fewer targets")
    if any(c.tag == "telemetry" for c in mir.components):
        ways.append("a smaller grid")
    if mir.params:
        ways.append("parameter values that give fewer states (-p)")
    return " or ".join(ways) if ways else "a model with fewer states"
def check_built_memory(model, backend: str, limit) -> None:
    """Refuse (E601) to solve a built model (a ``--reachable`` build) whose estimated peak memory exceeds ``limit``.

    The estimate counts the states really built, not the full product
    (:func:`mdpdsl.parallel.memory.estimate_built`).
    """
    from ..parallel.memory import check_memory, estimate_built, physical_memory

    limit = int(0.8 * physical_memory()) if limit is None else limit
    check_memory(estimate_built(model, backend), limit, "try fewer reachable states (a smaller model), or --bilevel")
