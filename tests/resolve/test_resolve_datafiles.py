"""Unit tests of data files (mdpdsl.resolve.datafiles): the {param} path rule, reading, checks, the record on the IR."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from support.paths import EXAMPLES

import mdpdsl
from mdpdsl import MdpdslError
from mdpdsl.executors import data_files, model_source
from mdpdsl.ir import DataFileRecord
from mdpdsl.resolve.datafiles import fill_path_params, shown_path

HEAD = "mdp m\ndiscount 0.9\nstate x : 0..1\naction a : skip\n"


def check(text: str, base: Path, **params):
    return mdpdsl.check(HEAD + text, path=str(base / "m.mdp"), base_dir=base, params=params)


def error(text: str, base: Path, **params):
    with pytest.raises(MdpdslError) as info:
        check(text, base, **params)
    return info.value.diagnostics


# ---------------------------------------------------------------- the {param} rule


def test_placeholders_are_filled_with_parameter_values_as_shown():
    params = {"N": 12, "hard": True, "p": 0.25}
    assert fill_path_params("data/h_{N}.csv", params) == "data/h_12.csv"
    assert fill_path_params("{hard}/{p}_{N}_{N}.npy", params) == "true/0.25_12_12.npy"
    assert fill_path_params("plain.csv", params) == "plain.csv"


def test_what_is_not_a_parameter_placeholder_stays_as_written():
    seen = []
    out = fill_path_params("a_{M}_{N}_{1x}_{}.csv", {"N": 3}, on_unknown=seen.append)
    assert out == "a_{M}_3_{1x}_{}.csv" and seen == ["M"]
    assert fill_path_params("a_{M}.csv", {}) == "a_{M}.csv"  # without a callback nothing is reported


def test_the_resolver_and_the_executors_fill_paths_alike(tmp_path):
    for n in (3, 5):
        (tmp_path / f"t_{n}.csv").write_text("\n".join(str(i) for i in range(n)) + "\n")
    mir = check("param N = 3\nconst t[1..N] = load \"t_{N}.csv\"\n", tmp_path)
    assert set(mir.data_files) == {"t_3.csv"}
    assert mir.data_files["t_3.csv"].written == "t_{N}.csv"
    assert set(data_files(mir, {"N": 5}, str(tmp_path))) == {"t_5.csv"}
    assert data_files(mir, {"N": 5}, str(tmp_path))["t_5.csv"] == (tmp_path / "t_5.csv").read_bytes()


def test_a_placeholder_that_is_no_parameter_is_e502(tmp_path):
    (d,) = error("param N = 3\nconst t[1..N] = load \"t_{M}.csv\"\n", tmp_path)
    assert d.code == "E502" and d.message == "'{M}' in the path of 't' is not a parameter"


# ---------------------------------------------------------------- the record on the IR


def test_the_ir_records_each_file_read(tmp_path):
    csv = tmp_path / "data" / "v.csv"
    csv.parent.mkdir()
    csv.write_text("x,y\n1,2\n3,4\n")
    np.save(tmp_path / "g.npy", np.arange(4).reshape(2, 2))
    mir = check("const a[1..2] = load \"data/v.csv\" column x\nconst b[1..2] = load \"data/v.csv\" column y\n"
                "const g[1..2, 1..2] = load \"g.npy\"\n", tmp_path)
    assert mir.data_files == {
        "data/v.csv": DataFileRecord("data/v.csv", "data/v.csv", str(csv.resolve()), hashlib.sha256(csv.read_bytes()).hexdigest()),
        "g.npy": DataFileRecord("g.npy", "g.npy", str((tmp_path / "g.npy").resolve()),
                                hashlib.sha256((tmp_path / "g.npy").read_bytes()).hexdigest()),
    }
    assert mir.tables["a"].array.tolist() == [1, 3] and mir.tables["g"].array.tolist() == [[0, 1], [2, 3]]


def test_a_model_without_data_files_records_none():
    assert mdpdsl.check(HEAD).data_files == {}


def test_model_source_ships_the_recorded_files_and_notices_a_change(tmp_path):
    (tmp_path / "t.csv").write_text("1\n2\n")
    mir = check("const t[1..2] = load \"t.csv\"\n", tmp_path)
    assert model_source(mir).files == {"t.csv": b"1\n2\n"}
    (tmp_path / "t.csv").write_text("1\n5\n")
    with pytest.raises(MdpdslError) as info:
        model_source(mir)
    assert info.value.diagnostics[0].code == "E502"
    assert info.value.diagnostics[0].message == "data file changed since the model was checked: t.csv"


def test_the_example_records_its_csv():
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    (record,) = mir.data_files.values()
    assert record.path == "data/case010.csv" and Path(record.resolved) == (EXAMPLES / "data" / "case010.csv").resolve()


# ---------------------------------------------------------------- reading and checking


def test_csv_cells_header_column_rows_and_types(tmp_path):
    (tmp_path / "c.csv").write_text("\ufeffid,v,ok\n\n 1 , 1.5 ,true\n2,2,False\r\n3,3,TRUE\n")
    mir = check("const v[1..2] = load \"c.csv\" column v rows 2..3\nconst ok[1..3] = load \"c.csv\" column ok\n", tmp_path)
    assert mir.tables["v"].array.tolist() == [2, 3] and mir.tables["v"].ty.kind == "int"
    assert mir.tables["ok"].array.tolist() == [1, 0, 1]


def test_a_bool_npy_is_a_bool_table_and_a_real_one_stays_real(tmp_path):
    np.save(tmp_path / "b.npy", np.array([True, False]))
    np.save(tmp_path / "r.npy", np.array([0.5, 2.0]))
    mir = check("const b[1..2] = load \"b.npy\"\nconst r[1..2] = load \"r.npy\"\n", tmp_path)
    assert mir.tables["b"].ty.kind == "bool" and mir.tables["r"].ty.kind == "real"
    assert mir.tables["r"].array.dtype == np.float64


@pytest.mark.parametrize("content, decl, message", [
    ("1\n2\n3\n", "const t[1..2] = load \"f.csv\"", "f.csv gives 3 value(s), but 't' needs 2, one per element of its index set"),
    ("1,2\n3\n", "const t[1..2] = load \"f.csv\"", "f.csv: rows have different numbers of columns ([1, 2])"),
    ("x\n1\nzz\n", "const t[1..2] = load \"f.csv\" column x", "f.csv, row 3: 'zz' is not a number"),
    ("1\n2\n", "const t[1..2] = load \"f.csv\" column x", "f.csv has no header row, so 'column x' cannot be found"),
    ("", "const t[1..2] = load \"f.csv\"", "f.csv is empty"),
    ("1\n2\n", "const t[1..2] = load \"f.csv\" rows 2..3", "rows 2..3 requested, but f.csv has 2 data row(s)"),
    ("1,2\n3,4\n", "const t[1..2, 1..3] = load \"f.csv\"",
     "f.csv has shape (2, 2); the index domains of 't' give (2, 3)"),
])
def test_csv_problems_are_e503(tmp_path, content, decl, message):
    (tmp_path / "f.csv").write_text(content)
    (d,) = error(decl + "\n", tmp_path)
    assert (d.code, d.message) == ("E503", message)


def test_column_on_an_npy_and_unknown_suffixes_are_e503(tmp_path):
    np.save(tmp_path / "g.npy", np.arange(2))
    (tmp_path / "g.json").write_text("[1, 2]")
    assert error("const t[1..2] = load \"g.npy\" column x\n", tmp_path)[0].message == "'column' only applies to .csv files"
    assert error("const t[1..2] = load \"g.json\"\n", tmp_path)[0].message == "unsupported data file type '.json' (use .csv or .npy)"


def test_a_truncated_npy_is_e503(tmp_path):
    (tmp_path / "g.npy").write_bytes(b"")
    (d,) = error("const t[1..2] = load \"g.npy\"\n", tmp_path)
    assert d.code == "E503" and d.message.startswith("cannot read g.npy: ")


def test_a_missing_file_names_the_filled_in_path(tmp_path):
    (d,) = error("param N = 4\nconst t[1..N] = load \"h_{N}.csv\"\n", tmp_path)
    assert (d.code, d.message) == ("E502", "data file not found: h_4.csv")
    assert d.notes[0] == "the path is 'h_{N}.csv' with its parameters filled in"
    assert d.hint == "paths are relative to the directory of the .mdp file"


def test_shown_path_is_relative_below_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shown_path(tmp_path / "a" / "b.csv") == str(Path("a") / "b.csv")
    assert shown_path(Path("/nonexistent-root/x.csv")) == "/nonexistent-root/x.csv"
