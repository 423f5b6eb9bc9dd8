"""Factorisations: CHOLMOD and SuperLU agree; complex symmetric; singular systems."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver import SolverError, forward
from solver.assembly import stiffness
from solver.examples import box_ring_model, grid_mesh
from solver.linsolve import HAVE_CHOLMOD, SymbolicCache, analyze, factorize


def _spd(seed=0):
    ax = np.linspace(0, 1, 5)
    nodes, elems = grid_mesh(ax, ax, ax)
    k = stiffness(nodes, elems, np.random.default_rng(seed).uniform(0.5, 2, elems.shape[0]))
    return sp.csc_matrix(k + sp.identity(k.shape[0]) * 1e-3)


def test_superlu_matches_dense():
    a = _spd()
    b = np.random.default_rng(1).standard_normal((a.shape[0], 3))
    x = factorize(a, method="superlu").solve(b)
    np.testing.assert_allclose(a @ x, b, atol=1e-10)


@pytest.mark.skipif(not HAVE_CHOLMOD, reason="scikit-sparse (CHOLMOD) not installed")
def test_cholmod_matches_superlu_and_reuses_symbolic():
    a = _spd()
    b = np.random.default_rng(2).standard_normal(a.shape[0])
    cache = SymbolicCache()
    x1 = factorize(a, method="cholmod", cache=cache).solve(b)
    assert cache.symbolic.ordering == "amd"  # cheap ordering for a one-shot solve
    x2 = factorize(a * 2.0, method="cholmod", cache=cache).solve(b)
    sym = cache.symbolic
    assert sym.ordering == "metis"  # the pattern is reused: less fill from now on
    x3 = factorize(a * 4.0, method="cholmod", cache=cache).solve(b)
    assert cache.symbolic is sym
    np.testing.assert_allclose(x3, x1 / 4, rtol=1e-10)
    np.testing.assert_allclose(x1, factorize(a, method="superlu").solve(b), rtol=1e-10)
    np.testing.assert_allclose(x2, x1 / 2, rtol=1e-10)
    with pytest.raises(SolverError, match="complex"):
        factorize(a * (1 + 1j), method="cholmod")


def test_complex_symmetric_system():
    a = sp.csc_matrix(_spd() * (1.0 + 0.3j))
    b = np.ones(a.shape[0])
    f = factorize(a)
    assert f.method == "superlu"
    np.testing.assert_allclose(a @ f.solve(b), b, atol=1e-10)


def test_indefinite_or_singular_matrix_raises():
    a = _spd()
    if HAVE_CHOLMOD:
        with pytest.raises(SolverError, match="positive definite"):
            factorize(-a)
    z = sp.lil_matrix(a)
    z[3, :] = 0
    z[:, 3] = 0
    with pytest.raises(SolverError, match="singular"):
        factorize(sp.csc_matrix(z), method="superlu")


def test_forward_same_with_either_method(monkeypatch):
    m = box_ring_model()
    ref = forward(m, 1.0).meas
    import importlib

    lin = importlib.import_module("solver.linsolve")
    monkeypatch.setattr(lin, "HAVE_CHOLMOD", False)
    np.testing.assert_allclose(forward(m.with_(), 1.0).meas, ref, rtol=1e-11)


def test_symbolic_factor_refactorises_same_pattern():
    a = _spd()
    b = np.random.default_rng(3).standard_normal((a.shape[0], 2))
    sym = analyze(a)
    assert sym.method == ("cholmod" if HAVE_CHOLMOD else "superlu")
    if HAVE_CHOLMOD:
        amd = analyze(a, ordering="amd")
        np.testing.assert_allclose(amd.factorize(a).solve(b), sym.factorize(a).solve(b))
    with pytest.raises(SolverError, match="unknown ordering"):
        analyze(a, ordering="rcm")
    x = sym.factorize(a).solve(b)
    np.testing.assert_allclose(a @ x, b, atol=1e-10)
    np.testing.assert_allclose(sym.factorize(a * 4.0).solve(b), x / 4, rtol=1e-10)
    # another pattern (an extra off-diagonal pair) is refused, not silently mis-factorised
    c = sp.lil_matrix(a)
    c[0, a.shape[0] - 1] = c[a.shape[0] - 1, 0] = -1e-6
    with pytest.raises(SolverError, match="sparsity pattern"):
        sym.factorize(sp.csc_matrix(c))
    assert not sym.matches(sp.csc_matrix(c)) and sym.matches(a * 2.0)


def test_symbolic_factor_superlu_and_complex():
    a = sp.csc_matrix(_spd() * (1.0 + 0.3j))
    b = np.ones(a.shape[0])
    sym = analyze(a)
    assert sym.method == "superlu"
    np.testing.assert_allclose(a @ sym.factorize(a).solve(b), b, atol=1e-10)
    if HAVE_CHOLMOD:
        with pytest.raises(SolverError, match="complex"):
            analyze(a, method="cholmod")
        with pytest.raises(SolverError, match="complex"):
            analyze(_spd(), method="cholmod").factorize(a)
    with pytest.raises(SolverError, match="unknown method"):
        analyze(a, method="lu")
