"""P1 gradients and stiffness: invariants and a loop reference."""

from __future__ import annotations

import numpy as np
import pytest

from solver.assembly import StiffnessPattern, elem_volumes, p1_gradients, stiffness
from solver.errors import ModelError
from solver.examples import grid_mesh


def _random_mesh(seed=0):
    rng = np.random.default_rng(seed)
    nodes, elems = grid_mesh(np.linspace(0, 1, 4), np.linspace(0, 2, 3), np.linspace(0, 1, 3))
    nodes = nodes + 0.05 * rng.standard_normal(nodes.shape)
    return nodes, elems


def test_unit_tet_matrix():
    nodes = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    k = stiffness(nodes, np.array([[0, 1, 2, 3]])).toarray()
    expected = (
        np.array([[3, -1, -1, -1], [-1, 1, 0, 0], [-1, 0, 1, 0], [-1, 0, 0, 1]], dtype=float) / 6
    )
    np.testing.assert_allclose(k, expected, atol=1e-15)


def test_zero_row_sums_symmetry_and_psd():
    nodes, elems = _random_mesh()
    k = stiffness(nodes, elems, np.linspace(0.5, 2.0, elems.shape[0])).toarray()
    np.testing.assert_allclose(k.sum(axis=1), 0, atol=1e-12)
    np.testing.assert_allclose(k, k.T, atol=1e-14)
    w = np.linalg.eigvalsh(k)
    assert w[0] > -1e-10 and w[1] > 1e-6  # exactly one zero mode (constants)


def test_gradients_reproduce_linear_functions():
    nodes, elems = _random_mesh(1)
    g, vol = p1_gradients(nodes, elems)
    a = np.array([0.3, -1.2, 2.5])
    u = nodes @ a + 4.0
    grad = np.einsum("mkd,mk->md", g, u[elems])
    np.testing.assert_allclose(grad, np.broadcast_to(a, grad.shape), atol=1e-12)
    np.testing.assert_allclose(vol.sum(), elem_volumes(nodes, elems).sum())


def test_energy_of_linear_field_is_volume_times_gradient_squared():
    nodes, elems = _random_mesh(2)
    a = np.array([1.0, 2.0, -0.5])
    u = nodes @ a
    k = stiffness(nodes, elems, 2.0)
    vol = elem_volumes(nodes, elems).sum()
    assert u @ (k @ u) == pytest.approx(2.0 * vol * a @ a, rel=1e-12)


def test_vectorised_matches_loop_reference():
    nodes, elems = _random_mesh(3)
    sigma = np.random.default_rng(3).uniform(0.5, 2, elems.shape[0])
    ref = np.zeros((nodes.shape[0],) * 2)
    for e, s in zip(elems, sigma, strict=True):  # reference only: a plain loop
        m = np.hstack([np.ones((4, 1)), nodes[e]])
        gi = np.linalg.inv(m)[1:].T
        ref[np.ix_(e, e)] += s * abs(np.linalg.det(m)) / 6 * gi @ gi.T
    np.testing.assert_allclose(stiffness(nodes, elems, sigma).toarray(), ref, atol=1e-12)


def test_triangles_2d():
    nodes, elems = grid_mesh(np.linspace(0, 1, 3), np.linspace(0, 1, 3))
    k = stiffness(nodes, elems).toarray()
    np.testing.assert_allclose(k.sum(axis=1), 0, atol=1e-14)
    u = nodes[:, 0]
    assert u @ k @ u == pytest.approx(1.0)


def test_pattern_reassembly_and_complex():
    nodes, elems = _random_mesh(4)
    pat = StiffnessPattern.build(nodes, elems)
    s = 1.0 + 0.5j
    kc = pat.matrix(np.full(elems.shape[0], s)).toarray()
    np.testing.assert_allclose(kc, s * pat.matrix(np.ones(elems.shape[0])).toarray(), atol=1e-13)


def test_degenerate_element_raises():
    nodes = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    with pytest.raises(ModelError, match="degenerate"):
        p1_gradients(nodes, np.array([[0, 1, 2, 3]]))


@pytest.mark.parametrize("dim", [2, 3])
def test_pattern_layouts_agree(dim):
    # component-major gradients, the element-major view made on demand and the local
    # matrices (full and upper triangle) describe the same element matrices
    if dim == 3:
        nodes, elems = _random_mesh(3)
    else:
        nodes, elems = grid_mesh(np.linspace(0, 1, 4), np.linspace(0, 2, 3))
    pat = StiffnessPattern.build(nodes, elems, csr=False)
    g, vol = p1_gradients(nodes, elems)
    np.testing.assert_array_equal(pat.grads, g)
    np.testing.assert_array_equal(pat.vol, vol)
    np.testing.assert_array_equal(np.moveaxis(pat.grads_t, 2, 0), g)
    iu, ju = np.triu_indices(dim + 1)
    local = np.einsum("mid,mjd->mij", g, g) * vol[:, None, None]
    np.testing.assert_allclose(pat.local_upper, local[:, iu, ju], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(pat.local, local, rtol=1e-12, atol=1e-14)
    # the entry-major upper triangles (made from the cofactors, vertex 0's entries from
    # the zero row sums) are the same numbers
    np.testing.assert_array_equal(pat.local_upper_t.T, pat.local_upper)
    np.testing.assert_allclose(pat.local_upper_t.T, local[:, iu, ju], rtol=1e-12, atol=1e-14)
    fresh = StiffnessPattern.build(nodes, elems, csr=False)
    np.testing.assert_allclose(fresh.local_upper_t.T, local[:, iu, ju], rtol=1e-12, atol=1e-14)
    assert "grads_t" not in fresh.__dict__  # the system assembly needs no gradients
