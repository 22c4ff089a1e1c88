"""Files mdpdsl writes and reads: atomic writes, its ``.npz`` containers, JSON with numpy values.

Every output goes through :func:`atomic_write` (a temporary file in the same
directory, then ``os.replace``), so a failed or interrupted write never leaves
a half-written file nor replaces what the user had.  A new file gets the mode
the umask gives (``0o666 & ~umask``, as ``open()`` would); a replaced file
keeps its mode.  Failures to write (a directory in the way, a read-only or
missing directory, a full disk) are ``E803`` diagnostics.

While a command runs, :func:`guard_outputs` adds the command line's rules:
the files mdpdsl read (the model, its data files, a policy: each reader calls
:func:`note_input`) are never overwritten, and an existing file is replaced
only with ``force``.  Without a guard (the Python API), writes replace.

This module imports nothing heavy: numpy is imported only when an ``.npz``
file is opened.
"""

from __future__ import annotations

import json
import math
import os
import stat
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional

from .errors import Diagnostic, MdpdslError

__all__ = ["atomic_write", "atomic_write_text", "ensure_directory", "make_directory", "open_npz", "json_default",
           "dumps_json", "json_safe", "OutputGuard", "guard_outputs", "note_input", "check_output", "new_file_mode"]


# ---------------------------------------------------------------- the guard: inputs and existing outputs


@dataclass
class OutputGuard:
    """The rules of one command's outputs (see :func:`guard_outputs`).

    Attributes
    ----------
    force:
        Whether existing files may be replaced (inputs never are).
    inputs:
        Real paths of the files read so far.
    written:
        Real paths written during the run (written again without ``force``,
        e.g. a results file rewritten after each row).
    force_hint:
        The hint of the "already exists" diagnostic (how to pass ``force``).
    """

    force: bool = False
    inputs: set = field(default_factory=set)
    written: set = field(default_factory=set)
    force_hint: str = "pass force=True to replace it"


_guard: Optional[OutputGuard] = None


@contextmanager
def guard_outputs(force: bool = False, force_hint: Optional[str] = None) -> Iterator[OutputGuard]:
    """Within the block, refuse to overwrite inputs, and existing files unless ``force``.

    Guards nest: an inner guard shares the inputs and written files of the
    outer one (so a command may allow replacing its own files, e.g. when it
    resumes a run, without forgetting what it read).
    """
    global _guard
    outer = _guard
    inner = OutputGuard(force, outer.inputs if outer else set(), outer.written if outer else set(),
                        force_hint or (outer.force_hint if outer else OutputGuard.force_hint))
    _guard = inner
    try:
        yield inner
    finally:
        _guard = outer


def note_input(path: str | os.PathLike) -> None:
    """Record that ``path`` was read: while a guard is active, it is never overwritten."""
    if _guard is not None:
        _guard.inputs.add(os.path.realpath(path))


def _real(path: Path) -> str:
    return os.path.realpath(path)


def check_output(path: str | os.PathLike, *, probe: bool = False, in_place: bool = False) -> Path:
    """Check that ``path`` can be written as an output, before spending time on computing it.

    Parameters
    ----------
    path:
        The file to be written.
    probe:
        Also create (and remove) a temporary file beside it, which finds
        read-only and pseudo file systems.
    in_place:
        The write replaces a file the command read on purpose (``fmt -w``):
        the guard's rules do not apply.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    MdpdslError
        ``E803``: ``path`` is a directory or another non-regular file, its
        directory does not exist (or cannot be written, with ``probe``), it
        is an input of the running command, or it exists and the guard does
        not allow replacing it.
    """
    path = Path(path)
    try:
        _check_target(path)
    except OSError as exc:  # e.g. a name longer than the file system allows
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: {exc.strerror or exc}")) from None
    guard = _guard
    if guard is not None and not in_place:
        real = _real(path)
        if real in guard.inputs:
            raise MdpdslError(Diagnostic("E803", f"refusing to overwrite {path}: it is an input of this command",
                                         hint="write the output to another file"))
        if os.path.lexists(path) and not guard.force and real not in guard.written:
            raise MdpdslError(Diagnostic("E803", f"refusing to overwrite {path}: the file already exists",
                                         hint=guard.force_hint))
    if probe:
        _close_and_remove(*_temporary_beside(path, prefix=".mdpdsl-probe."))
    return path


def _check_target(path: Path) -> None:
    """E803 unless ``path`` may become a regular file: no directory or device in the way, its directory exists."""
    parent = path.parent
    if path.is_dir():
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: it is a directory",
                                     hint="give the path of a file (inside the directory, if that is where it goes)"))
    if path.exists() and not path.is_file():
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: it exists and is not a regular file",
                                     hint="outputs are written to a temporary file and moved over the target; "
                                          "give the path of a regular file"))
    if not parent.exists():
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: directory {parent} does not exist"))
    if not parent.is_dir():
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: {parent} is not a directory"))


def _temporary_beside(path: Path, prefix: Optional[str] = None) -> tuple[int, str]:
    """A new temporary file in ``path``'s directory (``E803`` when none can be created there)."""
    try:
        import tempfile  # only commands that write files need it (start-up time)

        return tempfile.mkstemp(prefix=prefix or f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    except OSError as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot write {path}: cannot create a file in {path.parent} "
                                             f"({exc.strerror or exc})")) from None


def _close_and_remove(fd: int, tmp: str) -> None:
    os.close(fd)
    try:
        os.unlink(tmp)
    except OSError:
        pass


def _umask() -> int:
    """This process's umask, read without changing it (``os.umask`` sets it, racing other threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_file_mode(path: str | os.PathLike) -> int:
    """The permission bits ``path`` gets when written: its own if it exists, else ``0o666 & ~umask``."""
    try:
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode):
            return stat.S_IMODE(st.st_mode)
    except OSError:
        pass
    return 0o666 & ~_umask()


# ---------------------------------------------------------------- writing


def atomic_write(path: str | os.PathLike, writer: Callable, mode: str = "wb", *, in_place: bool = False) -> Path:
    """Write a file via a temporary file in the same directory and ``os.replace``.

    Parameters
    ----------
    path:
        The file to write.  Its directory must exist.
    writer:
        ``writer(f)`` writes the contents to the open temporary file ``f``.
    mode:
        The temporary file's mode (``"wb"`` or ``"w"``).
    in_place:
        This write replaces a file the command read, on purpose (``fmt -w``):
        the rules of :func:`guard_outputs` do not apply.

    Returns
    -------
    pathlib.Path
        ``path``.  A new file has mode ``0o666 & ~umask``; a replaced file keeps its mode.

    Raises
    ------
    MdpdslError
        ``E803`` when the file cannot be written (see :func:`check_output`; also
        a read-only directory or a full disk).  Whatever else ``writer`` raises
        propagates.  Either way the temporary file is removed first and
        ``path`` is left as it was.
    """
    path = check_output(path, in_place=in_place)
    file_mode = new_file_mode(path)
    fd, tmp = _temporary_beside(path)
    try:
        try:
            os.fchmod(fd, file_mode)
            with os.fdopen(fd, mode) as f:
                writer(f)
            os.replace(tmp, path)
        except OSError as exc:  # a full disk, a file system gone read-only, a directory that vanished
            raise MdpdslError(Diagnostic("E803", f"cannot write {path}: {exc.strerror or exc}")) from None
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if _guard is not None:
        _guard.written.add(_real(path))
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
        _mkdir(d, parents=False)
    return d


def make_directory(directory: str | os.PathLike) -> Path:
    """``directory`` as an existing directory, created with its missing parents.

    Raises
    ------
    MdpdslError
        ``E803`` when it (or a parent) is a file, or cannot be created (e.g. a read-only directory).
    """
    d = Path(directory)
    try:
        if d.is_dir():
            return d
    except OSError as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot create {d}: {exc.strerror or exc}")) from None
    _mkdir(d, parents=True)
    return d


def _mkdir(d: Path, parents: bool) -> None:
    try:
        d.mkdir(parents=parents, exist_ok=True)
    except FileExistsError:  # a file in the way (mkdir's own check, or one of the parents)
        raise MdpdslError(Diagnostic("E803", f"cannot create {d}: {d if d.exists() else 'a parent'} is not a directory")) from None
    except OSError as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot create {d}: {exc.strerror or exc}")) from None


@contextmanager
def open_npz(path: str | os.PathLike, kind: str, what: str, hint: Optional[str] = None):
    """Open an mdpdsl ``.npz`` file of ``kind`` (no pickle); yields ``(arrays, meta)``.

    Missing files, directories and other non-regular files (a FIFO,
    ``/dev/zero``), files that are not ``.npz`` archives, damaged or truncated
    archives and other kinds of mdpdsl file become ``MdpdslError`` (``E803``).
    The file is recorded as an input (:func:`note_input`).
    """
    import zipfile
    import zlib

    import numpy as np

    path = Path(path)
    _check_readable(path)
    damaged = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)
    try:
        z = np.load(path, allow_pickle=False)
    except damaged as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot read {path}: the file is damaged or truncated ({_reason(exc)})")) from None
    note_input(path)
    with z:
        try:
            meta = json.loads(bytes(z["meta"]).decode())
        except KeyError:
            raise MdpdslError(Diagnostic("E803", f"{path} is not a file written by mdpdsl")) from None
        except (ValueError, UnicodeDecodeError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise MdpdslError(Diagnostic("E803", f"cannot read {path}: the file is damaged or truncated ({_reason(exc)})")) from None
        if not isinstance(meta, dict) or meta.get("kind") != kind:
            held = meta.get("kind") if isinstance(meta, dict) else None
            raise MdpdslError(Diagnostic("E803", f"{path} is not {what} (it holds {held})", hint=hint))
        try:
            yield z, meta
        except damaged as exc:
            raise MdpdslError(Diagnostic("E803", f"cannot read {path}: the file is damaged or truncated ({_reason(exc)})")) from None


#: The first bytes of a zip archive (an ``.npz`` file): a local file header, or the end record of an empty one.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def _check_readable(path: Path) -> None:
    """E803 unless ``path`` is a regular file that starts like a zip archive (never opens a FIFO or a device)."""
    try:
        if not os.path.lexists(path):
            raise MdpdslError(Diagnostic("E803", f"no such file: {path}"))
        if path.is_dir():
            raise MdpdslError(Diagnostic("E803", f"{path} is a directory, not an .npz file"))
        if not path.is_file():
            what = "a broken symbolic link" if not path.exists() else "not a regular file"
            raise MdpdslError(Diagnostic("E803", f"cannot read {path}: it is {what}"))
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as exc:
        raise MdpdslError(Diagnostic("E803", f"cannot read {path}: {exc.strerror or exc}")) from None
    if head[:4] not in _ZIP_MAGIC:
        what = "a .npy array" if head.startswith(b"\x93NUMPY") else ("empty" if not head else "not an .npz archive")
        raise MdpdslError(Diagnostic("E803", f"{path} is not a file written by mdpdsl (it is {what})"))


def _reason(exc: BaseException) -> str:
    return str(exc) or type(exc).__name__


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
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy arrays and scalars
        return json_safe(obj.tolist())
    return obj


def dumps_json(obj, indent: Optional[int] = 2, default: Callable = json_default) -> str:
    """``obj`` as standard JSON text: numpy values included (see :func:`json_default`), NaN and infinities as ``null``."""
    return json.dumps(json_safe(obj), indent=indent, default=default, allow_nan=False)
