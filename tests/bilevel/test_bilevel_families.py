"""The bi-level split of a model whose actions have outcome families (tests/missions/dust_rover.mdp).

A family stands for the outcomes of its members, so every fidelity must give
what the same model written member by member gives, and the exact fidelity's
controller must meet the issue-13 thresholds against the flat optimum.
"""

import numpy as np
import pytest
from support.paths import MISSIONS

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.errors import MdpdslError
from mdpdsl.solvers.registry import solve

DUST = MISSIONS / "dust_rover.mdp"
SMALL = {"N": 5, "T": 14, "B": 9}


def _members(text: str) -> str:
    """The mission with every move's family written out member by member (SLIDE = 2, three drains)."""
    out = []
    for line in text.splitlines():
        head = "    for r in 0..SLIDE, w in 0..2: "
        if line.startswith(head):
            rest = line[len(head):]
            alts = [rest.replace("slide(r)", f"slide({r})").replace("extra[w]", f"extra[{w}]")
                    .replace("+ r,", f"+ {r},").replace("- r,", f"- {r},").replace("drain(w)", f"drain({w})")
                    for r in range(3) for w in range(3)]
            line = "    " + "\n  | ".join(alts)
        head = "    for g in 0..2: "
        if line.startswith(head):
            rest = line[len(head):]
            line = "    " + "\n  | ".join(rest.replace("binomial_pmf(g,", f"binomial_pmf({g},").replace("+ g,", f"+ {g},")
                                           for g in range(3))
        out.append(line)
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def dust():
    mir = mdpdsl.check_file(DUST, SMALL)
    bl = derive(mir)
    bl.solve()
    return mir, bl


def test_the_family_model_is_the_member_by_member_model(tmp_path):
    text = DUST.read_text()
    expanded = _members(text)
    assert expanded.count("for r in") == 0 and expanded.count("for g in") == 0
    path = tmp_path / "dust_members.mdp"
    path.write_text(expanded)
    flat_f = solve(mdpdsl.compile_file(DUST, params=SMALL), "backward")
    flat_m = solve(mdpdsl.compile_file(path, params=SMALL), "backward")
    assert np.array_equal(flat_f.values, flat_m.values)
    for fidelity in ("exact", "optimistic"):
        a = derive(mdpdsl.check_file(DUST, SMALL), fidelity=fidelity)
        b = derive(mdpdsl.check_file(path, SMALL), fidelity=fidelity)
        a.solve()
        b.solve()
        assert a.value_at_init() == pytest.approx(b.value_at_init(), rel=1e-12, abs=1e-12)
        assert a.hl_value_at_init() == pytest.approx(b.hl_value_at_init(), rel=1e-12, abs=1e-12)


def test_the_controller_is_near_optimal_on_a_model_with_families(dust):
    _mir, bl = dust
    audit = bl.audit(100, seed=7)
    assert audit.init_ratio >= 0.999
    assert audit.mean_ratio >= 0.995 and audit.within_1pct >= 0.99 and audit.worst_ratio >= 0.9
    code = int(audit.codes[int(np.argmin(audit.ratios))])
    assert abs(bl.plan(code).value - bl.value(code)) <= 1e-9 * max(1.0, abs(bl.value(code)))


def test_both_engines_agree_on_a_model_with_families(dust):
    mir, bl = dust
    other = derive(mir, engine="numba" if bl.engine == "numpy" else "numpy")
    other.solve()
    codes = bl.audit(40, seed=3).codes
    assert np.array_equal(bl.values(codes), other.values(codes))


def test_successor_rewards_are_still_refused():
    text = DUST.read_text().replace("reward obst late :", "reward obst slid : -1 when x' == x on east\nreward obst late :")
    with pytest.raises(MdpdslError) as err:
        derive(mdpdsl.check(text, path=str(DUST), params=SMALL))
    d = err.value.diagnostics[0]
    assert d.code == "E703" and "successor" in d.message
