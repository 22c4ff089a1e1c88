"""Files mdpdsl writes and reads: atomic writes, its ``.npz`` containers, JSON with numpy values.

Every output goes through :func:`atomic_write` (a temporary file in the same
directory, then ``os.replace``), so a failed or interrupted write never leaves
a half-written file nor replaces what the user had.  This module imports
nothing heavy: numpy is imported only when an ``.npz`` file is opened.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Optional

from .errors import Diagnostic, MdpdslError

__all__ = ["atomic_write", "atomic_write_text", "ensure_directory", "open_npz", "json_default", "json_safe",
           "dumps_json"]


def atomic_write(path: str | os.PathLike, writer: Callable, mode: str = "wb") -> Path:
    """Write a file via a temporary file in the same directory and ``os.replace``.

    Parameters
    ----------
    path:
        The file to write.  Its directory must exist.
    writer:
        ``writer(f)`` writes the contents to the open temporary file ``f``.
    mode:
        The temporary file's mode (``"wb"`` or ``"w"``).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    MdpdslError
        ``E803`` when the directory does not exist.  Whatever ``writer``
        raises propagates; the temporary file is removed first and ``path``
        is left as it was.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: directory {path.parent} does not exist"))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent or "."))
    try:
        with os.fdopen(fd, mode) as f:
            writer(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, parts: Iterable[str]) -> Path:
    """Write the concatenation of ``parts`` (UTF-8) to ``path`` atomically; parts may be a generator.

    Returns
    -------
    pathlib.Path
        ``path``.
    """

    def writer(f):
        for part in parts:
            f.write(part.encode("utf-8"))

    return atomic_write(path, writer)


def ensure_directory(directory: str | os.PathLike) -> Path:
    """``directory`` as an existing directory: created if missing, but only inside an existing parent.

    Raises
    ------
    MdpdslError
        ``E803`` when ``directory`` is a file or its parent does not exist.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise MdpdslError(Diagnostic("E803", f"{d} exists and is not a directory"))
    if not d.exists():
        if not d.parent.exists():
            raise MdpdslError(Diagnostic("E803", f"cannot create {d}: directory {d.parent} does not exist"))
        d.mkdir()
    return d


@contextmanager
def open_npz(path: str | os.PathLike, kind: str, what: str, hint: Optional[str] = None):
    """Open an mdpdsl ``.npz`` file of ``kind`` (no pickle); yields ``(arrays, meta)``.

    Missing files, other kinds of file and damaged contents become ``MdpdslError`` (``E803``).
    """
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise MdpdslError(Diagnostic("E803", f"no such file: {path}"))
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot read {path}: {exc}")) from None
    with z:
        try:
            meta = json.loads(bytes(z["meta"]).decode())
        except (KeyError, ValueError, UnicodeDecodeError):
            raise MdpdslError(Diagnostic("E803", f"{path} is not a file written by mdpdsl")) from None
        if meta.get("kind") != kind:
            raise MdpdslError(Diagnostic("E803", f"{path} is not {what} (it holds {meta.get('kind')})", hint=hint))
        try:
            yield z, meta
        except (KeyError, ValueError, OSError) as exc:
            raise MdpdslError(Diagnostic("E803", f"cannot read {path}: {exc}")) from None


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy scalars as Python numbers, arrays as lists.

    Raises
    ------
    TypeError
        For any other object, as ``json`` expects from a ``default``.

    Examples
    --------
    >>> import numpy as np
    >>> json.dumps({"n": np.int64(3), "v": np.array([0.5, 1.0])}, default=json_default)
    '{"n": 3, "v": [0.5, 1.0]}'
    """
    if hasattr(o, "tolist"):  # numpy arrays and numpy scalars (whose tolist() is their Python value)
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o))


def json_safe(obj):
    """``obj`` with numpy values as Python ones and every non-finite float (NaN, ±inf) as ``None``.

    JSON has no NaN or Infinity (Python's ``json`` would write them, which no
    other JSON reader accepts): an undefined or unbounded number is ``null``.

    Examples
    --------
    >>> json_safe({"residual": float("nan"), "v": [1.0, float("inf")]})
    {'residual': None, 'v': [1.0, None]}
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # numpy arrays and scalars
        return json_safe(obj.tolist())
    return obj


def dumps_json(obj, indent: Optional[int] = 2) -> str:
    """``obj`` as JSON text, numpy values included (see :func:`json_default`), NaN and infinities as ``null``."""
    return json.dumps(json_safe(obj), indent=indent, default=json_default, allow_nan=False)
