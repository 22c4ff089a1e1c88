"""Data files: ``const T[...] = load "path" [column NAME] [rows a..b]`` for ``.csv``/``.txt`` and ``.npy`` files.

Finds the file (the one ``{param}`` path rule, :func:`fill_path_params`),
reads it, checks the values' type and the table's shape, and records each
file read on the context (see :class:`~mdpdsl.ir.DataFileRecord`).
"""

from __future__ import annotations

import hashlib
import io
import math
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
from .context import EMPTY_SCOPE, INT_MAX, Job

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


def within_data_root(path: str | os.PathLike, data_root) -> bool:
    """Whether ``path``, after ``..`` and symbolic links, lies inside ``data_root`` (a directory, or several)."""
    roots = [data_root] if isinstance(data_root, (str, os.PathLike)) else list(data_root)
    real = Path(os.path.realpath(path))
    return any(real.is_relative_to(os.path.realpath(root)) for root in roots)


def _roots_text(data_root) -> str:
    roots = [data_root] if isinstance(data_root, (str, os.PathLike)) else list(data_root)
    return " and ".join(f"the data root {shown_path(Path(r))}" for r in roots)


@dataclass(frozen=True)
class ElementCells:
    """CSV cells that name elements of the enumeration ``enum``: their ordinals."""

    array: np.ndarray
    enum: str


class DataFileLoader(Job):
    """Loads the data files of ``const`` declarations (``exprs`` resolves ``rows a..b``)."""

    def load(self, item: ast.ConstDecl, shape: tuple, load: ast.Load, domains: Optional[list] = None) -> Optional[TableData]:
        """The table ``item`` loads, of ``shape`` (over ``domains``); ``None`` (reported) if it cannot."""
        found = self.locate(item.name, load)
        if found is None:
            return None
        path, rel = found
        try:
            array = self.read(path, rel, load, item, domains)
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

    def locate(self, owner: str, load: ast.Load) -> Optional[tuple[Path, str]]:
        """``(path, path as written with its parameters filled in)`` of the file ``owner`` loads; ``None`` (reported) if it is missing."""
        rel = fill_path_params(load.path, self.ctx.params, lambda name: self.ctx.error(
            "E502", f"'{{{name}}}' in the path of '{owner}' is not a parameter", load.span,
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
        return path, rel

    def load_elements(self, item: ast.SetDecl) -> Optional[list]:
        """The elements of ``set NAME = load "FILE.csv" column COL [rows a..b]``: the column's names, or its integers.

        ``None`` (reported) if the file cannot be read or a cell is neither a
        valid element name nor an integer (all cells must be of one kind).
        """
        load = item.value
        if load.column is None:
            self.ctx.error("E503", f"set '{item.name}' needs the column that holds its elements, e.g. load \"{load.path}\" column name",
                           load.span)
            return None
        found = self.locate(item.name, load)
        if found is None:
            return None
        path, rel = found
        if path.suffix.lower() not in (".csv", ".txt"):
            self.ctx.error("E503", f"a set is loaded from a column of a .csv file, not a '{path.suffix}' file", load.span)
            return None
        try:
            data = path.read_bytes()
        except OSError as exc:
            self.ctx.error("E503", f"cannot read {rel}: {exc}", load.span)
            return None
        self.record(load, rel, path, hashlib.sha256(data).hexdigest())
        grid = self.csv_grid(path, io.TextIOWrapper(io.BytesIO(data), encoding="utf-8-sig").read(), load)
        col = None if grid is None else self.column_index(grid[0], path, load)
        if col is None:
            return None
        cells = np.array([r[col] for r in grid[1]], dtype=object)
        if load.rows is not None:
            cells = self.select_rows(cells, rel, load)
            if cells is None:
                return None
        return self.element_names(item, [str(c) for c in cells], path, load)

    def element_names(self, item: ast.SetDecl, cells: list, path: Path, load: ast.Load) -> Optional[list]:
        """The cells of a set's column as elements: all integers, or all valid, distinct names."""
        if not cells:
            self.ctx.error("E411", f"set '{item.name}' is empty: {path.name} has no rows in column '{load.column}'", load.span)
            return None
        if all(re.fullmatch(r"[-+]?\d+", c) for c in cells):
            return list(dict.fromkeys(int(c) for c in cells))
        from ..parse import KEYWORDS

        for c in cells:
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", c) or c in KEYWORDS:
                why = "a reserved word" if c in KEYWORDS else "not a name (letters, digits and '_', not starting with a digit)"
                self.ctx.error("E503", f"{path.name}, column '{load.column}': '{c}' cannot be an element of '{item.name}': it is {why}",
                               load.span,
                               hint="element names are written in the model, so they must be valid names")
                return None
        dup = next((c for i, c in enumerate(cells) if c in cells[:i]), None)
        if dup is not None:
            self.ctx.error("E503", f"{path.name}: '{dup}' appears twice in column '{load.column}'", load.span,
                           hint="the elements of a set are distinct")
            return None
        return cells

    def report_missing(self, path: Path, rel: str, load: ast.Load) -> None:
        notes = [f"the path is '{load.path}' with its parameters filled in"] if rel != load.path else []
        if shown_path(path) != rel:
            notes.append(f"looked for {shown_path(path)}")
        what = "is a directory, not a data file" if path.is_dir() else "not found"
        self.ctx.error("E502", f"data file {what}: {rel}", load.span,
                       notes=notes, hint="paths are relative to the directory of the .mdp file")

    def read(self, path: Path, rel: str, load: ast.Load, item: ast.ConstDecl, domains: Optional[list] = None):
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
            return self.read_csv(path, text, load, domains)
        self.ctx.error("E503", f"unsupported data file type '{path.suffix}' (use .csv or .npy)", load.span)
        return None

    def record(self, load: ast.Load, rel: str, path: Path, sha256: str) -> None:
        self.ctx.data_files[rel] = ir.DataFileRecord(load.path, rel, str(path.resolve()), sha256)
        note_input(path)  # a command that writes files never overwrites it

    def read_csv(self, path: Path, text: str, load: ast.Load, domains: Optional[list] = None):
        """Numbers (``true``/``false`` as 1/0) or element names of a CSV file with an optional header row; ``column`` picks one.

        Returns a float array, :class:`ElementCells` when every cell names an
        element of one enumeration, or ``None`` (reported).
        """
        grid = self.csv_grid(path, text, load)
        if grid is None:
            return None
        header, rows = grid
        if header is not None and not rows:
            self.ctx.error("E503", f"{path.name} has a header row but no data rows", load.span)
            return None
        if load.column is None:
            if header is not None and domains is not None and not self.header_matches(header, domains, path, load):
                return None
        else:
            col = self.column_index(header, path, load)
            if col is None:
                return None
            rows = [[r[col]] for r in rows]
        return self.cell_values(rows, header is not None, path, load, squeeze=load.column is not None)

    def csv_grid(self, path: Path, text: str, load: ast.Load) -> Optional[tuple]:
        """``(header or None, data rows)`` of a CSV file, cells stripped; ``None`` (reported) if empty or ragged."""
        import csv  # only models with CSV data files pay for it (start-up time)

        rows = [[c.strip() for c in r] for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        if not rows:
            self.ctx.error("E503", f"{path.name} is empty", load.span)
            return None
        header = None
        if not all(_is_cell_value(c) for c in rows[0]):
            header, rows = rows[0], rows[1:]
        width = {len(r) for r in rows}
        if len(width) > 1:
            self.ctx.error("E503", f"{path.name}: rows have different numbers of columns ({sorted(width)})", load.span)
            return None
        return header, rows

    def cell_values(self, rows: list, has_header: bool, path: Path, load: ast.Load, squeeze: bool):
        """The cells as floats, or as :class:`ElementCells` when every one names an element of one enumeration."""
        if not rows:  # a header and no data: the shape check says what is missing
            return np.zeros((0,) if squeeze else (0, 0))
        cells, names = [], []
        for i, r in enumerate(rows):
            row = []
            for c in r:
                value, problem = _cell(c)
                if problem is None:
                    row.append(value)
                elif value is _NOT_A_NUMBER:
                    names.append((i, c))
                    row.append(0)
                else:
                    self.ctx.error("E503", f"{path.name}, row {i + 1 + has_header}: {problem}", load.span)
                    return None
            cells.append(row)
        total = sum(len(r) for r in rows)
        if names and len(names) == total:
            return self.element_cells(rows, has_header, path, load, squeeze)
        if names:
            i, c = names[0]
            self.ctx.error("E503", f"{path.name}, row {i + 1 + has_header}: '{_clip(c)}' is not a number", load.span)
            return None
        array = _cells_array(cells)
        return array[:, 0] if squeeze else array

    def element_cells(self, rows: list, has_header: bool, path: Path, load: ast.Load, squeeze: bool) -> Optional[ElementCells]:
        """Cells that all name elements: their ordinals, if every one is an element of the same enumeration."""
        names = self.ctx.names
        owner, out = None, []
        for i, r in enumerate(rows):
            row = []
            for c in r:
                kind, payload = names.get(c) or (None, None)
                if kind != "element":
                    self.ctx.error("E503", f"{path.name}, row {i + 1 + has_header}: '{c}' is neither a number nor an element of an enumeration",
                                   load.span, hint=suggest(c, names.named(("element",))))
                    return None
                if owner is not None and payload[0] != owner:
                    self.ctx.error("E503", f"{path.name}, row {i + 1 + has_header}: '{c}' is an element of '{payload[0]}', "
                                           f"the cells before it of '{owner}'", load.span,
                                   hint="a table holds elements of one enumeration")
                    return None
                owner = payload[0]
                row.append(payload[1])
            out.append(row)
        array = np.array(out, dtype=np.int64)
        return ElementCells(array[:, 0] if squeeze else array, owner)

    def header_matches(self, header: list, domains: list, path: Path, load: ast.Load) -> bool:
        """A 2-D table's header must name the second index set's elements, in order, when that set is an enumeration."""
        if len(domains) != 2 or domains[1].index_ty.kind != "enum":
            return True  # numbered columns: the header is only a caption
        second = domains[1]
        labels = self.ctx.sets[second.index_ty.enum].elements
        want = [labels[v] for v in second.values()]
        if header == want:
            return True
        which = f"'{second.name}'" if second.name else "the second index set"
        diff = next((j for j, (a, b) in enumerate(zip(header, want, strict=False)) if a != b), min(len(header), len(want)))
        got = f"'{header[diff]}'" if diff < len(header) else "nothing"
        expect = f"'{want[diff]}'" if diff < len(want) else "no more columns"
        self.ctx.error("E503", f"the header of {path.name} does not match the elements of {which}: column {diff + 1} is {got}, "
                               f"expected {expect}", load.span,
                       notes=[f"header: {', '.join(header)}", f"{which}: {', '.join(want)}"],
                       hint="the columns must name the second index set's elements in its order (the rows follow the first)")
        return False

    def column_index(self, header: Optional[list], path: Path, load: ast.Load) -> Optional[int]:
        if header is None:
            self.ctx.error("E503", f"{path.name} has no header row, so 'column {load.column}' cannot be found", load.span)
            return None
        if load.column not in header:
            self.ctx.error("E503", f"{path.name} has no column '{load.column}'", load.span,
                           hint=suggest(load.column, header) or f"its columns are: {', '.join(header)}")
            return None
        return header.index(load.column)

    def select_rows(self, array, rel: str, load: ast.Load):
        """``rows a..b`` (1-based, inclusive) of the file's data rows (a float array or :class:`ElementCells`)."""
        if isinstance(array, ElementCells):
            got = self.select_rows(array.array, rel, load)
            return None if got is None else ElementCells(got, array.enum)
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

    def as_table(self, array, rel: str, load: ast.Load, item: ast.ConstDecl, shape: tuple) -> Optional[TableData]:
        """The values as a table of ``shape``: ints where every value is whole (and fits 64 bits), else reals (or bools, or elements).

        Values a table cannot hold exactly -- integers beyond 64 bits, NaN and
        infinities -- are refused (E503), naming the first one.
        """
        problem = None if isinstance(array, ElementCells) else _unrepresentable(array)
        if problem is not None:
            self.ctx.error("E503", f"{rel}: {problem}", load.span,
                           hint="tables hold 64-bit integers and finite 64-bit reals")
            return None
        if isinstance(array, ElementCells):
            ty, array = ir.enum_ty(array.enum), array.array
        elif array.dtype == np.bool_:
            ty = BOOL
        elif np.issubdtype(array.dtype, np.integer):
            ty, array = INT, array.astype(np.int64)
        elif np.issubdtype(array.dtype, np.floating):
            if np.all(array == np.round(array)) and np.all(np.abs(array) < 2.0**63):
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


_INTEGER_CELL = re.compile(r"[-+]?[0-9]+")


#: The value :func:`_cell` gives a cell that is no number at all (it may name an element).
_NOT_A_NUMBER = object()


def _cell(text: str) -> tuple[object, Optional[str]]:
    """A CSV cell's value (an exact int, a float, or 1/0 for true/false), or what is wrong with it."""
    low = text.lower()
    if low in ("true", "false"):
        return (1 if low == "true" else 0), None
    if _INTEGER_CELL.fullmatch(text):
        value = int(text)
        if not -INT_MAX - 1 <= value <= INT_MAX:
            return None, f"{_clip(text)} is beyond 64-bit integers (at most {INT_MAX})"
        return value, None
    try:
        value = float(text)
    except ValueError:
        return _NOT_A_NUMBER, f"'{_clip(text)}' is not a number"
    if not math.isfinite(value):
        return None, f"'{_clip(text)}' is not a finite number"
    return value, None


def _cells_array(cells: list) -> np.ndarray:
    """The cells as one array: int64 when every cell is an int (exactly, even beyond 2**53), else float64."""
    if all(isinstance(v, int) for row in cells for v in row):
        return np.array(cells, dtype=np.int64).reshape(len(cells), -1)
    return np.array(cells, dtype=np.float64).reshape(len(cells), -1)


def _unrepresentable(array: np.ndarray) -> Optional[str]:
    """What in ``array`` no table can hold (NaN, infinities, integers beyond int64), or ``None``."""
    if np.issubdtype(array.dtype, np.floating):
        bad = ~np.isfinite(array)
        if bad.any():
            where = np.unravel_index(int(np.flatnonzero(bad)[0]), array.shape)
            return f"the value at index {_index_text(where)} is {array[where]}, not a finite number"
    elif np.issubdtype(array.dtype, np.unsignedinteger) and array.size and array.max() > INT_MAX:
        where = np.unravel_index(int(np.argmax(array > INT_MAX)), array.shape)
        return f"the value at index {_index_text(where)} is {array[where]}, beyond 64-bit integers (at most {INT_MAX})"
    return None


def _index_text(where: tuple) -> str:
    return "(" + ", ".join(str(int(i)) for i in where) + ")" if len(where) != 1 else str(int(where[0]))


def _clip(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters (a cell in a message, not the whole of a huge one)."""
    return text if len(text) <= limit else text[:limit] + "..."
