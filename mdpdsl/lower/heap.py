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
the heaps hold free now.  A small split (the numpy engine) wants the opposite: its phases make and free
hundreds of arrays of 0.1-6 MB, and each one freshly mapped, or carved from heap space given back when the
top was freed, costs a page fault per 4 KB touched (the helicopter's solve: ~6.6 k faults, 20-30 ms of
system time in a fresh process).  :func:`keep_freed_blocks` serves blocks below
:data:`KEPT_MMAP_THRESHOLD_BYTES` from the heap and keeps up to :data:`KEPT_TRIM_THRESHOLD_BYTES` of free
heap top, so that later arrays reuse pages already touched (~5.0 k faults; the peak ~1-2 MB higher); the
first time, it also grows the heap by :data:`HEAP_RESERVE_BYTES` left untouched and asks the kernel for
transparent huge pages there (``madvise``; taken where the system's setting is ``madvise`` or ``always``),
so that the arrays carved from it fault in 2 MB at a time (~0.1-0.5 k faults, 10 ms less of an 83 ms solve;
the peak another ~4 MB higher).  None of them changes what the process computes; the latest call decides.
"""

from __future__ import annotations

import ctypes
import sys
from typing import Optional

__all__ = ["MMAP_THRESHOLD_BYTES", "KEPT_MMAP_THRESHOLD_BYTES", "KEPT_TRIM_THRESHOLD_BYTES", "map_large_blocks",
           "keep_freed_blocks", "trim_heap"]

#: Blocks from this size up get their own mapping once :func:`map_large_blocks` ran (glibc's default before
#: it starts raising the threshold is 128 KB; a few pages more keep small temporaries on the heap).
MMAP_THRESHOLD_BYTES = 1 << 20
#: With :func:`keep_freed_blocks`: blocks below this size come from the heap (glibc's largest dynamic
#: threshold) ...
KEPT_MMAP_THRESHOLD_BYTES = 32 << 20
#: ... and the heap keeps up to this much free space at its top before giving it back.
KEPT_TRIM_THRESHOLD_BYTES = 64 << 20
#: ... and the first time, the heap grows by this much, advised as huge pages (below the mmap threshold).
HEAP_RESERVE_BYTES = 30 << 20
_MADV_HUGEPAGE = 14
_HUGE_PAGE = 2 << 20
#: glibc's own trim threshold, set again when :func:`map_large_blocks` follows :func:`keep_freed_blocks`.
DEFAULT_TRIM_THRESHOLD_BYTES = 128 << 10
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_LIBC: Optional[object] = None
_MODE: Optional[str] = None  # what the latest call set: "mapped", "kept" or None (glibc's own)
_RESERVED = False


def _libc():
    global _LIBC
    if _LIBC is None:
        _LIBC = False
        if sys.platform.startswith("linux"):
            try:  # the process's own symbols hold glibc's (find_library would import subprocess: ~10 ms)
                lib = ctypes.CDLL(None)
                if all(hasattr(lib, f) for f in ("mallopt", "malloc_trim", "malloc", "free", "madvise")):
                    _LIBC = lib
            except OSError:  # pragma: no cover - no glibc (musl, another libc)
                pass
    return _LIBC or None


def map_large_blocks() -> bool:
    """Serve blocks of :data:`MMAP_THRESHOLD_BYTES` and more from their own mappings from now on (once per
    process, until :func:`keep_freed_blocks`); returns whether the setting took (False off glibc)."""
    settings = ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),)
    if _MODE == "kept":  # and the heap's free top given back again past glibc's default
        settings += ((_M_TRIM_THRESHOLD, DEFAULT_TRIM_THRESHOLD_BYTES),)
    return _set_mode("mapped", settings)


def keep_freed_blocks() -> bool:
    """Serve blocks below :data:`KEPT_MMAP_THRESHOLD_BYTES` from the heap and keep up to
    :data:`KEPT_TRIM_THRESHOLD_BYTES` of its free top from now on (until :func:`map_large_blocks`); returns
    whether the setting took (False off glibc)."""
    global _RESERVED
    if not _set_mode("kept", ((_M_MMAP_THRESHOLD, KEPT_MMAP_THRESHOLD_BYTES),
                              (_M_TRIM_THRESHOLD, KEPT_TRIM_THRESHOLD_BYTES))):
        return False
    if not _RESERVED:
        _RESERVED = True
        _reserve_huge_pages(_libc(), HEAP_RESERVE_BYTES)
    return True


def _reserve_huge_pages(lib, nbytes: int) -> bool:
    """Grow the heap by ``nbytes`` (a block malloc'd and freed again: it stays as the heap's free top), its
    whole huge pages advised ``MADV_HUGEPAGE``; nothing is touched, so nothing becomes resident here."""
    malloc, free, madvise = lib.malloc, lib.free, lib.madvise
    malloc.restype, malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    free.restype, free.argtypes = None, [ctypes.c_void_p]
    madvise.restype, madvise.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    block = malloc(nbytes)
    if not block:
        return False
    lo = -(-block // _HUGE_PAGE) * _HUGE_PAGE
    hi = (block + nbytes) // _HUGE_PAGE * _HUGE_PAGE
    advised = hi > lo and madvise(lo, hi - lo, _MADV_HUGEPAGE) == 0
    free(block)
    return advised


def _set_mode(mode: str, settings) -> bool:
    global _MODE
    if _MODE == mode:
        return True
    lib = _libc()
    if lib is None:
        return False
    if all(lib.mallopt(param, value) for param, value in settings):
        _MODE = mode
        return True
    return False


def trim_heap() -> bool:
    """Give the free space of every heap back to the system (``malloc_trim``: ~1-2 ms); returns whether any
    was given back."""
    lib = _libc()
    return bool(lib.malloc_trim(0)) if lib is not None else False
