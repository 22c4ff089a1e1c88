"""Dropping llvmlite's library code from this process's resident set (Linux; elsewhere a no-op).

Loading ``libllvmlite.so`` (numba's LLVM) runs LLVM's static constructors,
which are spread over its ~80 MB of machine code.  When the file is wholly in
the page cache (a fresh install, or any machine that ran numba lately) the
kernel's fault-around maps most of it into the process: importing numba then
adds ~110 MB to the resident set, ~105 MB of it this library's clean pages,
though loading cached kernels later touches a part of it (~40-50 MB mapped
back per phase of a solve).  Those pages count in
the process's resident set, and so in its peak (``ru_maxrss``) and in the
memory a solve is allowed (``E601``).

:func:`release_llvm_pages` unmaps them with ``madvise(MADV_DONTNEED)``.  Only
the library's read-only mappings that hold no anonymous (copy-on-write) pages
are touched: their content is the file's, the pages stay in the page cache,
and the next access maps them back, so nothing the process sees can change.
It costs a read of ``/proc/self/smaps`` (a few milliseconds) and is worth
calling after numba is set up and after each phase that loads cached kernels.
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Optional

__all__ = ["LIBRARY_PREFIX", "release_llvm_pages", "library_mappings"]

#: File names of the shared library whose pages are released (``libllvmlite.so`` and versioned names).
LIBRARY_PREFIX = "libllvmlite"
_MADV_DONTNEED = 4
_MADVISE: Optional[Callable] = None


def release_llvm_pages() -> int:
    """Drop llvmlite's clean library pages from this process's resident set.

    A no-op (returning 0) when llvmlite is not loaded, off Linux, or when
    ``/proc/self/smaps`` cannot be read.

    Returns
    -------
    int
        Bytes of mappings released (their size, not what was resident).
    """
    if "llvmlite.binding" not in sys.modules:  # the library is loaded with llvmlite's binding only
        return 0
    mappings = library_mappings()
    if not mappings:
        return 0
    madvise = _madvise()
    if madvise is None:
        return 0
    released = 0
    for start, length in mappings:
        if madvise(start, length, _MADV_DONTNEED) == 0:
            released += length
    return released


def library_mappings() -> list[tuple[int, int]]:
    """``(start, length)`` of llvmlite's read-only library mappings without anonymous pages.

    Read from ``/proc/self/smaps``; empty off Linux, when it cannot be read
    or when the library is not mapped.
    """
    if not sys.platform.startswith("linux"):
        return []
    found: list[tuple[int, int]] = []
    current: Optional[tuple[int, int]] = None  # the library's read-only mapping being read, if any
    try:
        with open("/proc/self/smaps") as f:
            for line in f:
                head = line.split(" ", 1)[0]
                if "-" in head and not head.endswith(":"):  # "start-end perms offset dev inode path"
                    if current is not None:
                        found.append(current)
                    current = _read_only_library_range(line)
                elif current is not None and line.startswith("Anonymous:") and int(line.split()[1]) != 0:
                    current = None  # relocated or otherwise written pages: not the file's content
        if current is not None:
            found.append(current)
    except (OSError, ValueError):
        return []
    return found


def _read_only_library_range(header: str) -> Optional[tuple[int, int]]:
    fields = header.split(maxsplit=5)
    if len(fields) < 6 or "w" in fields[1]:
        return None
    if not os.path.basename(fields[5].strip()).startswith(LIBRARY_PREFIX):
        return None
    lo, hi = (int(x, 16) for x in fields[0].split("-"))
    return lo, hi - lo


def _madvise() -> Optional[Callable]:
    global _MADVISE
    if _MADVISE is None:
        import ctypes

        try:
            fn = ctypes.CDLL(None, use_errno=True).madvise
        except (OSError, AttributeError):  # pragma: no cover - no C library with madvise
            return None
        fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        fn.restype = ctypes.c_int
        _MADVISE = fn
    return _MADVISE
