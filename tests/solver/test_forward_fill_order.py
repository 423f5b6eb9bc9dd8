"""A fill-reducing ordering stored with the model (solver.forward.fill_order) and the
PARDISO user ordering + forward half solve it is used with (solver.pardiso)."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from eidors_bridge.mat.matfile import read_mat, write_mat
from solver import SolverError, forward
from solver import pardiso as pardiso_mod
from solver.examples import box_ring_model
from solver.forward import FILL_ORDER_KEY, cem_system, fill_order, solve_fields, with_fill_order
from solver.linsolve import HAVE_CHOLMOD, fill_ordering

needs_pardiso = pytest.mark.skipif(
    not pardiso_mod.available(), reason="mkl wheel (pardiso) not installed"
)
needs_cholmod = pytest.mark.skipif(not HAVE_CHOLMOD, reason="scikit-sparse not installed")


def _rel(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def _sigma(m, seed=0):
    return 1.0 + np.random.default_rng(seed).random(m.n_elems)


def _spd_upper(n=60, seed=0):
    m = sp.random(n, n, 0.08, random_state=seed)
    a = sp.csr_matrix(m + m.T + 10.0 * sp.identity(n))
    u = sp.triu(a, format="csr")
    u.sort_indices()
    return a.toarray(), u


@needs_cholmod
def test_fill_ordering_is_a_permutation_with_less_fill_than_a_bad_one():
    # a 2D grid Laplacian: nested dissection must beat a random ordering's fill
    n = 20
    g = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    a = sp.csc_matrix(sp.kron(g, sp.identity(n)) + sp.kron(sp.identity(n), g))
    p = fill_ordering(a)
    assert np.array_equal(np.sort(p), np.arange(n * n))

    def fill(perm):
        return np.count_nonzero(np.linalg.cholesky(a.toarray()[np.ix_(perm, perm)]))

    rand = np.random.default_rng(0).permutation(n * n)
    assert fill(p) < 0.7 * fill(rand)
    with pytest.raises(SolverError, match="ordering"):
        fill_ordering(a, ordering="nested")
    with pytest.raises(SolverError, match="square"):
        fill_ordering(sp.csc_matrix(np.ones((2, 3))))


@needs_cholmod
def test_fill_order_covers_every_node_ground_last():
    m = box_ring_model()
    order = fill_order(m)
    assert np.array_equal(np.sort(order), np.arange(m.n_nodes))
    assert order[-1] == m.gnd_node
    stored = with_fill_order(m)
    assert np.array_equal(stored.extra[FILL_ORDER_KEY], order)
    assert FILL_ORDER_KEY not in m.extra  # a new model, the old one untouched


@needs_cholmod
@needs_pardiso
def test_forward_with_stored_order_equals_without(monkeypatch):
    m = box_ring_model()
    sig = _sigma(m)
    # a model of its own: a model derived from a solved one shares its factorisations
    want = forward(box_ring_model(), sig, node_voltages=True)
    used = []
    lower = pardiso_mod.PardisoSystem.solve_lower

    def spy(self, b):
        used.append(self.n)
        return lower(self, b)

    monkeypatch.setattr(pardiso_mod.PardisoSystem, "solve_lower", spy)
    got = forward(with_fill_order(m), sig)
    assert used, "the stored ordering was not used"
    assert _rel(got.meas, want.meas) <= 1e-10
    assert _rel(got.cem_voltages, want.cem_voltages) <= 1e-10
    # the node voltages, solved when read, match too
    assert _rel(got.node_voltages, want.node_voltages) <= 1e-10


@needs_pardiso
@pytest.mark.parametrize("bad", ["short", "repeated", "negative"])
def test_stale_stored_order_is_ignored_with_a_warning(bad, caplog):
    m = box_ring_model()
    order = np.arange(m.n_nodes)
    if bad == "short":
        order = order[:-1]
    elif bad == "repeated":
        order[1] = 0
    else:
        order[0] = -1
    sig = _sigma(m, 1)
    with caplog.at_level(logging.WARNING, logger="solver.forward"):
        got = forward(m.with_(extra={FILL_ORDER_KEY: order}), sig)
    assert "not a permutation" in caplog.text
    assert _rel(got.meas, forward(m, sig).meas) <= 1e-10


@needs_cholmod
@needs_pardiso
def test_stored_order_survives_the_mat_round_trip(tmp_path):
    m = with_fill_order(box_ring_model())
    write_mat(tmp_path / "fwd.mat", fwd_model=m)
    back = read_mat(tmp_path / "fwd.mat")["fwd_model"]
    assert np.array_equal(np.ravel(back.extra[FILL_ORDER_KEY]), m.extra[FILL_ORDER_KEY])
    sig = _sigma(m, 2)
    assert _rel(forward(back, sig).meas, forward(box_ring_model(), sig).meas) <= 1e-10


@needs_pardiso
def test_pardiso_user_ordering_and_lower_solve_give_the_inverse_block():
    a, u = _spd_upper()
    n, k = a.shape[0], 5
    perm = np.random.default_rng(3).permutation(n)
    p = pardiso_mod.PardisoSystem(u.indptr, u.indices, perm=perm)
    assert p.factorize(u.data) is None
    e = np.zeros((n, k))
    e[n - k + np.arange(k), np.arange(k)] = 1.0
    y = p.solve_lower(e)
    assert _rel(y.T @ y, np.linalg.inv(a)[-k:, -k:]) <= 1e-12
    b = np.random.default_rng(4).standard_normal((n, 2))
    assert _rel(a @ p.solve(b), b) <= 1e-12


@needs_pardiso
def test_pardiso_user_ordering_errors():
    a, u = _spd_upper()
    n = a.shape[0]
    with pytest.raises(SolverError, match="not both"):
        pardiso_mod.PardisoSystem(u.indptr, u.indices, schur=2, perm=np.arange(n))
    for bad in (np.arange(n - 1), np.zeros(n, dtype=int), np.arange(n) * 1.0, np.arange(n) - 1):
        with pytest.raises(SolverError, match="permutation"):
            pardiso_mod.PardisoSystem(u.indptr, u.indices, perm=bad)
    p = pardiso_mod.PardisoSystem(u.indptr, u.indices, perm=np.arange(n))
    with pytest.raises(SolverError, match="before solve_lower"):
        p.solve_lower(np.ones((n, 1)))
    p.factorize(u.data)
    with pytest.raises(SolverError, match="shape"):
        p.solve_lower(np.ones(n))
    s = pardiso_mod.PardisoSystem(u.indptr, u.indices, schur=2)
    with pytest.raises(SolverError, match="no solve phases"):
        s.solve_lower(np.ones((n, 1)))


@needs_cholmod
@needs_pardiso
@pytest.mark.data
def test_extruded_thorax_with_stored_order_equals_eidors(thorax):
    fwd = thorax["fwd"]
    sig = np.ones(fwd.n_elems)
    sig[thorax["lungs"]] = float(thorax["ref"]["lung_conductivity"][0])
    got = forward(with_fill_order(fwd), sig)
    # the EIDORS fwd_solve reference of the same conductivity, to round-off
    assert _rel(got.meas, thorax["ref"]["vi"]) <= 1e-12
    assert _rel(got.meas, forward(fwd, sig).meas) <= 1e-12


@needs_cholmod
def test_model_with_fill_order_is_analysed_once_with_metis():
    m = with_fill_order(box_ring_model())
    sig = _sigma(m)
    v, _ = solve_fields(m, sig, m.stim_matrix)  # the first factorisation: METIS at once
    sym = cem_system(m).symbolic.symbolic
    assert sym.ordering == "metis"
    forward(m, 2.0 * sig)  # a second conductivity reuses that analysis
    assert cem_system(m).symbolic.symbolic is sym
    want, _ = solve_fields(box_ring_model(), sig, m.stim_matrix)  # AMD, then METIS
    assert _rel(v, want) <= 1e-10


@needs_cholmod
def test_fill_order_is_the_metis_analysis_that_the_first_factorisation_reuses(monkeypatch):
    forward_mod = sys.modules["solver.forward"]
    calls = []
    analyze = forward_mod.analyze

    def spy(a, **kw):
        calls.append(kw.get("ordering"))
        return analyze(a, **kw)

    monkeypatch.setattr(forward_mod, "analyze", spy)
    m = with_fill_order(box_ring_model())
    assert calls == ["metis"]
    sys_ = cem_system(m)
    order = m.extra[FILL_ORDER_KEY]
    # the stored node order is that analysis's order of the node unknowns
    p = sys_.recent["metis_analysis"].permutation
    assert np.array_equal(order[:-1], sys_.keep[p[p < m.n_nodes - 1]])
    sig = _sigma(m)
    v, _ = solve_fields(m, sig, m.stim_matrix)
    assert calls == ["metis"], "the first factorisation analysed the pattern again"
    assert sys_.symbolic.symbolic.ordering == "metis"
    assert "metis_analysis" not in sys_.recent
    want, _ = solve_fields(box_ring_model(), sig, m.stim_matrix)
    assert _rel(v, want) <= 1e-10
    # computed again on a factorised system, the ordering reuses its METIS analysis
    assert np.array_equal(fill_order(m), order)
    assert calls == ["metis"]
