"""Data files: ``const T[...] = load "path" [column NAME] [rows a..b]`` for ``.csv``/``.txt`` and ``.npy`` files.

Finds the file (the one ``{param}`` path rule, :func:`fill_path_params`),
reads it, checks the values' type and the table's shape, and records each
file read on the context (see :class:`~mdpdsl.ir.DataFileRecord`).
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Optional

import numpy as np

from .. import ast, ir
from ..errors import suggest
from ..files import note_input
from ..ir import BOOL, INT, REAL, Ty
from ..values import format_value
from .context import EMPTY_SCOPE, Job

__all__ = ["fill_path_params", "PATH_PARAM", "TableData", "DataFileLoader", "shown_path", "within_data_root"]

#: A ``{name}`` placeholder in a data-file path.
PATH_PARAM = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


def fill_path_params(written: str, params: Mapping[str, object],
                     on_unknown: Optional[Callable[[str], None]] = None) -> str:
    """The path of a data file: ``written`` with each ``{name}`` replaced by parameter ``name``'s value.

    Values are written as diagnostics show them (``true``/``false``, ``12``,
    ``0.5``).  A placeholder that names no parameter stays as written, after
    ``on_unknown(name)`` is called (the resolver reports it there).
    """

    def fill(mo):
        name = mo.group(1)
        if name in params:
            return format_value(params[name])
        if on_unknown is not None:
            on_unknown(name)
        return mo.group(0)

    return PATH_PARAM.sub(fill, written)


def within_data_root(path: str | os.PathLike, data_root) -> bool:
    """Whether ``path``, after ``..`` and symbolic links, lies inside ``data_root`` (a directory, or several)."""
    roots = [data_root] if isinstance(data_root, (str, os.PathLike)) else list(data_root)
    real = Path(os.path.realpath(path))
    return any(real.is_relative_to(os.path.realpath(root)) for root in roots)


def _roots_text(data_root) -> str:
    roots = [data_root] if isinstance(data_root, (str, os.PathLike)) else list(data_root)
    return " and ".join(f"the data root {shown_path(Path(r))}" for r in roots)


def shown_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (shorter, and stable across checkouts)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(path)


@dataclass(frozen=True)
class TableData:
    """The contents of a constant table: an array of the table's shape and the type of its values."""

    array: np.ndarray
    ty: Ty


class DataFileLoader(Job):
    """Loads the data files of ``const`` declarations (``exprs`` resolves ``rows a..b``)."""

    def load(self, item: ast.ConstDecl, shape: tuple, load: ast.Load) -> Optional[TableData]:
        """The table ``item`` loads, of ``shape``; ``None`` (reported) if it cannot."""
        rel = fill_path_params(load.path, self.ctx.params, lambda name: self.ctx.error(
            "E502", f"'{{{name}}}' in the path of '{item.name}' is not a parameter", load.span,
            hint=suggest(name, self.ctx.params)))
        path = (self.ctx.base_dir / rel) if not Path(rel).is_absolute() else Path(rel)
        if self.ctx.data_root is not None and not within_data_root(path, self.ctx.data_root):
            self.ctx.error("E806", f"data file outside the data root: {rel}", load.span,
                           notes=[f"it resolves to {shown_path(Path(os.path.realpath(path)))}, "
                                  f"outside {_roots_text(self.ctx.data_root)}"],
                           hint="models checked with a data root may only load files inside it")
            return None
        try:
            found = path.is_file()
        except OSError as exc:  # e.g. a name longer than the file system allows
            self.ctx.error("E502", f"cannot open data file {rel}: {exc.strerror or exc}", load.span)
            return None
        if not found:
            self.report_missing(path, rel, load)
            return None
        try:
            array = self.read(path, rel, load, item)
        except (OSError, ValueError, EOFError) as exc:  # EOFError: a truncated or empty .npy file
            self.ctx.error("E503", f"cannot read {rel}: {exc or type(exc).__name__}", load.span)
            return None
        if array is None:
            return None
        if load.rows is not None:
            array = self.select_rows(array, rel, load)
            if array is None:
                return None
        return self.as_table(array, rel, load, item, shape)

    def report_missing(self, path: Path, rel: str, load: ast.Load) -> None:
        notes = [f"the path is '{load.path}' with its parameters filled in"] if rel != load.path else []
        if shown_path(path) != rel:
            notes.append(f"looked for {shown_path(path)}")
        what = "is a directory, not a data file" if path.is_dir() else "not found"
        self.ctx.error("E502", f"data file {what}: {rel}", load.span,
                       notes=notes, hint="paths are relative to the directory of the .mdp file")

    def read(self, path: Path, rel: str, load: ast.Load, item: ast.ConstDecl) -> Optional[np.ndarray]:
        """The file's values as read (``None`` if reported); records the file on the context."""
        suffix = path.suffix.lower()
        if suffix == ".npy":
            with open(path, "rb") as f:
                digest = _sha256(f)
                f.seek(0)
                array = np.load(f, allow_pickle=False)
            self.record(load, rel, path, digest)
            if load.column is not None:
                self.ctx.error("E503", "'column' only applies to .csv files", load.span)
                return None
            return array
        if suffix in (".csv", ".txt"):
            data = path.read_bytes()
            self.record(load, rel, path, hashlib.sha256(data).hexdigest())
            # Decoded exactly as Path.read_text does (universal newlines), from the bytes recorded.
            text = io.TextIOWrapper(io.BytesIO(data), encoding="utf-8-sig").read()
            return self.read_csv(path, text, load)
        self.ctx.error("E503", f"unsupported data file type '{path.suffix}' (use .csv or .npy)", load.span)
        return None

    def record(self, load: ast.Load, rel: str, path: Path, sha256: str) -> None:
        self.ctx.data_files[rel] = ir.DataFileRecord(load.path, rel, str(path.resolve()), sha256)
        note_input(path)  # a command that writes files never overwrites it

    def read_csv(self, path: Path, text: str, load: ast.Load) -> Optional[np.ndarray]:
        """Numbers (``true``/``false`` as 1/0) of a CSV file with an optional header row; ``column`` picks one."""
        rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        if not rows:
            self.ctx.error("E503", f"{path.name} is empty", load.span)
            return None
        header = None
        if not all(_is_cell_value(c) for c in rows[0]):
            header, rows = [c.strip() for c in rows[0]], rows[1:]
        width = {len(r) for r in rows}
        if len(width) > 1:
            self.ctx.error("E503", f"{path.name}: rows have different numbers of columns ({sorted(width)})", load.span)
            return None
        cells = []
        for i, r in enumerate(rows):
            row = []
            for c in r:
                c = c.strip()
                if c.lower() in ("true", "false"):
                    row.append(1.0 if c.lower() == "true" else 0.0)
                    continue
                try:
                    row.append(float(c))
                except ValueError:
                    self.ctx.error("E503", f"{path.name}, row {i + 1 + (header is not None)}: '{c}' is not a number", load.span)
                    return None
            cells.append(row)
        array = np.array(cells, dtype=np.float64)
        if load.column is None:
            return array
        return self.pick_column(array, header, path, load)

    def pick_column(self, array: np.ndarray, header: Optional[list], path: Path, load: ast.Load) -> Optional[np.ndarray]:
        if header is None:
            self.ctx.error("E503", f"{path.name} has no header row, so 'column {load.column}' cannot be found", load.span)
            return None
        if load.column not in header:
            self.ctx.error("E503", f"{path.name} has no column '{load.column}'", load.span,
                           hint=suggest(load.column, header) or f"its columns are: {', '.join(header)}")
            return None
        return array[:, header.index(load.column)]

    def select_rows(self, array: np.ndarray, rel: str, load: ast.Load) -> Optional[np.ndarray]:
        """``rows a..b`` (1-based, inclusive) of the file's data rows."""
        fs = self.exprs.set_expr(load.rows, EMPTY_SCOPE, what="the rows to load")
        if fs is None:
            return None
        if fs.kind != "range":
            self.ctx.error("E503", "'rows' takes a range of row numbers, e.g. rows 1..K", load.rows.span)
            return None
        first, last = fs.lo, fs.lo + fs.size - 1
        if first < 1 or last > array.shape[0]:
            self.ctx.error("E503", f"rows {first}..{last} requested, but {rel} has {array.shape[0]} data row(s)", load.rows.span)
            return None
        return array[first - 1:last]

    def as_table(self, array: np.ndarray, rel: str, load: ast.Load, item: ast.ConstDecl, shape: tuple) -> Optional[TableData]:
        """The values as a table of ``shape``: ints where every value is whole, else reals (or bools)."""
        if array.dtype == np.bool_:
            ty = BOOL
        elif np.issubdtype(array.dtype, np.integer):
            ty, array = INT, array.astype(np.int64)
        elif np.issubdtype(array.dtype, np.floating):
            if np.all(np.isfinite(array)) and np.all(array == np.round(array)):
                ty, array = INT, array.astype(np.int64)
            else:
                ty, array = REAL, array.astype(np.float64)
        else:
            self.ctx.error("E503", f"{rel} holds {array.dtype} values; tables must be numbers or bools", load.span)
            return None
        if len(shape) == 1 and array.ndim == 2 and 1 in array.shape:
            array = array.reshape(-1)
        if len(shape) == 1 and array.ndim == 1 and array.shape[0] != shape[0]:
            n, want = array.shape[0], shape[0]
            self.ctx.error("E503", f"{rel} gives {n} value(s), but '{item.name}' needs {want}, one per element of its index set",
                           load.span, hint=f"take the first {want} rows with 'rows 1..{want}'" if n > want
                           else "add rows to the file, or make the index set smaller")
            return None
        if tuple(array.shape) != tuple(shape):
            self.ctx.error("E503", f"{rel} has shape {tuple(array.shape)}; the index domains of '{item.name}' give {tuple(shape)}",
                           load.span, hint="one row per element of the first index set, one column per element of the second")
            return None
        return TableData(array, ty)


def _is_cell_value(cell: str) -> bool:
    """Whether a CSV cell holds a value (a number, ``true`` or ``false``) rather than a column name."""
    try:
        float(cell)
        return True
    except ValueError:
        return cell.strip().lower() in ("true", "false")


def _sha256(f) -> str:
    """Hex SHA-256 of the rest of a binary file, read in chunks (a .npy file may be large)."""
    h = hashlib.sha256()
    for chunk in iter(lambda: f.read(1 << 20), b""):
        h.update(chunk)
    return h.hexdigest()
