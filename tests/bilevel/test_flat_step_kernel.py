"""The flat step from the model's generated kernel (:func:`mdpdsl.lower.codegen.generate_step`) against the
numpy block evaluator, bit for bit: every example with a bi-level split and every test mission, the model
errors and the E701 diagnostics, and the kernel's disk cache."""

import os
import subprocess
import sys

import numpy as np
import pytest
import test_bilevel
import test_engine_low
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.bilevel.exact import flat_step
from mdpdsl.errors import MdpdslError

EXAMPLES = ROOT / "examples"
MISSIONS = ROOT / "tests" / "missions"
CASES = [
    (EXAMPLES / "helicopter.mdp", {}),
    (EXAMPLES / "helicopter.mdp", {"TARGETS": 5, "T": 30}),
    (EXAMPLES / "rover_measure.mdp", {}),
    (EXAMPLES / "rover_measure_drill.mdp", {}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 3, "N": 12}),
    (EXAMPLES / "rover_targets.mdp", {"TARGETS": 5, "T": 8}),
    (EXAMPLES / "rover_visit.mdp", {}),
] + [(p, {}) for p in sorted(MISSIONS.glob("*.mdp"))]
#: Missions whose flat step the generator declines (then the numpy evaluator builds it with either setting),
#: and why (none: heli_scout's real powers of a constant are numpy's tables).
DECLINED: dict = {}
IDS = [f"{p.stem}-{'-'.join(f'{k}{v}' for k, v in q.items()) or 'defaults'}" for p, q in CASES]


def step_of(ir, kernels: str, monkeypatch, **options):
    """The flat step of the numba engine with the generated kernel (``always``) or the numpy evaluator (``never``)."""
    monkeypatch.setenv("MDPDSL_KERNELS", kernels)
    bl = derive(ir, engine="numba", **options)
    return flat_step(bl)


def assert_same_step(a, b):
    (fa, ga), (fb, gb) = a, b
    for f in fa._fields:
        test_engine_low.assert_same(getattr(fa, f), getattr(fb, f), f"flat.{f}")
    assert len(ga) == len(gb)
    for x, y in zip(ga, gb, strict=True):
        test_engine_low.assert_same(x, y, "goals")


@pytest.mark.parametrize("path,params", CASES, ids=IDS)
def test_the_generated_flat_step_is_the_numpy_evaluators(path, params, monkeypatch):
    from mdpdsl.bilevel.exact import _FlatStepBuild  # noqa: PLC2701 - the path this test is about

    ir = mdpdsl.check_file(path, params)
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    gen = _FlatStepBuild(derive(ir, engine="numba")).generated_kernel()
    assert (gen is None) == (path.stem in DECLINED), "the generator declined" if gen is None else "it did not decline"
    if gen is None:
        from mdpdsl.lower import codegen

        bl = derive(ir, engine="numba")
        with pytest.raises(codegen.Unsupported, match=DECLINED[path.stem]):
            codegen.generate_step(bl.flat, [t.goal for t in bl.structure.targets], [[0] * len(ir.components)])
    assert_same_step(step_of(ir, "always", monkeypatch), step_of(ir, "never", monkeypatch))


def test_the_numpy_engine_and_small_splits_keep_the_numpy_evaluator(monkeypatch):
    from mdpdsl.bilevel.exact import _FlatStepBuild  # noqa: PLC2701

    ir = mdpdsl.check_file(EXAMPLES / "helicopter.mdp", {})
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    assert _FlatStepBuild(derive(ir, engine="numpy")).generated_kernel() is None
    monkeypatch.setenv("MDPDSL_KERNELS", "auto")  # 16,800 flat states x 4 actions: below the kernels' threshold
    small = mdpdsl.check_file(EXAMPLES / "rover_visit.mdp", {})
    assert _FlatStepBuild(derive(small, engine="numba")).generated_kernel() is None
    big = mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", {"TARGETS": 3, "N": 30})
    assert _FlatStepBuild(derive(big, engine="numba")).generated_kernel() is not None


@pytest.mark.parametrize("text,what", [(test_engine_low.CHANGES, "changes the tracking of target 'b'"),
                                       (test_engine_low.PAYS, "pays a reward of target 'b'")], ids=["changes", "pays"])
def test_E701_is_the_same_from_the_generated_kernel(text, what, monkeypatch):
    kernel, numpy = _errors_both_ways(text, monkeypatch)
    assert kernel.code == "E701" and what in kernel.message
    assert _said(kernel) == _said(numpy)


def _errors_both_ways(text: str, monkeypatch) -> list:
    """The first diagnostic of the flat step of ``text`` with the generated kernel, then with numpy."""
    got = []
    for kernels in ("always", "never"):
        with pytest.raises(MdpdslError) as e:
            step_of(mdpdsl.check(text), kernels, monkeypatch)
        got.append(e.value.diagnostics[0])
    return got


def _said(d) -> tuple:
    return d.code, d.message, d.example_state, d.span


#: A reward that divides by zero at t = 4: a model error the flat step meets.
DIVIDES = test_bilevel.INDEPENDENT.replace(
    "reward obst idle : -0.5 on wait",
    "reward obst idle : -0.5 / (if t == 4 then 0 else 1) on wait")
#: A probability outside [0, 1] at one state.
PROBABILITY = test_bilevel.INDEPENDENT.replace(
    "action wait : t' = t + 1",
    "action wait : (if t == 3 then 1.5 else 0.5) : t' = t + 1 | (if t == 3 then -0.5 else 0.5) : t' = t + 1")


#: Outcome families' members whose probabilities do not sum to 1 at one state.
FAMILY_SUM = test_bilevel.INDEPENDENT.replace(
    "action wait : t' = t + 1",
    "action wait : for r in 1..2: (if t == 3 then 0.4 else 0.5) : t' = min(t + r, T + 1)")


@pytest.mark.parametrize("text,code", [(DIVIDES, "E405"), (PROBABILITY, "E402"), (FAMILY_SUM, "E401")],
                         ids=["divides", "probability", "family sum"])
def test_model_errors_are_the_numpy_evaluators(text, code, monkeypatch):
    kernel, numpy = _errors_both_ways(text, monkeypatch)
    assert kernel.code == code
    assert _said(kernel) == _said(numpy)


#: Outcome families mixed with plain outcomes, members colliding on a successor (at the last clock value), a
#: target's own action with a family.
FAMILIES = test_bilevel.INDEPENDENT.replace(
    "action wait : t' = t + 1",
    "action wait : 0.5 : t' = t + 1 | for r in 1..2: 0.25 : t' = min(t + 1 + r, T + 1)").replace(
    "action collect[k in targets] when not done[k] : done[k]' = true, t' = t + 1",
    "action collect[k in targets] when not done[k] : for r in 0..1: (if r == 0 then 0.75 else 0.25) : "
    "done[k]' = r == 0, t' = min(t + 1 + r, T + 1)")


def test_families_in_the_flat_step_are_the_numpy_evaluators(monkeypatch):
    from mdpdsl.bilevel.exact import _FlatStepBuild  # noqa: PLC2701

    ir = mdpdsl.check(FAMILIES)
    monkeypatch.setenv("MDPDSL_KERNELS", "always")
    assert _FlatStepBuild(derive(ir, engine="numba")).generated_kernel() is not None
    assert_same_step(step_of(ir, "always", monkeypatch), step_of(ir, "never", monkeypatch))


def test_chunks_the_kernel_flags_but_numpy_accepts_keep_their_rows(monkeypatch):
    """A probability a hair above 1 is flagged by the kernel and accepted (clamped) by numpy: the chunk's rows
    come from numpy, the others from the kernel, and the step is the numpy evaluator's."""
    text = test_bilevel.INDEPENDENT.replace(
        "action wait : t' = t + 1",
        "action wait : (if t == 3 then 1.0000000000001 else 0.5) : t' = t + 1 | (if t == 3 then 0.0 else 0.5) : t' = t + 1")
    ir = mdpdsl.check(text)
    assert_same_step(step_of(ir, "always", monkeypatch), step_of(ir, "never", monkeypatch))


def test_a_fresh_process_loads_the_flat_step_kernel_from_the_cache(tmp_path):
    code = ("import mdpdsl; from mdpdsl.bilevel import derive; from mdpdsl.bilevel.exact import _FlatStepBuild; "
            "ir = mdpdsl.check_file('examples/rover_targets.mdp', {'TARGETS': 3, 'N': 12}); "
            "b = _FlatStepBuild(derive(ir, engine='numba')); gen = b.generated_kernel(); "
            "s = gen.module.step.stats; print(gen is not None, sum(s.cache_hits.values()), sum(s.cache_misses.values()))")
    env = {**os.environ, "MDPDSL_CACHE_DIR": str(tmp_path), "MDPDSL_KERNELS": "always"}
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                           timeout=600) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr
    assert runs[0].stdout.split() == ["True", "0", "1"]  # compiled (and written to the cache) ...
    assert runs[1].stdout.split() == ["True", "1", "0"]  # ... loaded, not compiled again
    assert list((tmp_path / "kernels").glob("k*.py"))


def test_the_kernels_threads_do_not_change_the_step(monkeypatch):
    ir = mdpdsl.check_file(EXAMPLES / "rover_targets.mdp", {"TARGETS": 3, "N": 50})  # 8 chunks
    monkeypatch.setenv("MDPDSL_THREADS", "1")
    one = step_of(ir, "always", monkeypatch)
    monkeypatch.setenv("MDPDSL_THREADS", "3")
    assert_same_step(one, step_of(ir, "always", monkeypatch))
    assert np.asarray(one[0].avail).any()
