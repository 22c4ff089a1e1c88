"""Generated kernels (issue 17): the same matrices, diagnostics and solutions as the numpy evaluator.

Every build here runs twice, ``kernels="never"`` (the numpy evaluator, the
reference) and ``kernels="always"``, and the two must agree exactly: CSR
arrays, rewards, masks, terminal states, initial distribution, every reward
part — or, for a broken model, the rendered diagnostic.  Kernels are compiled
by numba (seconds per model), so the models are small; the disk cache makes
each kernel compile once per test session.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from support import kernel_models
from support.paths import GOLDEN, ROOT

import mdpdsl
from mdpdsl import ir
from mdpdsl.errors import MdpdslError
from mdpdsl.lower import Lowering, compile_ir, jit, kernelbuild, validate
from mdpdsl.lower.codegen import Unsupported, generate
from mdpdsl.solvers import solve

EXAMPLES = ROOT / "examples"

CASES = [
    ("rover_visit.mdp", {}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {}),
    ("forest.mdp", {"S": 10}),
    ("puterman.mdp", {}),
    ("slippery_grid.mdp", {}),
    ("rover_targets.mdp", {"N": 12, "TARGETS": 3}),
]


def build(mir, kernels):
    try:
        return compile_ir(mir, kernels=kernels, max_states=None)
    except MdpdslError as exc:
        return exc


def assert_same_model(a, b):
    assert a.P.shape == b.P.shape
    for field in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(a.P, field), getattr(b.P, field)), field
    for field in ("R", "mask", "terminal", "init_index", "init_prob", "layers"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None and y is None) or np.array_equal(x, y), field
    assert a.reward_parts.names == b.reward_parts.names
    for name in a.reward_parts.names:
        assert np.array_equal(a.reward_parts[name], b.reward_parts[name]), name


def assert_same_outcome(mir):
    """Both builds give the same model, or the same diagnostic."""
    ref, got = build(mir, "never"), build(mir, "always")
    if isinstance(ref, MdpdslError) or isinstance(got, MdpdslError):
        assert isinstance(ref, MdpdslError) and isinstance(got, MdpdslError), (ref, got)
        assert str(got) == str(ref)
        return ref
    assert_same_model(ref, got)
    return ref


@pytest.mark.parametrize("name,params", CASES)
def test_examples_build_identically(name, params):
    mir = mdpdsl.check_file(EXAMPLES / name, params)
    assert jit.declined(Lowering(mir)) is None  # the kernels really run
    assert not isinstance(assert_same_outcome(mir), MdpdslError)


FEW = settings(max_examples=14, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@FEW
@given(kernel_models.models())
def test_generated_models_build_identically(text):
    try:
        mir = mdpdsl.check(text)
    except MdpdslError:
        return  # rejected before lowering: nothing for the kernels to do
    assert jit.declined(Lowering(mir)) is None, jit.declined(Lowering(mir))
    if isinstance(assert_same_outcome(mir), MdpdslError):
        errors = []
        for kernels in ("never", "always"):
            with pytest.raises(MdpdslError) as e:
                validate(mir, kernels=kernels)
            errors.append(str(e.value))
        assert errors[0] == errors[1]


def golden_model_errors():
    out = []
    for txt in sorted(GOLDEN.glob("*.txt")):
        if "error[E40" in txt.read_text() and txt.with_suffix(".mdp").is_file():
            out.append(txt.with_suffix(".mdp").name)
    return out


@pytest.mark.parametrize("name", golden_model_errors())
def test_golden_model_errors_are_reported_identically(name):
    path = GOLDEN / name
    try:
        mir = mdpdsl.check_file(path)
    except MdpdslError:
        pytest.skip("rejected before lowering")
    ref = assert_same_outcome(mir)
    assert isinstance(ref, MdpdslError)
    if mir.discount < 1.0 or mir.clock is not None:  # else validate() is a full build, as above
        texts = []
        for kernels in ("never", "always"):
            with pytest.raises(MdpdslError) as e:
                validate(mir, kernels=kernels)
            texts.append(str(e.value))
        assert texts[0] == texts[1]


#: A constant to a state's integer power: numpy's vectorised power rounds 0.8 ^ 2 to 0.64, libm's pow (and
#: numba's ``**``) to 0.6400000000000001; the kernels read numpy's values from a table.
POWERS = """mdp powers
discount 0.9
state x : 0..5 init 0
state y : 0..3 init 0
formula flip(n) = (1 - 0.8 ^ n) / 2
action go : flip(x) : x' = min(x + 1, 5) | 1 - flip(x) : y' = min(y + 1, 3)
action back : 0.5 : x' = max(x - y, 0) | 0.5 : skip
reward r : 0.9 ^ (x - y) - 1.5 ^ y
"""


def test_real_powers_of_a_constant_are_numpys(monkeypatch):
    mir = mdpdsl.check(POWERS)
    assert jit.declined(Lowering(mir)) is None
    assert not isinstance(assert_same_outcome(mir), MdpdslError)
    ref = solve(compile_ir(mir, kernels="never"), "vi", tol=1e-13)
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    pol = solve(mir, "matrixfree", tol=1e-13)
    assert np.array_equal(np.asarray(pol.values), ref.values)


# ---------------------------------------------------------------- matrix-free solves


@pytest.mark.parametrize("name,params", CASES)
def test_matrixfree_is_bitwise_backward_or_vi(name, params, monkeypatch):
    mir = mdpdsl.check_file(EXAMPLES / name, params)
    model = compile_ir(mir)
    clocked = model.layers is not None
    ref = solve(model, "backward") if clocked else solve(model, "vi", tol=1e-13)
    exact = solve(model, "pi")
    for kernels in ("never", "always"):
        monkeypatch.setenv("MDPDSL_KERNELS", kernels)
        pol = solve(mir, "matrixfree", tol=1e-13)
        assert pol.info["kernels"] == (kernels == "always")
        assert np.array_equal(np.asarray(pol.values), ref.values), kernels
        assert np.array_equal(pol.actions, ref.actions), kernels
        assert pol.iterations == ref.iterations
        assert np.max(np.abs(np.asarray(pol.values) - exact.values)) <= 1e-12
        assert pol.value_at_init() == ref.value_at_init()


def test_matrixfree_keeps_the_initial_layer_and_writes_actions(tmp_path, monkeypatch):
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    full = solve(mir, "matrixfree")
    part = solve(mir, "matrixfree", keep_values="initial", actions_dir=str(tmp_path / "acts"))
    assert part.value_at_init() == full.value_at_init()
    assert part.info["peak_live_layers"] < full.info["peak_live_layers"]
    with pytest.raises(MdpdslError) as e:
        part.values[np.array([Lowering(mir).layer_size * 5])]
    assert e.value.diagnostics[0].code == "E802"
    L = Lowering(mir).layer_size
    for t in (0, 7, 20):
        acts = np.load(tmp_path / "acts" / f"actions_{t:05d}.npy")
        assert np.array_equal(acts, full.actions[t * L:(t + 1) * L])


def test_matrixfree_is_the_default_for_model_text():
    from mdpdsl.solvers.registry import choose_backend

    mir = mdpdsl.check_file(EXAMPLES / "forest.mdp")
    assert choose_backend(mir) == "matrixfree"
    assert choose_backend(compile_ir(mir)) == "vi"
    assert solve(mir).backend == "matrixfree"


def test_matrixfree_reports_model_errors_like_the_streamed_backward(monkeypatch):
    mir = mdpdsl.check_file(GOLDEN / "false_clock.mdp")
    texts = []
    for backend, kernels in (("backward", "never"), ("matrixfree", "never"), ("matrixfree", "always")):
        monkeypatch.setenv("MDPDSL_KERNELS", kernels)
        with pytest.raises(MdpdslError) as e:
            solve(mir, backend)
        texts.append(str(e.value))
    assert texts[0] == texts[1] == texts[2]


# ---------------------------------------------------------------- declining, flags


def test_the_generator_declines_what_it_does_not_know():
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    weird = dataclasses.replace(mir, actions=list(mir.actions))
    a = weird.actions[0]
    weird.actions[0] = dataclasses.replace(a, guard=ir.Fn("no_such_builtin", (ir.Lit(1.0, ir.REAL),), ir.BOOL))
    with pytest.raises(Unsupported, match="no_such_builtin"):
        generate(Lowering(weird))

    @dataclasses.dataclass
    class ActionWithMore(ir.ActionIR):
        successor_rewards: tuple = ()

    more = dataclasses.replace(mir, actions=list(mir.actions))
    more.actions[1] = ActionWithMore(**{f.name: getattr(mir.actions[1], f.name) for f in dataclasses.fields(ir.ActionIR)},
                                     successor_rewards=("x",))
    assert "ActionWithMore" in jit.declined(Lowering(more))
    # Declined: the numpy evaluator builds it, whatever the setting.
    assert_same_model(compile_ir(more, kernels="always"), compile_ir(mir, kernels="never"))


def test_an_unconfirmed_flag_falls_back_to_the_numpy_build(monkeypatch):
    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    ref = compile_ir(mir, kernels="never")
    real = jit.run_flagged

    def flag_state_7(call, ranges):
        results, code, kind = real(call, ranges)
        return results, 7, 1  # as if the kernel had flagged a clean state

    monkeypatch.setattr(kernelbuild.jit, "run_flagged", flag_state_7)
    assert_same_model(compile_ir(mir, kernels="always"), ref)


# ---------------------------------------------------------------- the disk caches


def test_kernels_are_cached_by_the_hash_of_their_source(tmp_path, monkeypatch):
    monkeypatch.setenv("MDPDSL_CACHE_DIR", str(tmp_path))
    src = generate(Lowering(mdpdsl.check_file(EXAMPLES / "puterman.mdp")))
    path = jit._write(src)  # the writer itself is under test (jit.load keeps modules per process)
    assert path.parent == tmp_path / "kernels" and path.read_text() == src.source
    assert src.key.startswith(path.stem[1:])
    assert jit._write(src) == path  # found, not written again
    # A damaged file is replaced (by the same text), not imported.
    path.write_text("raise SystemExit('damaged')\n")
    assert jit._write(src) == path and path.read_text() == src.source


def test_processes_racing_to_write_one_kernel_agree(tmp_path):
    script = textwrap.dedent(f"""
        import numpy as np, mdpdsl
        from mdpdsl.lower import compile_ir
        m = compile_ir(mdpdsl.check_file({str(EXAMPLES / 'forest.mdp')!r}, {{"S": 7}}), kernels="always")
        print(float(m.R.sum()), m.P.nnz)
    """)
    env = dict(os.environ, MDPDSL_CACHE_DIR=str(tmp_path / "shared"))
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert outs[0][0] == outs[1][0]
    assert len(list((tmp_path / "shared" / "kernels").glob("k*.py"))) == 1
    assert not list((tmp_path / "shared" / "kernels").glob(".tmp-*"))


def test_an_unusable_cache_directory_is_not_used(tmp_path, monkeypatch):
    shared = tmp_path / "open"
    (shared / "kernels").mkdir(parents=True)
    os.chmod(shared / "kernels", 0o777)  # anyone could plant code here
    monkeypatch.setenv("MDPDSL_CACHE_DIR", str(shared))
    low = Lowering(mdpdsl.check_file(EXAMPLES / "puterman.mdp"))
    path = jit._write(generate(low))
    assert shared not in path.parents
    assert_same_model(compile_ir(low.ir, kernels="always"), compile_ir(low.ir, kernels="never"))


def test_parsed_files_are_cached_and_lark_is_not_imported_again(tmp_path):
    model = tmp_path / "m.mdp"
    model.write_text((EXAMPLES / "forest.mdp").read_text())
    env = dict(os.environ, MDPDSL_CACHE_DIR=str(tmp_path / "cache"))
    probe = ("import sys, mdpdsl; m = mdpdsl.check_file(sys.argv[1]); "
             "print(len(m.actions), 'lark' in sys.modules)")
    first = subprocess.run([sys.executable, "-c", probe, str(model)], env=env, capture_output=True, text=True)
    second = subprocess.run([sys.executable, "-c", probe, str(model)], env=env, capture_output=True, text=True)
    assert first.stdout.split() == ["2", "True"], first.stderr
    assert second.stdout.split() == ["2", "False"], second.stderr
    entries = list((tmp_path / "cache" / "ast").glob("*.pickle"))
    assert len(entries) == 1
    # An edited file is parsed again; text with a syntax error is never cached.
    model.write_text(model.read_text() + "\nreward extra : 1\n")
    third = subprocess.run([sys.executable, "-c", probe, str(model)], env=env, capture_output=True, text=True)
    assert third.stdout.split() == ["2", "True"]
    model.write_text("mdp broken\ndiscount 0.9\nstate x : 0..\n")
    bad = subprocess.run([sys.executable, "-m", "mdpdsl", "check", str(model)], env=env, capture_output=True, text=True)
    assert bad.returncode == 1 and "error[E1" in bad.stderr
    assert len(list((tmp_path / "cache" / "ast").glob("*.pickle"))) == 2


def test_a_syntax_tree_too_deep_to_pickle_is_checked_and_not_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("MDPDSL_CACHE_DIR", str(tmp_path / "cache"))
    model = tmp_path / "long.mdp"
    model.write_text("mdp long\ndiscount 0.9\nstate x : 0..3 init 0\naction a : x' = min(x + 1, 3)\n"
                     "reward r : " + " + ".join(["1"] * 3000) + "\n")
    for _ in range(2):
        mir = mdpdsl.check_file(model)
        assert compile_ir(mir).R[0, 0] == 3000
    assert not list((tmp_path / "cache" / "ast").glob("*.pickle"))


def test_a_small_solve_imports_nothing_heavy(tmp_path):
    env = dict(os.environ, MDPDSL_CACHE_DIR=str(tmp_path))
    probe = ("import sys; from mdpdsl.cli import main; code = main(['solve', sys.argv[1]]); "
             "print('heavy:', *[m for m in ('scipy', 'numba', 'lark', 'matplotlib', 'networkx') if m in sys.modules])")
    for _ in range(2):  # the first run parses (and caches) the file
        out = subprocess.run([sys.executable, "-c", probe, str(EXAMPLES / "rover_visit.mdp")], env=env,
                             capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "heavy:"


def test_a_kernel_numba_cannot_compile_falls_back_to_numpy_unless_asked_for(monkeypatch):
    import numba

    mir = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp")
    ref = compile_ir(mir, kernels="never")
    kern = jit.load(Lowering(mir))

    def broken(*args):
        raise numba.core.errors.TypingError("a bug of the generator")

    failing = jit._bind(broken, (), "test-key")
    monkeypatch.setattr(jit, "load", lambda low: type("K", (), {"count": failing, "fill": failing, "check": failing,
                                                                 "backup": failing, "sweep": failing})())
    monkeypatch.setattr(jit, "wanted", lambda low, explicit=None: True)
    assert_same_model(compile_ir(mir, kernels="auto"), ref)
    with pytest.raises(jit.KernelFailure, match="a bug of the generator"):
        compile_ir(mir, kernels="always")
    monkeypatch.setenv("MDPDSL_KERNELS", "auto")
    assert solve(mir, "matrixfree").value_at_init() == solve(ref, "backward").value_at_init()
    assert kern is not None


def test_the_kernel_cache_keeps_the_newest_models(tmp_path, monkeypatch):
    monkeypatch.setenv("MDPDSL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(jit, "MAX_KERNELS", 2)
    sources = [generate(Lowering(mdpdsl.check_file(EXAMPLES / "forest.mdp", {"S": s}))) for s in (3, 4, 5)]
    paths = []
    for k, src in enumerate(sources):
        paths.append(jit._write(src))
        (paths[-1].parent / "__pycache__").mkdir(exist_ok=True)
        (paths[-1].parent / "__pycache__" / f"{paths[-1].stem}.count-1.py311.nbi").write_text("x")
        os.utime(paths[-1], (1000 + k, 1000 + k))
    jit._prune(paths[0].parent, keep=paths[-1])
    assert [p.exists() for p in paths] == [False, True, True]
    assert not list((paths[0].parent / "__pycache__").glob(f"{paths[0].stem}.*"))
