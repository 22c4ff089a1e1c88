"""Which engine runs the exact fidelity's kernels: numba (:mod:`.kernels`) or numpy (:mod:`.npkernels`).

Both implement the same functions on the same data (:mod:`.layout`) with the same arithmetic, in the
same order, so they give the same values and decisions to the last bit (tested).  numba costs a fixed
~0.5 s per process (importing it, setting up its registries, loading each cached kernel) and ~50-130 MB
(LLVM's library code, most of it released again: :mod:`mdpdsl.lower.llvmpages`), which on a small split
is most of the solve; the numpy engine, vectorised over clock layers, costs
nothing to start but more per state.  ``auto`` takes numpy while the split is small (see
:func:`choose_engine`).
"""

from __future__ import annotations

import os

__all__ = ["ENGINES", "NUMPY_MAX_KEYS", "choose_engine", "engine_module"]

ENGINES = ("auto", "numba", "numpy")
#: ``auto`` takes the numpy engine up to this many high-level keys (telemetry states x target contexts:
#: the flat model's size); past it numba's per-state speed outweighs its start-up.
NUMPY_MAX_KEYS = 1 << 20


def choose_engine(requested: str, n_keys: int, dense: bool) -> str:
    """The engine for a split of ``n_keys`` keys: ``requested`` unless ``auto`` (``MDPDSL_BILEVEL_ENGINE``
    overrides ``auto``, for tests and benchmarks).  The numpy engine needs a dense table."""
    if requested == "auto":
        requested = os.environ.get("MDPDSL_BILEVEL_ENGINE", "auto")
    if requested == "numpy" or (requested == "auto" and n_keys <= NUMPY_MAX_KEYS):
        return "numpy" if dense else "numba"
    return "numba"


def engine_module(name: str):
    """The module of kernels of engine ``name`` (imported on first use: numba's costs start-up time)."""
    if name == "numpy":
        from . import npkernels

        return npkernels
    from . import kernels

    return kernels
