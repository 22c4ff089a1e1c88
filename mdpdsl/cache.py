"""mdpdsl's cache directory: where generated kernels and parsed models are kept between processes.

The directory is ``$MDPDSL_CACHE_DIR``, else ``$XDG_CACHE_HOME/mdpdsl``, else
``~/.cache/mdpdsl``; each kind of entry has its own subdirectory.  Entries
are named by a hash of what they were made from and never change: they are
written to a temporary file and linked into place, so processes that race to
write the same entry are safe (the first one's file stays; it has the same
bytes).  A directory that cannot be created, is not ours or is writable by
others is not used (``None``).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Callable, Optional

__all__ = ["root", "directory", "publish"]


def root() -> Path:
    """The cache root (see the module docstring); it may not exist yet."""
    explicit = os.environ.get("MDPDSL_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mdpdsl"


def directory(kind: str) -> Optional[Path]:
    """The subdirectory for ``kind`` entries, created if needed; ``None`` if it cannot be used safely."""
    d = root() / kind
    try:
        d.mkdir(parents=True, exist_ok=True, mode=0o700)
        st = d.stat()
    except OSError:
        return None
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)):
        return None  # entries are code and pickles: read them only from a directory only we can write
    return d


def publish(path: Path, write: Callable, replace: bool = False) -> bool:
    """Create ``path`` with what ``write(file)`` writes, atomically (``replace``: also over an existing file).

    Returns ``False`` if it could not be written (the caller goes on without the cache).
    """
    import tempfile  # only when writing: reading an entry should cost a process nothing more

    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    except OSError:
        return False
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        if replace:
            os.replace(tmp, path)
            tmp = None
            return True
        try:
            os.link(tmp, path)  # fails if another process got there first: its file has the same bytes
        except FileExistsError:
            pass
        except OSError:  # no hard links on this file system
            os.replace(tmp, path)
            tmp = None
        return True
    except OSError:
        return False
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
