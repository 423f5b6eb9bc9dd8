"""Geometric nested dissection (solver.ordering): valid, deterministic, separating, and a
fill close to METIS's on a tetrahedral mesh."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from solver import SolverError, pardiso
from solver.examples import box_ring_model
from solver.forward import cem_system
from solver.linsolve import HAVE_CHOLMOD, fill_ordering
from solver.ordering import geometric_nested_dissection, pattern_edges, separator_cover


def _mesh_graph():
    """Free-node coordinates and edges of the box-ring model's CEM system."""
    m = box_ring_model()
    s = cem_system(m)
    n_free = s.n_reduced - s.n_cem
    lo, hi = pattern_edges(s.upper_indptr, s.upper_indices, n_free)
    return m.nodes[s.keep[:n_free]], lo, hi


def _laplacian(lo, hi, n):
    a = sp.coo_matrix((np.ones(lo.size), (lo, hi)), shape=(n, n)).toarray()
    a = -(a + a.T)
    a += np.diag(1.0 - a.sum(axis=1))  # diagonally dominant: SPD
    return a


def _fill(a, perm):
    return int(np.count_nonzero(np.linalg.cholesky(a[np.ix_(perm, perm)])))


def test_pattern_edges_keep_the_strict_upper_node_block():
    a = sp.csr_matrix(np.array([[2, 1, 0, 1], [1, 2, 1, 1], [0, 1, 2, 1], [1, 1, 1, 2]]))
    u = sp.triu(a, format="csr")
    lo, hi = pattern_edges(u.indptr, u.indices, 3)  # unknown 3 (an electrode) left out
    assert sorted(zip(lo.tolist(), hi.tolist(), strict=True)) == [(0, 1), (1, 2)]


def test_ordering_is_a_deterministic_permutation():
    x, lo, hi = _mesh_graph()
    p = geometric_nested_dissection(x, lo, hi, leaf_size=16)
    assert p.dtype == np.int64
    assert np.array_equal(np.sort(p), np.arange(x.shape[0]))
    assert np.array_equal(p, geometric_nested_dissection(x, lo, hi, leaf_size=16))
    # edges given the other way round, and twice, give the same graph and ordering
    lo2, hi2 = np.concatenate([hi, lo]), np.concatenate([lo, hi])
    assert np.array_equal(p, geometric_nested_dissection(x, lo2, hi2, leaf_size=16))
    # small graphs and the longest-axis-only mode are permutations too
    for kw in ({"leaf_size": x.shape[0]}, {"full_levels": 0}, {"directions": 7}):
        q = geometric_nested_dissection(x, lo, hi, **kw)
        assert np.array_equal(np.sort(q), np.arange(x.shape[0]))


def test_top_separator_comes_last_and_separates():
    # a 9 x 9 grid in 2D: the first cut is a full grid line, eliminated last
    k = 9
    idx = np.arange(k * k).reshape(k, k)
    e = np.concatenate(
        [np.c_[idx[:-1].ravel(), idx[1:].ravel()], np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()]]
    )
    xy = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2)
    p = geometric_nested_dissection(xy.astype(float), e[:, 0], e[:, 1], leaf_size=4)
    top = p[-k:]
    assert len(set(xy[top, 0].tolist())) == 1 or len(set(xy[top, 1].tolist())) == 1
    rest = np.ones(k * k, dtype=bool)
    rest[top] = False
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(k * k, k * k))
    g = (g + g.T).tocsr()[rest][:, rest]
    n_parts, _ = sp.csgraph.connected_components(g, directed=False)
    assert n_parts == 2


@pytest.mark.skipif(not HAVE_CHOLMOD, reason="scikit-sparse not installed")
def test_fill_close_to_metis_and_far_below_a_random_order():
    x, lo, hi = _mesh_graph()
    n = x.shape[0]
    a = _laplacian(lo, hi, n)
    ours = _fill(a, geometric_nested_dissection(x, lo, hi))
    metis = _fill(a, fill_ordering(sp.csc_matrix(a), ordering="metis"))
    rand = _fill(a, np.random.default_rng(0).permutation(n))
    # measured: 15,146 against METIS's 12,209 and a random order's 40,201
    assert ours <= 1.35 * metis
    assert ours <= 0.45 * rand


def test_separator_cover_is_a_minimum_vertex_cover():
    rng = np.random.default_rng(3)
    for _ in range(20):
        nl, nr = 5, 6
        m = rng.random((nl, nr)) < 0.35
        left, right = np.nonzero(m)
        left_end, right_end = left, nl + right
        cover = separator_cover(left_end, right_end, nl + nr)
        assert np.all(cover[left_end] | cover[right_end])
        # the smallest cover by brute force
        smallest = next(
            size
            for size in range(nl + nr + 1)
            for c in itertools.combinations(range(nl + nr), size)
            if np.all(np.isin(left_end, c) | np.isin(right_end, c))
        )
        assert cover.sum() == smallest
    assert not separator_cover(np.array([], int), np.array([], int), 3).any()


def test_bad_input_is_refused():
    x, lo, hi = _mesh_graph()
    with pytest.raises(SolverError, match="shape"):
        geometric_nested_dissection(x[:, :1], lo, hi)
    bad = x.copy()
    bad[0, 0] = np.nan
    with pytest.raises(SolverError, match="finite"):
        geometric_nested_dissection(bad, lo, hi)
    with pytest.raises(SolverError, match="node indices"):
        geometric_nested_dissection(x, lo, hi + x.shape[0])
    with pytest.raises(SolverError, match="node indices"):
        geometric_nested_dissection(x, lo, hi[:-1])
    with pytest.raises(SolverError, match="directions"):
        geometric_nested_dissection(x, lo, hi, directions=8)
    with pytest.raises(SolverError, match="balance"):
        geometric_nested_dissection(x, lo, hi, balance=0.6)


@pytest.mark.skipif(not pardiso.available(), reason="mkl wheel (pardiso) not installed")
def test_pardiso_with_the_ordering_reports_less_work_than_with_a_random_one():
    m = box_ring_model()
    s = cem_system(m)
    n_free = s.n_reduced - s.n_cem
    lo, hi = pattern_edges(s.upper_indptr, s.upper_indices, n_free)
    order = geometric_nested_dissection(m.nodes[s.keep[:n_free]], lo, hi)
    tail = np.arange(n_free, s.n_reduced)
    rand = np.random.default_rng(1).permutation(n_free)
    ours = pardiso.PardisoSystem(s.upper_indptr, s.upper_indices, perm=np.r_[order, tail])
    other = pardiso.PardisoSystem(s.upper_indptr, s.upper_indices, perm=np.r_[rand, tail])
    assert 0 <= ours.factor_mflop <= other.factor_mflop
    assert ours.factor_nnz < 0.6 * other.factor_nnz
