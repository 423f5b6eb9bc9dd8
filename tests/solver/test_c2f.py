"""Exact coarse-to-fine mapping: volume identities, brute-force agreement, real meshes."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver import ModelError, coarse2fine
from solver import c2f as c2f_mod
from solver.assembly import elem_volumes
from solver.c2f import tet_intersection_fractions
from solver.clip import _cut, clipped_fractions, positive_fraction
from solver.examples import grid_mesh
from solver.model import ForwardModel


def _perturbed_box(n, seed, lo=0.0, hi=1.0, amp=0.15):
    ax = np.linspace(lo, hi, n + 1)
    nodes, elems = grid_mesh(ax, ax, ax)
    rng = np.random.default_rng(seed)
    inner = np.all((nodes > lo + 1e-9) & (nodes < hi - 1e-9), axis=1)
    nodes[inner] += amp * (hi - lo) / n * rng.uniform(-1, 1, (int(inner.sum()), 3))
    return nodes, elems


def _check_identities(c2f, fn, fe, cn, ce, rows_full=True, cols_full=True):
    vf, vc = elem_volumes(fn, fe), elem_volumes(cn, ce)
    if rows_full:
        np.testing.assert_allclose(np.asarray(c2f.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    if cols_full:
        np.testing.assert_allclose(c2f.T @ vf, vc, rtol=1e-12)
    assert c2f.min() >= 0 and c2f.max() <= 1 + 1e-12


def test_identical_meshes_give_identity():
    n, e = _perturbed_box(3, 0)
    c2f = tet_intersection_fractions(n, e, n, e)
    np.testing.assert_allclose(c2f.toarray(), np.eye(e.shape[0]), atol=1e-12)


def test_independent_meshes_of_one_box():
    fn, fe = _perturbed_box(5, 1)
    cn, ce = _perturbed_box(2, 2)
    c2f = tet_intersection_fractions(fn, fe, cn, ce)
    _check_identities(c2f, fn, fe, cn, ce)


def test_against_brute_force_candidates():
    fn, fe = _perturbed_box(4, 3)
    cn, ce = _perturbed_box(3, 4)
    fast = tet_intersection_fractions(fn, fe, cn, ce)
    # every pair with overlapping bounding boxes, no search
    xf, xc = fn[fe], cn[ce]
    f, c = np.meshgrid(np.arange(fe.shape[0]), np.arange(ce.shape[0]), indexing="ij")
    f, c = f.ravel(), c.ravel()
    gc, hc, _ = c2f_mod._barycentric_maps(cn, ce)
    gf, hf, _ = c2f_mod._barycentric_maps(fn, fe)
    lam = c2f_mod._lam(xf[f], gc[c], hc[c])
    live = ~c2f_mod._separated(lam)
    r, k, v = c2f_mod._pair_fractions(f[live], c[live], lam[live], xc, gf, hf)
    slow = sp.csr_matrix((v, (r, k)), shape=fast.shape)
    assert abs(fast - slow).max() < 1e-13


def test_fine_mesh_larger_than_coarse():
    # fine mesh sticks out of the coarse box: the boundary recheck path
    ax = np.linspace(-0.2, 1.3, 5)
    fn, fe = grid_mesh(ax, ax, np.linspace(0, 1, 3))
    cn, ce = _perturbed_box(2, 5)
    c2f = tet_intersection_fractions(fn, fe, cn, ce)
    _check_identities(c2f, fn, fe, cn, ce, rows_full=False)
    rows = np.asarray(c2f.sum(axis=1)).ravel()
    assert rows.min() < 1.0 and rows.max() == pytest.approx(1.0)
    covered = rows @ elem_volumes(fn, fe)
    assert covered == pytest.approx(1.0, rel=1e-12)  # the coarse box volume


def test_nonconvex_coarse_mesh():
    # coarse L-shape (box minus a quadrant), fine mesh over the whole box
    cn, ce = grid_mesh(np.linspace(0, 1, 3), np.linspace(0, 1, 3), np.linspace(0, 1, 2))
    cen = cn[ce].mean(axis=1)
    ce = ce[~((cen[:, 0] > 0.5) & (cen[:, 1] > 0.5))]
    fn, fe = _perturbed_box(5, 6, amp=0.2)
    c2f = tet_intersection_fractions(fn, fe, cn, ce)
    _check_identities(c2f, fn, fe, cn, ce, rows_full=False)
    assert np.asarray(c2f.sum(axis=1)).ravel() @ elem_volumes(fn, fe) == pytest.approx(0.75)


def test_positive_fraction_matches_clipping():
    rng = np.random.default_rng(7)
    f = rng.standard_normal((500, 4))
    v = np.zeros((2, 4, 500))
    v[0] = f.T  # clip by the first plane only, through the piece splitter
    v[1] = 1.0  # a second plane no vertex violates: every piece keeps all of its volume
    rest, rel, o = _cut(v, np.ones(500), np.arange(500))
    assert rest.shape == (1, 4, rel.size)
    np.testing.assert_allclose(np.bincount(o, rel, minlength=500), positive_fraction(f), atol=1e-12)
    # a linear function that is 1 - 2 x on the unit corner tet: V(x < 1/2) = 7/8
    assert positive_fraction(np.array([[1.0, -1.0, 1.0, 1.0]]))[0] == pytest.approx(7 / 8)


def test_2d_rejected():
    n, e = grid_mesh(np.linspace(0, 1, 3), np.linspace(0, 1, 3))
    m = ForwardModel(n, e)
    with pytest.raises(ModelError, match="3D"):
        coarse2fine(m, m)


@pytest.mark.data
def test_extruded_thorax_exact_mapping(thorax):
    fine, coarse = thorax["fwd"], thorax["coarse"]
    c2f = coarse2fine(fine, coarse)
    assert c2f.shape == (fine.n_elems, coarse.n_elems)
    vf = elem_volumes(fine.nodes, fine.elems)
    vc = elem_volumes(coarse.nodes, coarse.elems)
    assert np.max(np.abs(c2f.T @ vf - vc) / vc) <= 1e-9
    np.testing.assert_allclose(np.asarray(c2f.sum(axis=1)).ravel(), 1.0, atol=1e-9)
    # EIDORS's approximate mapping agrees on average (it samples points)
    approx = thorax["c2f_approx"]
    assert abs(approx - c2f).sum() / c2f.sum() < 0.2


def test_chunked_search_gives_the_same_matrix(monkeypatch):
    fn, fe = _perturbed_box(4, 8)
    cn, ce = _perturbed_box(3, 9)
    whole = tet_intersection_fractions(fn, fe, cn, ce)
    monkeypatch.setattr(c2f_mod, "_CHUNK", 37)
    chunked = tet_intersection_fractions(fn, fe, cn, ce)
    assert abs(whole - chunked).max() < 1e-15 and whole.nnz == chunked.nnz


def test_clipped_fractions_are_symmetric_in_the_two_tetrahedra():
    """vol(T & S) seen from either side: vol(T) clip(T in S) == vol(S) clip(S in T).

    Pairs of random overlapping tetrahedra exercise every number of cutting planes (1-4)
    and every inside/outside vertex pattern of the plane-major clipper.
    """
    rng = np.random.default_rng(3)
    n = 4000
    t = rng.normal(size=(n, 4, 3))
    s = rng.normal(size=(n, 4, 3)) * 0.8 + rng.normal(size=(n, 1, 3)) * 0.5
    fn = t.reshape(-1, 3)
    cn = s.reshape(-1, 3)
    elems = np.arange(4 * n).reshape(n, 4)
    gt, ht, vt = c2f_mod._barycentric_maps(fn, elems)
    gs, hs, vs = c2f_mod._barycentric_maps(cn, elems)
    lam = c2f_mod._lam(t, gs, hs)  # T's vertices in S's coordinates
    mu = c2f_mod._lam(s, gt, ht)
    a, b = vt * clipped_fractions(lam), vs * clipped_fractions(mu)
    assert np.count_nonzero(a > 0) > n // 4
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * vt.max())
