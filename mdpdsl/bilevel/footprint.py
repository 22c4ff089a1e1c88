"""The peak memory of a bi-level solve, estimated from the split's sizes before anything is allocated.

The ``exact`` fidelity (:mod:`.exact`) keeps, per process:

- the interpreter, numpy and, with the numba engine (:mod:`.engines`), numba with its LLVM (a fixed base,
  :data:`NUMPY_PROCESS_BASE_BYTES` for the numpy engine, whose low levels are solved a block of clock
  layers at a time, counted too; :data:`NUMBA_BASE_BYTES` for numba: what numba's set-up leaves
  resident once llvmlite's clean library pages are released (:mod:`mdpdsl.lower.llvmpages`), plus, while
  the flat step loads every cached kernel of the solve, :data:`KERNEL_LOAD_BYTES` of LLVM code mapped back
  in; and never less than :data:`NUMBA_SETUP_PEAK_BYTES`, the resident set while numba is set up, before
  the release; the exact fidelity imports neither scipy nor networkx);
- the factored flat step (:class:`~.kernels.FlatStep`): per telemetry state
  ``z``, action ``a``, outcome ``i`` and digit ``v`` a probability, the next
  telemetry index and every target's next digit, plus rewards, masks and event
  flags per ``(z, a)``; while it is filled, one chunk of the flat block
  evaluator;
- per option (each target's ``continue``, ``finish``, the ``next`` options
  and, where affordable, the ``k, then j`` pairs) a policy and a stop flag per
  low-level state; the high level's own options also a reward, a row pointer
  and their end distributions where they run (a target's options stop where
  nothing of the target is left); the ``continue`` options their values;
- the high level's tables (dense up to :func:`~.exact.dense_limit`).

The end distributions' size depends on the dynamics.  Where every action
has one outcome an option state has at most one end, and that is counted;
where outcomes branch, the ends of one state spread over the arrival times
and resources, and grow with the horizon: :data:`ENDS_PER_CLOCK2` times the
square of the clock's size per state is counted, an allowance fitted to
the helicopter (0.64, 4.2 and 13.4 ends per state at 26, 62 and 102 clock
values) and above every example's.  Stochastic models also discover more
decision points and controller states: a hashed high level gets
:data:`KEY_BYTES_STOCHASTIC` bytes per possible key on top of a fixed
16 MB.  :func:`estimate_bilevel` is used by
:func:`mdpdsl.parallel.memory.estimate` (``"bilevel"``), so ``E601`` refuses a
split that would not fit.  Not counted: the first solve with a cold numba
cache compiles the kernels it uses for the model's array types (once per
machine and set of types; LLVM then takes up to ~250 MB more).

With the numpy engine the parts add up.  With the numba engine they do not: its phases free what they
made before the next one allocates (large blocks mapped on their own, the heap trimmed between phases:
:mod:`mdpdsl.lower.heap`), so the estimate is the process, the flat step and the largest phase's own
arrays (see :func:`_numba_parts`).
"""

from __future__ import annotations

import numpy as np

from ..ir import outcome_slots
from .exact import KEEP_FREED_MAX_ENTRIES

__all__ = ["estimate_bilevel", "PROCESS_BASE_BYTES", "NUMBA_BASE_BYTES", "KERNEL_LOAD_BYTES", "NUMBA_SETUP_PEAK_BYTES", "NUMPY_PROCESS_BASE_BYTES", "ENDS_PER_CLOCK2",
           "KEY_BYTES_STOCHASTIC", "KEY_BYTES_DETERMINISTIC", "DETERMINISTIC_KEYS_PER_TARGET_STATE"]

#: Resident memory of a numba-engine process while its kernels load, its data aside (interpreter, numpy,
#: numba, LLVM): :data:`NUMBA_BASE_BYTES` plus :data:`KERNEL_LOAD_BYTES` (``python bench/llvm_pages_bench.py``;
#: both depend on the page cache).
PROCESS_BASE_BYTES = 145 << 20
#: ... of which what numba's set-up leaves resident once llvmlite's clean library pages are released
#: (:mod:`mdpdsl.lower.llvmpages`): ~85 MB, the process's base in every phase after the flat step.
NUMBA_BASE_BYTES = 85 << 20
#: ... and LLVM's code the cached kernels' loads map back in: 35-55 MB measured over the flat step (whose
#: phase loads them all, :func:`.exact.load_kernels`), with some margin for the page cache.
KERNEL_LOAD_BYTES = PROCESS_BASE_BYTES - NUMBA_BASE_BYTES
#: The resident set while numba is set up, before llvmlite's pages are released (LLVM's static constructors
#: make most of its library resident: 180-190 MB measured), the least a numba-engine solve peaks at.
NUMBA_SETUP_PEAK_BYTES = 195 << 20
#: The process base with the numpy engine (:mod:`.engines`): the interpreter, numpy and the compiler, no numba
#: (the smallest example, rover_visit N=10, peaked at 50.2-51.1 MB with ~5.3 MB of data counted in the other
#: parts).
NUMPY_PROCESS_BASE_BYTES = 47 << 20
#: The numpy engine's low levels are solved a block of clock layers at a time: (state, action, outcome)
#: elements per block (``nplow._BLOCK_ELEMS``) and the bytes each takes while the block is set up.
_NUMPY_BLOCK_ELEMS = 1 << 20
_NUMPY_BLOCK_BYTES = 40
#: End-distribution entries per option state per squared clock size where outcomes branch (see above).
ENDS_PER_CLOCK2 = 0.0016
#: Hashed high-level tables and lazily modelled controller options, per possible key, where outcomes branch.
KEY_BYTES_STOCHASTIC = 8
#: The same where every action has one outcome (fewer keys are visited: measured 1.3 bytes per key on
#: rover_targets with 10 targets, 53.8 M keys, where the tables grew to ~85 MB).
KEY_BYTES_DETERMINISTIC = 2
#: A deterministic hashed split counts at most this many keys per telemetry state and target: measured, the
#: high level and the controller reached 0.73 (``rover_targets`` K=10, T=20: 38 k of 54 M keys), 1.8 (K=5)
#: and 1.1 (K=3) decision points per telemetry state, not a share of the keys.
DETERMINISTIC_KEYS_PER_TARGET_STATE = 4
#: Rows of the flat block evaluator alive at once while the flat step is filled (see ``exact.flat_step``),
#: and the bytes each keeps per action and outcome.
_BLOCK_ROWS = 1 << 18
_BLOCK_BYTES = 200
#: The same with the numpy engine, which decodes only the live successors (``nplow.fill_step``): per action
#: and outcome, and per row (the evaluator's values of the model's expressions); fitted to the flat step's
#: peak on seven examples (helicopter, rover_visit N=10, 20 and 30, rover_measure with N=20 and 30,
#: rover_measure_drill: the whole estimate 1.06-1.33x of the measured peak, ``python bench/bilevel_memory_bench.py`` and three runs each).
#: A small numpy-engine split's heap keeps what it frees, partly on huge pages (``exact.KEEP_FREED_MAX_ENTRIES``):
#: measured 3-7 MB more at the peak (helicopter, rover_visit N=10 and 20, rover_measure, rover_measure_drill).
KEPT_HEAP_BYTES = 4 << 20
_NUMPY_SLOT_BYTES = 36
_NUMPY_ROW_BYTES = 600


def _size(m, cids) -> float:
    return float(np.prod([m.components[c].size for c in cids], dtype=np.float64))


def _options(nZ, ys, cont, with_next, eager, every, ends_per_state, numpy_engine, workers) -> tuple:
    """Bytes of the options' arrays and of building them (see :func:`estimate_bilevel`): ``ends_per_state``
    where outcomes branch, else None (at most one end per row)."""
    # The high level's options have a row (reward, row pointer, ends) where they run: a target's option stops
    # at least at the digit where nothing of the target is left, finish only where the flat model ends.
    running = [nZ * max(1.0, y - 1) for y in ys] + [nZ]
    rows = sum(running[:-1]) * (2 if with_next else 1) + nZ
    ends = eager * ends_per_state if ends_per_state is not None else rows
    # stop per state, a row rank per 16 states (the numpy engine: a row per state), reward and row pointer per
    # row, the joined ends (telemetry, digit, weight).
    options = every * 1 + eager * (8 if numpy_engine else 0.5) + rows * (8 + 4) + ends * 13
    # The option models' scratch (one option per worker at a time: per state a row number, a weight and a
    # mark, per row a start and its ends in a buffer; the numpy engine's keeps its rows per state while it
    # runs, a layer's temporaries besides), each option's ends (local state, weight) until they are joined,
    # and the joined policy (made while the low levels' own arrays still exist).
    per_state = 40 if numpy_engine else 16
    largest = sorted(range(len(cont)), key=lambda i: -cont[i])[:max(1, workers)]
    build = sum(cont[i] * per_state + running[i] * 20 for i in largest) + ends * 12 + every * 2
    return options, build


def estimate_bilevel(dec, workers: int = 2, engine: str = "auto") -> dict:
    """Estimated peak bytes of ``derive(...).solve()`` and the controller's evaluation, by part.

    Parameters
    ----------
    dec:
        The :class:`~.structure.Decomposition` (from the tags; nothing is built).
    workers:
        This machine's cores: the thread pool solves up to ``min(K + 1, workers)`` low levels at once.
    engine:
        The engine the split would run on (``"auto"``: as :func:`~.engines.choose_engine` picks it).

    Returns
    -------
    dict
        Part name -> bytes; the estimate is their sum (with the numba engine, one part is the largest
        phase's).
    """
    from .engines import choose_engine
    from .exact import DENSE_BYTES_PER_KEY, dense_table, pairs_affordable

    m = dec.ir
    K = len(dec.targets)
    A = len(m.actions)
    O = max((outcome_slots(a) for a in m.actions), default=1)
    nZ = _size(m, dec.low_level_components(None))
    ys = [_size(m, t.tracking) for t in dec.targets]
    V = max(ys, default=1.0)
    yb = 1 if V <= 127 else (2 if V <= 32767 else 4)
    zb = 4 if nZ < 2 ** 31 else 8
    flat_step = nZ * (1 + A * V + A * O * V * (8 + zb + K * yb) + A * (8 + 4 + 1 + K))
    # One evaluator chunk, the ``rr`` reward block of that chunk, and the event counts built from it.
    chunk = max(1.0, _BLOCK_ROWS / max(1.0, A * O * V))
    n_keys = nZ * float(np.prod(ys, dtype=np.float64))
    dense = dense_table(n_keys)
    numpy_engine = choose_engine(engine, int(n_keys), dense) == "numpy"
    per_row = A * O * _NUMPY_SLOT_BYTES + _NUMPY_ROW_BYTES if numpy_engine else A * O * _BLOCK_BYTES
    fill = min(nZ, chunk) * V * (per_row + A * K * 8) + nZ * A * 8
    # The numba engine's generated flat-step kernel fills a chunk per worker at once: per row the successors'
    # telemetry and digits, the probabilities, every reward term's value, the mask (see ``exact.flat_step``).
    in_flight = min(float(max(1, workers)), max(1.0, nZ / chunk))
    fill_kernel = in_flight * min(nZ, chunk) * V * (A * O * (K + 2) * 8 + len(m.rewards) * A * 8 + A + K + 1)
    # Options: continue (K targets + finish), next (K), pairs (per k, each other target's open digits).
    cont = [nZ * y for y in ys] + [nZ]
    nxt = [nZ * y for y in ys] if K >= 2 else []
    pairs = []
    if K >= 2 and pairs_affordable(dec):
        pairs = [nZ * ys[k] * max(1.0, ys[j] - 1) for k in range(K) for j in range(K) if j != k]
    eager = sum(cont) + sum(nxt)
    every = eager + sum(pairs)
    values = sum(cont) * 8
    kept = sum(cont) * 3 + K * nZ * V  # reach/own/goal; the goal masks
    lows = values + sum(cont) * 2 + kept  # and int16 actions
    # A target's exit-value solve holds its (states x options) values and its actions twice (solved, transposed).
    per_target = [nZ * ys[k] * ((1 if nxt else 0) + sum(max(1.0, ys[j] - 1) for j in range(K) if j != k and pairs))
                  for k in range(K)]
    variants = (sum(nxt) + sum(pairs)) * 2
    exits_peak = sum(sorted(per_target, reverse=True)[:max(1, min(K + 1, workers))]) * (8 + 2 + 2)
    branching = O > 1
    ends_per_state = max(1.0, ENDS_PER_CLOCK2 * float(m.clock.size) ** 2) if branching else None
    options, build = _options(nZ, ys, cont, bool(nxt), eager, every, ends_per_state, numpy_engine, workers)
    # A deterministic split reaches few of its keys when they are many (targets collected in order along
    # paths): at most DETERMINISTIC_KEYS_PER_TARGET_STATE per telemetry state and target are counted.
    reached = n_keys if branching else min(n_keys, DETERMINISTIC_KEYS_PER_TARGET_STATE * K * nZ)
    tables = DENSE_BYTES_PER_KEY * n_keys if dense \
        else (16 << 20) + (KEY_BYTES_STOCHASTIC if branching else KEY_BYTES_DETERMINISTIC) * reached
    if not numpy_engine:
        return _numba_parts(flat_step, max(fill, fill_kernel), values, every * 2, kept, exits_peak, options, build,
                            tables)
    # The numpy engine's blocks, one per low level solved at once.
    blocks = max(1, min(K + 1, workers)) * min(_NUMPY_BLOCK_ELEMS, nZ * V * A * O) * _NUMPY_BLOCK_BYTES
    parts = {
        "process (numpy)": NUMPY_PROCESS_BASE_BYTES + (KEPT_HEAP_BYTES if nZ * A * O * V <= KEEP_FREED_MAX_ENTRIES else 0),
        "flat step": flat_step,
        "low levels": lows + variants,
        "options": options,
        "high level tables": tables,
        "peak while solving": max(fill, exits_peak, build, blocks),
    }
    return {k: int(v) for k, v in parts.items()}


def _numba_parts(flat_step, fill, values, actions, kept, exits_peak, options, build, tables) -> dict:
    """The numba engine's estimate (see :func:`estimate_bilevel`): its phases do not add up.  Every kernel is
    loaded with the flat step's (LLVM's code mapped back: :data:`KERNEL_LOAD_BYTES`), and from then on a
    large split's blocks are mapped on their own and the heap trimmed between phases (:mod:`mdpdsl.lower.heap`),
    so what a phase frees leaves the resident set: the peak is the process, the flat step (alive throughout)
    and the largest phase's own arrays -- the low levels' values and policies while the exit-value solves run,
    then the options' policies, stops and models while they are built, then those and the high level's tables
    while the high level and the controller run."""
    phases = {
        "the flat step's": KERNEL_LOAD_BYTES + fill,
        "the low levels'": values + actions + kept + exits_peak,
        "the options'": actions + kept + options + build,
        "the high level's and the controller's": actions + kept + options + tables,
    }
    name = max(phases, key=lambda k: phases[k])
    parts = {"process (numba, numpy)": NUMBA_BASE_BYTES, "flat step": flat_step, f"{name} phase": phases[name]}
    # a small split peaks while numba is set up, not later
    parts["numba's set-up, beyond the rest"] = max(0.0, NUMBA_SETUP_PEAK_BYTES - sum(parts.values()))
    return {k: int(v) for k, v in parts.items()}
