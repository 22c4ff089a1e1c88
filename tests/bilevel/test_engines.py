"""Which engine runs the exact fidelity's kernels (mdpdsl.bilevel.engines)."""

import pytest
from support.paths import ROOT

import mdpdsl
from mdpdsl.bilevel import derive
from mdpdsl.bilevel.engines import NUMPY_MAX_KEYS, choose_engine
from mdpdsl.errors import MdpdslError

EXAMPLES = ROOT / "examples"


def test_auto_takes_numpy_for_small_dense_splits_and_numba_past_the_limit(monkeypatch):
    monkeypatch.delenv("MDPDSL_BILEVEL_ENGINE", raising=False)
    assert choose_engine("auto", 1000, dense=True) == "numpy"
    assert choose_engine("auto", NUMPY_MAX_KEYS, dense=True) == "numpy"
    assert choose_engine("auto", NUMPY_MAX_KEYS + 1, dense=True) == "numba"
    assert choose_engine("auto", 1000, dense=False) == "numba"  # the numpy engine keeps dense tables only
    assert choose_engine("numba", 1000, dense=True) == "numba"
    assert choose_engine("numpy", 10 * NUMPY_MAX_KEYS, dense=True) == "numpy"
    assert choose_engine("numpy", 1000, dense=False) == "numba"


def test_the_environment_overrides_auto_only(monkeypatch):
    monkeypatch.setenv("MDPDSL_BILEVEL_ENGINE", "numba")
    assert choose_engine("auto", 1000, dense=True) == "numba"
    assert choose_engine("numpy", 1000, dense=True) == "numpy"
    monkeypatch.setenv("MDPDSL_BILEVEL_ENGINE", "numpy")
    assert choose_engine("auto", 10 * NUMPY_MAX_KEYS, dense=True) == "numpy"


def test_a_split_knows_its_engine(monkeypatch):
    monkeypatch.delenv("MDPDSL_BILEVEL_ENGINE", raising=False)
    mir = mdpdsl.check_file(EXAMPLES / "helicopter.mdp")
    assert derive(mir).engine == "numpy"
    bl = derive(mir, engine="numba")
    assert bl.engine == "numba" and bl.kernels.__name__ == "mdpdsl.bilevel.kernels"
    with pytest.raises(MdpdslError) as err:
        derive(mir, engine="gpu")
    assert err.value.diagnostics[0].code == "E703" and "gpu" in err.value.diagnostics[0].message
