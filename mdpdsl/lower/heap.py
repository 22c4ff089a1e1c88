"""Returning freed memory to the system (glibc; elsewhere a no-op).

glibc's ``malloc`` serves a large block (numpy's arrays, numba's) from its own mapping and unmaps it when
it is freed, but it raises that threshold to the size of every such block freed (up to 32 MB), so that
after the first large temporary, blocks of up to that size come from the heap, where freed space stays
resident until the heap's top is free (the heaps of the worker threads' arenas even less often).  A solve
that makes and frees many arrays of a few MB then keeps tens of MB it no longer uses, which count in its
peak (``ru_maxrss``) like the arrays it does use: measured 20-40 MB after each phase of an exact bi-level
solve on ``rover_targets`` with 5 targets.

:func:`map_large_blocks` fixes the threshold (which also turns its raising off), so that blocks from
:data:`MMAP_THRESHOLD_BYTES` up are mapped and unmapped on their own; :func:`trim_heap` gives back what
the heaps hold free now.  Neither changes what the process computes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from typing import Optional

__all__ = ["MMAP_THRESHOLD_BYTES", "map_large_blocks", "trim_heap"]

#: Blocks from this size up get their own mapping once :func:`map_large_blocks` ran (glibc's default before
#: it starts raising the threshold is 128 KB; a few pages more keep small temporaries on the heap).
MMAP_THRESHOLD_BYTES = 1 << 20
_M_MMAP_THRESHOLD = -3
_LIBC: Optional[object] = None
_MAPPED = False


def _libc():
    global _LIBC
    if _LIBC is None:
        _LIBC = False
        if sys.platform.startswith("linux"):
            try:
                lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                if hasattr(lib, "mallopt") and hasattr(lib, "malloc_trim"):
                    _LIBC = lib
            except OSError:  # pragma: no cover - no glibc (musl, another libc)
                pass
    return _LIBC or None


def map_large_blocks() -> bool:
    """Serve blocks of :data:`MMAP_THRESHOLD_BYTES` and more from their own mappings from now on (once per
    process); returns whether the setting took (False off glibc)."""
    global _MAPPED
    if _MAPPED:
        return True
    lib = _libc()
    if lib is None:
        return False
    _MAPPED = bool(lib.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    return _MAPPED


def trim_heap() -> bool:
    """Give the free space of every heap back to the system (``malloc_trim``: ~1-2 ms); returns whether any
    was given back."""
    lib = _libc()
    return bool(lib.malloc_trim(0)) if lib is not None else False
