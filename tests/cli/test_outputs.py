"""Files the command line writes and reads (issue 15, part b): never a crash, never the user's data lost.

- outputs that cannot be written are ``E803`` diagnostics, for every command that writes;
- inputs are never overwritten, existing files only with ``--force``;
- new files get the umask's mode, replaced files keep theirs;
- SIGTERM removes temporary files as Ctrl-C does;
- damaged, foreign or non-regular ``.npz`` inputs are ``E803`` diagnostics;
- ``--json`` is standard JSON (``null`` for NaN and infinities).

The wording of most of these diagnostics is pinned by ``test_cli_golden.py``;
here are the cases whose text depends on the user or the machine, and the
behaviour on disk.  Run as root, read-only directories cannot be tested with
``chmod`` (root writes anyway): those tests are skipped, and ``/sys`` (no new
files, even for root) and ``/proc`` stand in for an unwritable directory.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.inprocess import run
from support.paths import ROOT
from support.texts import FOREST

import mdpdsl
from mdpdsl.errors import MdpdslError
from mdpdsl.files import atomic_write, check_output, dumps_json, guard_outputs, note_input
from mdpdsl.policy import load_policy
from mdpdsl.solvers import solve

EXAMPLES = ROOT / "examples"
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


WITH_DATA = """\
mdp weights
param G = 0.9
discount G
const W[1..3] = load "weights.csv"
state k : 1..3 init 1
action stay : k' = k
action next : k' = min(k + 1, 3)
reward r : W[k]
"""




def assert_diagnostic(result, code: str, *fragments: str) -> None:
    rc, _, err = result
    assert rc == 1, err
    assert f"error[{code}]" in err, err
    assert "internal error" not in err and "Traceback" not in err, err
    for f in fragments:
        assert f in err, err


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A scratch directory (the working directory) with the forest model and a model that loads a CSV file."""
    (tmp_path / "forest.mdp").write_text(FOREST)
    (tmp_path / "weights.mdp").write_text(WITH_DATA)
    (tmp_path / "weights.csv").write_text("1\n2\n3\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture
def umask():
    """Set the process's umask for one test (restored afterwards)."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda m: os.umask(m)
    os.umask(old)


# ---------------------------------------------------------------- outputs that cannot be written

#: Every command that writes a file, with the path of the file it writes in ``{out}``.
WRITERS = {
    "solve -o": ("solve", "forest.mdp", "-o", "{out}/policy.npz"),
    "solve --csv": ("solve", "forest.mdp", "--csv", "{out}/policy.csv"),
    "solve --bilevel -o": ("solve", EXAMPLES / "rover_visit.mdp", "-p", "N=4", "--bilevel", "-o", "{out}/mission.npz"),
    "compile -o": ("compile", "forest.mdp", "-o", "{out}/forest.npz"),
    "export drn": ("export", "forest.mdp", "-f", "drn", "-o", "{out}/forest.drn"),
    "export prism": ("export", "forest.mdp", "-f", "prism", "-o", "{out}/forest"),
    "render": ("render", EXAMPLES / "rover_visit.mdp", "-p", "N=4", "--field", "-o", "{out}/field.png"),
    "study -o": ("study", "forest.mdp", "--vary", "S=3,4", "-o", "{out}/rows.csv"),
    "experiment": ("experiment", "tradeoff", "forest.mdp", "-o", "{out}/run"),
}


@pytest.mark.parametrize("where", ["/proc", "/sys"])
@pytest.mark.parametrize("name", sorted(WRITERS))
def test_an_unwritable_directory_is_a_diagnostic(work, name, where):
    argv = [str(a).replace("{out}", where) for a in WRITERS[name]]
    result = run(*argv)
    assert_diagnostic(result, "E803", where)


@pytest.mark.skipif(IS_ROOT, reason="root writes into read-only directories; /proc and /sys cover this as root")
@pytest.mark.parametrize("name", sorted(WRITERS))
def test_a_read_only_directory_is_a_diagnostic(work, name):
    ro = work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        argv = [str(a).replace("{out}", "ro") for a in WRITERS[name]]
        assert_diagnostic(run(*argv), "E803", "ro")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("name", ["solve -o", "solve --csv", "compile -o", "export drn", "render", "study -o"])
def test_an_existing_directory_as_the_output_file_is_a_diagnostic(work, name):
    argv = [str(a).replace("{out}/", "") for a in WRITERS[name]]
    target = Path(argv[argv.index("-o") + 1] if "-o" in argv else argv[argv.index("--csv") + 1])
    target.mkdir()
    assert_diagnostic(run(*argv), "E803", f"{target}: it is a directory")
    assert list(target.iterdir()) == []


def test_a_name_longer_than_the_file_system_allows(work):
    assert_diagnostic(run("solve", "forest.mdp", "-o", "p" * 300 + ".npz"), "E803", "File name too long")


# ---------------------------------------------------------------- nothing the user has is lost


@pytest.mark.parametrize("name", sorted(set(WRITERS) - {"export prism", "experiment"}))
def test_an_existing_output_is_kept_unless_forced(work, name):
    argv = [str(a).replace("{out}/", "") for a in WRITERS[name]]
    target = Path(argv[argv.index("-o") + 1] if "-o" in argv else argv[argv.index("--csv") + 1])
    target.write_bytes(b"what the user had")
    assert_diagnostic(run(*argv), "E803", f"refusing to overwrite {target}: the file already exists", "--force")
    assert target.read_bytes() == b"what the user had"
    rc, _, err = run(*argv, "--force")
    assert rc == 0, err
    assert target.read_bytes() != b"what the user had"


def test_export_into_a_directory_refuses_to_replace_earlier_files(work):
    assert run("export", "forest.mdp", "-f", "prism", "-o", "out")[0] == 0
    before = {p.name: p.read_bytes() for p in (work / "out").iterdir()}
    assert_diagnostic(run("export", "forest.mdp", "-f", "prism", "-o", "out"), "E803", "already exists")
    assert {p.name: p.read_bytes() for p in (work / "out").iterdir()} == before
    assert run("export", "forest.mdp", "-f", "prism", "-o", "out", "--force")[0] == 0


@pytest.mark.parametrize("option", ["-o", "--csv"])
@pytest.mark.parametrize("victim", ["weights.mdp", "weights.csv"])
def test_inputs_are_never_overwritten_even_with_force(work, option, victim):
    before = (work / victim).read_bytes()
    assert_diagnostic(run("solve", "weights.mdp", option, victim, "--force"), "E803",
                      f"refusing to overwrite {victim}: it is an input of this command")
    assert (work / victim).read_bytes() == before


def test_inputs_are_recognised_through_symbolic_links(work):
    (work / "link.npz").symlink_to("forest.mdp")
    assert_diagnostic(run("compile", "forest.mdp", "-o", "link.npz", "--force"), "E803", "it is an input")
    assert (work / "forest.mdp").read_text() == FOREST


def test_compile_and_study_refuse_their_inputs(work):
    assert_diagnostic(run("compile", "forest.mdp", "-o", "forest.mdp"), "E803", "it is an input")
    assert_diagnostic(run("study", "weights.mdp", "--vary", "G=0.8,0.9", "-o", "weights.csv", "--force"), "E803",
                      "it is an input")
    assert (work / "forest.mdp").read_text() == FOREST and (work / "weights.csv").read_text() == "1\n2\n3\n"


def test_npz_files_read_are_inputs(tmp_path):
    policy = solve(mdpdsl.compile(FOREST), "vi").save(tmp_path / "p.npz")
    with guard_outputs(force=True):
        load_policy(policy)
        with pytest.raises(MdpdslError, match="it is an input"):
            check_output(policy)


def test_experiment_refuses_an_earlier_run_unless_resumed_or_forced(work):
    run_dir = work / "run"
    run_dir.mkdir()
    (run_dir / "results.csv").write_text("earlier rows\n")
    # Refused before anything runs (the model is not even read: the path need not be a model).
    assert_diagnostic(run("experiment", "tradeoff", "no-such-model.mdp", "-o", "run"), "E803",
                      "refusing to overwrite run/results.csv")
    assert (run_dir / "results.csv").read_text() == "earlier rows\n"
    # With --resume (or --force) the run goes on to read the model.
    assert_diagnostic(run("experiment", "tradeoff", "no-such-model.mdp", "-o", "run", "--resume"), "E803",
                      "no such file: no-such-model.mdp")


def test_fmt_write_still_rewrites_its_input(work):
    (work / "messy.mdp").write_text(FOREST.replace("discount 0.96", "discount   0.96"))
    assert run("fmt", "-w", "messy.mdp")[0] == 0
    assert "discount 0.96" in (work / "messy.mdp").read_text()


def test_the_guard_lets_a_command_rewrite_its_own_outputs(tmp_path):
    target = tmp_path / "rows.csv"
    with guard_outputs(force_hint="pass --force"):
        atomic_write(target, lambda f: f.write(b"row 1\n"))
        atomic_write(target, lambda f: f.write(b"rows 1-2\n"))  # written in this run: replaced
        note_input(tmp_path / "input.csv")
        with pytest.raises(MdpdslError, match="it is an input"):
            check_output(tmp_path / "input.csv")
        other = tmp_path / "other.csv"
        other.write_text("kept")
        with pytest.raises(MdpdslError) as exc:
            atomic_write(other, lambda f: f.write(b"lost"))
        assert exc.value.diagnostics[0].hint == "pass --force"
        with guard_outputs(force=True):  # a nested guard shares the inputs
            atomic_write(other, lambda f: f.write(b"replaced"))
            with pytest.raises(MdpdslError, match="it is an input"):
                check_output(tmp_path / "input.csv")
    assert target.read_text() == "rows 1-2\n" and other.read_text() == "replaced"
    atomic_write(other, lambda f: f.write(b"the API replaces"))  # no guard: the Python API overwrites
    assert other.read_text() == "the API replaces"


# ---------------------------------------------------------------- file modes


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_outputs_get_the_umask_mode(work, umask, mask, mode):
    umask(mask)
    assert run("solve", "forest.mdp", "-o", "p.npz", "--csv", "p.csv")[0] == 0
    assert run("export", "forest.mdp", "-f", "prism", "-o", "out")[0] == 0
    for f in [work / "p.npz", work / "p.csv", *(work / "out").iterdir()]:
        assert stat.S_IMODE(f.stat().st_mode) == mode, f


def test_a_replaced_file_keeps_its_mode(work, umask):
    umask(0o022)
    (work / "p.csv").write_text("old")
    os.chmod(work / "p.csv", 0o640)
    assert run("solve", "forest.mdp", "--csv", "p.csv", "--force")[0] == 0
    assert stat.S_IMODE((work / "p.csv").stat().st_mode) == 0o640
    assert (work / "p.csv").read_text().startswith("state,age,action,value")


def test_streamed_actions_files_follow_the_same_rules(work, umask):
    umask(0o027)
    model = EXAMPLES / "rover_visit.mdp"
    rc, _, err = run("solve", model, "-p", "N=4", "--backend", "backward", "--actions-dir", "acts")
    assert rc == 0, err
    files = sorted((work / "acts").iterdir())
    assert files and all(stat.S_IMODE(f.stat().st_mode) == 0o640 for f in files)
    assert_diagnostic(run("solve", model, "-p", "N=4", "--backend", "backward", "--actions-dir", "acts"), "E803",
                      "already exists")


# ---------------------------------------------------------------- SIGTERM


def test_sigterm_during_a_csv_write_removes_the_temporary_file(tmp_path):
    (tmp_path / "forest.mdp").write_text(FOREST)
    env = {k: v for k, v in os.environ.items() if k != "MDPDSL_DEBUG"}
    # A million states: writing their CSV takes seconds, solving them (capped) a fraction of that.
    proc = subprocess.Popen([sys.executable, "-m", "mdpdsl", "solve", "forest.mdp", "-p", "S=1000000",
                             "--max-iter", "2", "--csv", "policy.csv"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".policy.csv.*.tmp")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the CSV write never started"
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, err
    assert err.strip().endswith("mdpdsl: terminated"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["forest.mdp"]  # no temporary file, no half CSV


# ---------------------------------------------------------------- inputs that are not what they should be


@pytest.fixture
def npz_files(tmp_path):
    """A solved policy, and damaged or foreign files beside it."""
    m = mdpdsl.compile(FOREST)
    policy = solve(m, "vi").save(tmp_path / "policy.npz")
    data = policy.read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "garbage.npz").write_bytes(os.urandom(4096).replace(b"PK", b"pk"))
    np.save(tmp_path / "array.npy", np.arange(3))
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "dangling.npz").symlink_to(tmp_path / "nowhere.npz")
    os.mkfifo(tmp_path / "fifo.npz")
    (tmp_path / "dir.npz").mkdir()
    m.save(tmp_path / "model.npz")
    return tmp_path


@pytest.mark.parametrize("name, says", [
    ("truncated.npz", "damaged or truncated"),
    ("garbage.npz", "is not a file written by mdpdsl (it is not an .npz archive)"),
    ("array.npz", "(it is a .npy array)"),
    ("empty.npz", "(it is empty)"),
    ("dangling.npz", "it is a broken symbolic link"),
    ("fifo.npz", "it is not a regular file"),
    ("dir.npz", "is a directory, not an .npz file"),
    ("missing.npz", "no such file"),
    ("model.npz", "is not an mdpdsl policy (it holds mdpdsl.CompiledModel)"),
])
def test_a_bad_policy_file_is_a_diagnostic(npz_files, name, says):
    with pytest.raises(MdpdslError) as exc:
        load_policy(npz_files / name)
    d = exc.value.diagnostics[0]
    assert d.code == "E803" and says in d.message, d.message
    assert "pickled" not in d.message and "not found" not in d.message


def test_dev_zero_is_not_a_regular_file():
    with pytest.raises(MdpdslError, match="not a regular file"):
        load_policy("/dev/zero")


def test_a_damaged_member_is_a_diagnostic(tmp_path):
    # A well-formed archive whose member fails its CRC: np.load succeeds, reading the array fails.
    good = solve(mdpdsl.compile(FOREST), "vi").save(tmp_path / "p.npz")
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(tmp_path / "plain.npz", **arrays)  # stored, not compressed: the bytes are findable
    raw = bytearray((tmp_path / "plain.npz").read_bytes())
    at = raw.find(b"\x93NUMPY", raw.find(b"values.npy")) + 130  # inside the values, after the .npy header
    raw[at:at + 8] = b"\xff" * 8
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(MdpdslError) as exc:
        load_policy(tmp_path / "bad.npz")
    d = exc.value.diagnostics[0]
    assert d.code == "E803" and "damaged or truncated" in d.message, d.message


def test_bad_files_for_plan_simulate_export_and_load(npz_files, monkeypatch):
    monkeypatch.chdir(npz_files)
    (npz_files / "forest.mdp").write_text(FOREST)
    rover = EXAMPLES / "rover_visit.mdp"
    for argv in (("plan", rover, "--policy", "truncated.npz", "--from", "x=1,y=1"),
                 ("plan", rover, "--policy", "garbage.npz", "--from", "x=1,y=1"),
                 ("simulate", "forest.mdp", "--policy", "dir.npz"),
                 ("export", "truncated.npz", "-f", "drn", "-o", "out.drn")):
        assert_diagnostic(run(*argv), "E803", str(argv[3] if argv[0] != "export" else argv[1]))
    with pytest.raises(MdpdslError, match="damaged or truncated"):
        mdpdsl.load(npz_files / "truncated.npz")


def test_a_data_file_name_longer_than_name_max(tmp_path):
    text = WITH_DATA.replace('"weights.csv"', '"' + "w" * 300 + '.csv"')
    with pytest.raises(MdpdslError) as exc:
        mdpdsl.compile(text, base_dir=tmp_path)
    d = exc.value.diagnostics[0]
    assert d.code == "E502" and "File name too long" in d.message and d.span is not None
    (tmp_path / "long.mdp").write_text(text)
    assert_diagnostic(run("check", tmp_path / "long.mdp"), "E502", "File name too long")


# ---------------------------------------------------------------- JSON


def test_json_has_no_nan_or_infinity():
    text = dumps_json({"a": float("nan"), "b": [float("inf"), -np.inf, 1.5], "c": np.array([np.nan, 2.0]),
                       "d": np.float64("nan"), "e": {"f": (np.inf,)}})

    def refuse(constant):
        raise AssertionError(f"{constant} in {text}")

    assert json.loads(text, parse_constant=refuse) == {"a": None, "b": [None, None, 1.5], "c": [None, 2.0], "d": None,
                                                       "e": {"f": [None]}}


def test_simulate_one_episode_reports_std_and_stderr_as_undefined(work):
    rc, out, err = run("simulate", "forest.mdp", "-n", "1", "--json")
    assert rc == 0, err
    report = json.loads(out, parse_constant=lambda c: pytest.fail(c))
    assert report["n"] == 1 and report["std"] is None and report["stderr"] is None
    rc, out, _ = run("simulate", "forest.mdp", "-n", "1")
    assert rc == 0 and "std n/a, stderr n/a" in out
    rc, out, _ = run("simulate", "forest.mdp", "-n", "2")
    assert rc == 0 and "n/a" not in out
    from mdpdsl.simulate import simulate

    m = mdpdsl.compile(FOREST)
    res = simulate(m, solve(m, "vi"), n=1)
    assert np.isnan(res.std) and np.isnan(res.stderr) and res.summary()["std"] is None
