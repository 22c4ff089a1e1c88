"""mdpdsl.files: atomic writes leave nothing behind on failure; JSON takes numpy values."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from mdpdsl.errors import MdpdslError
from mdpdsl.files import (
    atomic_write,
    atomic_write_text,
    dumps_json,
    ensure_directory,
    json_default,
    open_npz,
)


def test_atomic_write_replaces_the_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    assert atomic_write(target, lambda f: f.write(b"new")) == target
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_failure_leaves_no_temp_file_and_keeps_the_old_contents(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("what the user had")

    def writer(f):
        f.write(b"half of it")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(target, writer)
    assert target.read_text() == "what the user had"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_interrupted_leaves_no_temp_file(tmp_path):
    def writer(f):
        f.write(b"x")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "new.bin", writer)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_into_a_missing_directory_is_a_diagnostic(tmp_path):
    with pytest.raises(MdpdslError) as exc:
        atomic_write(tmp_path / "nope" / "out.txt", lambda f: f.write(b""))
    assert exc.value.diagnostics[0].code == "E803"
    assert "does not exist" in exc.value.diagnostics[0].message


def test_atomic_write_text_joins_generated_parts(tmp_path):
    out = atomic_write_text(tmp_path / "t.txt", (f"{i}\n" for i in range(3)))
    assert out.read_text(encoding="utf-8") == "0\n1\n2\n"


def test_ensure_directory(tmp_path):
    assert ensure_directory(tmp_path / "d").is_dir()
    assert ensure_directory(tmp_path / "d").is_dir()  # existing: fine
    (tmp_path / "f").write_text("")
    for bad in (tmp_path / "f", tmp_path / "a" / "b"):
        with pytest.raises(MdpdslError) as exc:
            ensure_directory(bad)
        assert exc.value.diagnostics[0].code == "E803"


def test_json_encodes_numpy_scalars_and_arrays():
    obj = {"i": np.int64(7), "f": np.float32(0.5), "b": np.bool_(True), "a": np.arange(3), "m": np.eye(2),
           "zero_d": np.array(2.5)}
    text = dumps_json(obj)
    assert json.loads(text) == {"i": 7, "f": 0.5, "b": True, "a": [0, 1, 2], "m": [[1.0, 0.0], [0.0, 1.0]],
                                "zero_d": 2.5}
    assert type(json_default(np.int32(3))) is int
    assert text == json.dumps(json.loads(text), indent=2)  # the CLI's layout: indent 2


def test_json_default_refuses_other_objects():
    with pytest.raises(TypeError):
        json.dumps({"x": object()}, default=json_default)


def test_open_npz_checks_the_kind(tmp_path):
    meta = np.frombuffer(json.dumps({"kind": "mdpdsl.Policy"}).encode(), dtype=np.uint8)
    path = atomic_write(tmp_path / "p.npz", lambda f: np.savez_compressed(f, meta=meta, x=np.arange(4)))
    with open_npz(path, "mdpdsl.Policy", "a policy") as (z, m):
        assert m["kind"] == "mdpdsl.Policy" and z["x"].tolist() == [0, 1, 2, 3]
    with pytest.raises(MdpdslError, match="is not an mdpdsl model"):
        with open_npz(path, "mdpdsl.CompiledModel", "an mdpdsl model"):
            pass
    with pytest.raises(MdpdslError, match="no such file"):
        with open_npz(tmp_path / "missing.npz", "mdpdsl.Policy", "a policy"):
            pass


def test_atomic_write_turns_os_errors_into_diagnostics_and_cleans_up(tmp_path):
    def full_disk(f):
        f.write(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(MdpdslError) as exc:
        atomic_write(tmp_path / "out.bin", full_disk)
    assert exc.value.diagnostics[0].code == "E803"
    assert exc.value.diagnostics[0].message == f"cannot write {tmp_path / 'out.bin'}: No space left on device"
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_refuses_directories_devices_and_files_as_parents(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("")
    for target, says in ((tmp_path / "d", "it is a directory"), ("/dev/null", "is not a regular file"),
                         (tmp_path / "f" / "x", "is not a directory"), ("/proc/x.bin", "cannot create a file in /proc")):
        with pytest.raises(MdpdslError) as exc:
            atomic_write(target, lambda f: f.write(b""))
        assert exc.value.diagnostics[0].code == "E803" and says in exc.value.diagnostics[0].message, target
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]


def test_new_file_mode_follows_the_umask_and_keeps_existing_modes(tmp_path):
    from mdpdsl.files import new_file_mode

    old = os.umask(0o027)
    try:
        assert new_file_mode(tmp_path / "new") == 0o640
        out = atomic_write(tmp_path / "new", lambda f: f.write(b"x"))
        assert stat.S_IMODE(out.stat().st_mode) == 0o640
        os.chmod(out, 0o604)
        atomic_write(out, lambda f: f.write(b"y"))
        assert stat.S_IMODE(out.stat().st_mode) == 0o604
    finally:
        os.umask(old)


def test_make_directory_creates_parents_and_reports_what_is_in_the_way(tmp_path):
    from mdpdsl.files import make_directory

    assert make_directory(tmp_path / "a" / "b").is_dir()
    (tmp_path / "f").write_text("")
    for bad in (tmp_path / "f", tmp_path / "f" / "g", "/proc/mdpdsl-test"):
        with pytest.raises(MdpdslError) as exc:
            make_directory(bad)
        assert exc.value.diagnostics[0].code == "E803"
    with pytest.raises(MdpdslError):
        ensure_directory("/proc/mdpdsl-test")
