"""The CEM system's upper-triangle assembly (solver.cem.CemSystem) and the first forward
solve's PARDISO analysis started in a thread while the element matrices are computed."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver import ModelError, forward
from solver import pardiso as pardiso_mod
from solver.cem import CemSystem
from solver.examples import box_ring_model, cube_resistor
from solver.forward import (
    _early_analysis,
    _pardiso_analysis,
    _pardiso_electrode_voltages,
    stored_ordering,
    with_fill_order,
)
from solver.linsolve import HAVE_CHOLMOD

needs_pardiso = pytest.mark.skipif(
    not pardiso_mod.available(), reason="mkl wheel (pardiso) not installed"
)


def _sigma(m, seed=0):
    return 1.0 + np.random.default_rng(seed).random(m.n_elems)


def _reference_matrix(model, sys: CemSystem, sigma) -> np.ndarray:
    """Dense reduced system matrix assembled entry by entry: stiffness, then contacts."""
    n, nt = model.n_nodes, sys.n_total
    a = np.zeros((nt, nt))
    local = sys.pattern.local * sigma[:, None, None]
    for e, nodes in enumerate(model.elems):
        a[np.ix_(nodes, nodes)] += local[e]
    cem = [e for e in sys.electrodes if e.kind == "cem"]
    for j, el in enumerate(cem):
        for f in el.faces:
            p = model.nodes[f]
            area = 0.5 * np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
            mass = area * (np.ones((3, 3)) + np.eye(3)) / 12.0
            z = el.z_contact.real
            a[np.ix_(f, f)] += mass / z
            a[f, n + j] -= area / 3.0 / z
            a[n + j, f] -= area / 3.0 / z
            a[n + j, n + j] += area / z
    return a[np.ix_(sys.keep, sys.keep)]


@pytest.mark.parametrize("gnd", [0, 7])
def test_upper_entries_are_the_upper_triangle_of_the_matrix(gnd):
    m = box_ring_model().with_(gnd_node=gnd)
    sys = CemSystem.build(m)
    sigma = _sigma(m)
    ref = _reference_matrix(m, sys, sigma)
    a = sys.matrix(sigma)
    np.testing.assert_allclose(a.toarray(), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    u = sp.csr_matrix(sp.triu(sp.csr_matrix(ref)))
    u.sort_indices()
    # the pattern may hold entries that cancel to zero in ref: compare on the pattern
    rows = np.repeat(np.arange(sys.n_reduced), np.diff(sys.upper_indptr))
    assert np.all(sys.upper_indices >= rows)
    assert np.all(sys.upper_indices[sys.upper_indptr[:-1]] == np.arange(sys.n_reduced))
    assert np.all(np.diff(sys.upper_indices)[np.diff(rows) == 0] > 0)
    data = sys.upper_data(sigma)
    np.testing.assert_allclose(
        data, ref[rows, sys.upper_indices], rtol=1e-12, atol=1e-12 * np.abs(ref).max()
    )
    assert u.nnz <= sys.n_upper
    # the full CSR made from the upper one is the symmetric matrix with sorted rows
    full = sp.csr_matrix((np.ones(sys.indices.size), sys.indices, sys.indptr))
    assert full.has_sorted_indices and (full != full.T).nnz == 0
    assert sys.indices.size == 2 * sys.n_upper - sys.n_reduced


def test_on_pattern_sees_the_final_pattern_before_the_element_matrices():
    m = cube_resistor(n=3)
    seen = {}

    def hook(n_cem, indptr, indices):
        seen.update(n_cem=n_cem, indptr=indptr.copy(), indices=indices.copy())

    sys = CemSystem.build(m, on_pattern=hook)
    assert seen["n_cem"] == sys.n_cem == 2
    assert np.array_equal(seen["indptr"], sys.upper_indptr)
    assert np.array_equal(seen["indices"], sys.upper_indices)


def test_complex_contact_on_real_conductivity():
    m = cube_resistor(z_contact=0.5 + 0.1j)
    sys = CemSystem.build(m)
    up = sys.upper_data(np.ones(m.n_elems))
    assert np.iscomplexobj(up) and np.all(np.isfinite(up))
    assert round(complex(forward(m, 1.0).meas[0]).real, 9) == 2.0


@needs_pardiso
@pytest.mark.parametrize("stored", [False, True])
def test_early_analysis_gives_the_same_bits(stored):
    if stored and not HAVE_CHOLMOD:
        pytest.skip("scikit-sparse needed for the stored ordering")
    m = box_ring_model()
    if stored:
        m = with_fill_order(m)
    sigma = _sigma(m, 3)
    box: dict = {}
    hook = _early_analysis(m, sigma, None, box)
    sys = CemSystem.build(m, on_pattern=hook)
    assert "analysis" in box  # started from the pattern, before build returned
    ps = box["analysis"].result()
    assert (ps.schur == 0) == stored
    data = sys.upper_data(sigma)
    early = _pardiso_electrode_voltages(ps, data, m.stim_matrix)
    from_scratch = forward(m.with_(), sigma)  # the public path, its own early analysis
    perm = stored_ordering(m) if stored else None
    late_ps = _pardiso_analysis(sys.upper_indptr, sys.upper_indices, sys.n_cem, perm)
    late = _pardiso_electrode_voltages(late_ps, data, m.stim_matrix)
    assert np.array_equal(early, late)
    assert np.array_equal(from_scratch.cem_voltages, late)


def test_no_early_analysis_when_it_would_not_be_used(monkeypatch):
    m = box_ring_model()
    sigma = _sigma(m)
    box: dict = {}
    assert _early_analysis(m, sigma + 0.1j, None, box) is None  # complex: not PARDISO
    assert _early_analysis(m, sigma, 0.01 + 0.01j, box) is None
    monkeypatch.setattr(pardiso_mod, "available", lambda: False)
    assert _early_analysis(m, sigma, None, box) is None
    assert not box


def test_background_element_matrices_give_the_same_bits_and_errors():
    m = box_ring_model()
    sigma = _sigma(m, 1)
    ref = CemSystem.build(m).upper_data(sigma)
    assert np.array_equal(CemSystem.build(m.with_(), background=True).upper_data(sigma), ref)
    nodes = m.nodes.copy()
    e = m.elems[0]
    nodes[e[3]] = nodes[e[0]] + 0.5 * (nodes[e[1]] - nodes[e[0]])  # a flat first element
    with pytest.raises(ModelError, match="degenerate"):
        CemSystem.build(m.with_(nodes=nodes), background=True)
