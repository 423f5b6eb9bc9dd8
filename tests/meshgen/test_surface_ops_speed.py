"""The faster surface operations (issue 15) give exactly what the code they replaced gave.

The references below are the replaced implementations, kept here only to compare with:
``edge_table`` through ``np.unique``, the link condition through a sparse adjacency, the
flip pass computing every quantity for every edge.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from meshgen.surface import ops
from meshgen.surface.check import candidate_pairs
from meshgen.surface.ops import (
    _flip_gain,
    _independent_collapses,
    _link_condition,
    _tri_min_angle,
    collapse_short_edges,
    face_area_vectors,
    flip_pass,
    unit,
)
from meshgen.surface.remesh import remesh
from meshgen.surface.topology import edge_table
from solver.sorting import stable_argsort
from solver.topology import face_keys
from tests.meshgen.electrode_surfaces import ellipsoid_surface


def _ref_edge_table(faces):
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    n = int(faces.max()) + 1 if faces.size else 1
    _, first, inverse, counts = np.unique(
        face_keys(half, n), return_index=True, return_inverse=True, return_counts=True
    )
    fe = inverse.reshape(-1, 3)
    return np.sort(half[first], axis=1), fe, counts, np.argsort(fe.ravel(), kind="stable")


def _ref_link_condition(e, a, b, n):
    adj = sparse.coo_matrix(
        (np.ones(2 * e.shape[0]), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
        shape=(n, n),
    ).tocsr()
    common = adj[a].multiply(adj[b])
    n_common = np.asarray(common.sum(axis=1)).ravel()
    valence = np.asarray(adj.sum(axis=1)).ravel()
    cc = common.tocoo()
    low_valence = np.zeros(a.size, dtype=bool)
    np.logical_or.at(low_valence, cc.row, valence[cc.col] <= 3)
    return (n_common == 2) & ~low_valence


def _ref_ok(points, faces, mode, max_crease_deg, only_faces, max_turn_deg, frozen, min_angle):
    """Which edges the replaced flip_pass allowed, and their gains and new-edge keys."""
    table = _ref_table = edge_table(faces)
    ef, el, e = _ref_table.edge_faces(), _ref_table.edge_local(), table.edges
    f0, f1 = ef[:, 0], ef[:, 1]
    a, b = faces[f0, el[:, 0]], faces[f0, (el[:, 0] + 1) % 3]
    c, d = faces[f0, (el[:, 0] + 2) % 3], faces[f1, (el[:, 1] + 2) % 3]
    n0 = unit(face_area_vectors(points, faces[f0]))
    n1 = unit(face_area_vectors(points, faces[f1]))
    flat = np.einsum("ij,ij->i", n0, n1) > np.cos(np.radians(max_crease_deg))
    gain, ok = _flip_gain(points, e, (a, b, c, d), mode)
    new0, new1 = np.stack([a, d, c], axis=1), np.stack([d, b, c], axis=1)
    m0, m1 = unit(face_area_vectors(points, new0)), unit(face_area_vectors(points, new1))
    avg = unit(n0 + n1)
    cos_lim = np.cos(np.radians(max_crease_deg))
    turn_lim = np.cos(np.radians(max_crease_deg if max_turn_deg is None else max_turn_deg))
    ok &= flat & (c != d) & (gain > 1e-9)
    if frozen is not None:
        ok &= ~frozen[f0] & ~frozen[f1]
    if min_angle > 0:
        new_min = np.minimum(_tri_min_angle(points[new0]), _tri_min_angle(points[new1]))
        old_min = np.minimum(_tri_min_angle(points[faces[f0]]), _tri_min_angle(points[faces[f1]]))
        ok &= (new_min >= min_angle) | (new_min > old_min)
    if only_faces is not None:
        length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
        fe = table.face_edges[only_faces]
        allowed = np.zeros(e.shape[0], dtype=bool)
        allowed[fe[np.arange(fe.shape[0]), np.argmax(length[fe], axis=1)]] = True
        ok &= allowed
    ok &= (np.einsum("ij,ij->i", m0, m1) > cos_lim) & (np.einsum("ij,ij->i", m0, avg) > turn_lim)
    ok &= np.einsum("ij,ij->i", m1, avg) > turn_lim
    nkey = points.shape[0]
    new_key = np.minimum(c, d) * nkey + np.maximum(c, d)
    ok &= ~np.isin(new_key, e[:, 0] * nkey + e[:, 1])
    return ok, gain, new_key


def _noisy_sphere(seed: int, subdiv: int = 4):
    """An ellipsoid with irregular valences (random collapses) and jittered points."""
    s = ellipsoid_surface(subdiv=subdiv)
    p, f = s.points, s.faces
    e = edge_table(f).edges
    mean_edge = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1).mean()
    rng = np.random.default_rng(seed)
    size = mean_edge * (1.0 + 0.8 * rng.random(p.shape[0]))
    for _ in range(2):
        p, f, size, _ = collapse_short_edges(p, f, size)
    return p + rng.normal(scale=0.1 * mean_edge, size=p.shape), f


@pytest.mark.parametrize("seed", [0, 1])
def test_edge_table_equals_the_unique_based_one(seed):
    rng = np.random.default_rng(seed)
    _, sphere = _noisy_sphere(seed)
    cases = [
        sphere,
        np.array([[0, 1, 2], [0, 2, 3]]),
        np.array([[5, 7, 9]]),
        rng.integers(0, 40, (300, 3)),  # repeated and non-manifold edges
        rng.integers(0, 3 * 10**9, (200, 3)),  # keys too large to pack: the fallback
    ]
    for faces in cases:
        ref = _ref_edge_table(faces)
        t = edge_table(faces)
        for got, want in zip((t.edges, t.face_edges, t.counts, t.half_order), ref, strict=True):
            assert got.dtype == want.dtype and np.array_equal(got, want)
    t = edge_table(sphere)
    # the cached order serves edge_faces / edge_local as the on-demand one did
    ef = (np.argsort(t.face_edges.ravel(), kind="stable") // 3).reshape(-1, 2)
    assert np.array_equal(t.edge_faces(), ef)
    empty = edge_table(np.zeros((0, 3), dtype=np.int64))
    assert empty.edges.shape == (0, 2) and empty.face_edges.shape == (0, 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_link_condition_equals_the_sparse_one(seed):
    pts, faces = _noisy_sphere(seed)
    table = edge_table(faces)
    e, n = table.edges, pts.shape[0]
    length = np.linalg.norm(pts[e[:, 0]] - pts[e[:, 1]], axis=1)
    rng = np.random.default_rng(seed)
    cand = rng.random(e.shape[0]) < 0.3
    idx = _independent_collapses(e, faces, length, cand, n)
    assert idx.size > 50
    a, b = e[idx, 0], e[idx, 1]
    swap = rng.random(a.size) < 0.5
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    got = _link_condition(e, faces, a, b, n)
    assert np.array_equal(got, _ref_link_condition(e, a, b, n))
    # a tetrahedron's edges fail it (three common neighbours... of valence 3)
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    te = edge_table(tet).edges
    assert not _link_condition(te, tet, np.array([0]), np.array([1]), 4).any()


@pytest.mark.parametrize(
    "kw",
    [
        dict(mode="valence", max_crease_deg=30.0),
        dict(mode="valence", max_crease_deg=30.0, min_angle=20.0, frozen=True),
        dict(mode="delaunay", max_crease_deg=30.0, frozen=True),
        dict(mode="delaunay", max_crease_deg=60.0, max_turn_deg=60.0, only=True, frozen=True),
    ],
)
def test_flip_pass_equals_the_replaced_one(kw):
    pts, faces = _noisy_sphere(3)
    rng = np.random.default_rng(4)
    frozen = rng.random(faces.shape[0]) < 0.1 if kw.get("frozen") else None
    only = rng.random(faces.shape[0]) < 0.3 if kw.get("only") else None
    args = (kw["mode"], kw["max_crease_deg"], only, kw.get("max_turn_deg"), frozen)
    ok, gain, new_key = _ref_ok(pts, faces, *args, kw.get("min_angle", 0.0))
    idx = ops._independent_flips(edge_table(faces), ok, gain, new_key)
    assert idx.size > 10
    got, k = flip_pass(
        pts, faces, kw["mode"], kw["max_crease_deg"], only_faces=only,
        max_turn_deg=kw.get("max_turn_deg"), frozen_faces=frozen,
        min_angle=kw.get("min_angle", 0.0),
    )  # fmt: skip
    table = edge_table(faces)
    ef, el = table.edge_faces(), table.edge_local()
    f0, f1 = ef[idx, 0], ef[idx, 1]
    want = faces.copy()
    a, b = faces[f0, el[idx, 0]], faces[f0, (el[idx, 0] + 1) % 3]
    c, d = faces[f0, (el[idx, 0] + 2) % 3], faces[f1, (el[idx, 1] + 2) % 3]
    want[f0], want[f1] = np.stack([a, d, c], 1), np.stack([d, b, c], 1)
    assert k == idx.size and np.array_equal(got, want)


def test_remeshing_with_the_faster_ops_is_still_deterministic_and_valid():
    pts, faces = _noisy_sphere(5)
    out = [remesh(pts, faces, 0.012, iterations=4) for _ in range(2)]
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    t = edge_table(out[0][1])
    assert np.all(t.counts == 2)  # still closed and manifold
    size = np.full(out[0][0].shape[0], 0.02)
    p2, f2, _, k = collapse_short_edges(out[0][0], out[0][1], size, min_angle=15.0)
    assert k > 0 and np.all(edge_table(f2).counts == 2) and p2.shape[0] < out[0][0].shape[0]


def _ref_candidate_pairs(points, faces, cell=None, among=None):
    p = points[faces]
    lo, hi = p.min(axis=1), p.max(axis=1)
    if cell is None:
        cell = float(np.median(np.linalg.norm(p[:, 1] - p[:, 0], axis=1))) * 1.5
    origin = lo.min(axis=0)
    ilo = np.floor((lo - origin) / cell).astype(np.int64)
    ihi = np.floor((hi - origin) / cell).astype(np.int64)
    span = ihi - ilo + 1
    count = span.prod(axis=1)
    face_of = np.repeat(np.arange(faces.shape[0]), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    sy, sz = span[face_of, 1], span[face_of, 2]
    ijk = ilo[face_of] + np.stack([local // (sy * sz), (local // sz) % sy, local % sz], axis=1)
    dims = ihi.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.lexsort((face_of, key))
    key, face_of = key[order], face_of[order]
    if among is not None:
        keep = np.isin(key, key[among[face_of]])
        key, face_of = key[keep], face_of[keep]
    _, start, size = np.unique(key, return_index=True, return_counts=True)
    rank = np.arange(key.size) - np.repeat(start, size)
    n_after = np.repeat(size, size) - 1 - rank
    first = np.repeat(np.arange(key.size), n_after)
    step = np.arange(n_after.sum()) - np.repeat(np.cumsum(n_after) - n_after, n_after) + 1
    a, b = face_of[first], face_of[first + step]
    pair = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    pair = pair[pair[:, 0] != pair[:, 1]]
    if among is not None:
        pair = pair[among[pair[:, 0]] | among[pair[:, 1]]]
    if pair.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    _, first = np.unique(face_keys(pair, faces.shape[0]), return_index=True)
    return pair[first]


@pytest.mark.parametrize("seed", [0, 1])
def test_candidate_pairs_equal_the_replaced_ones(seed):
    pts, faces = _noisy_sphere(seed)
    rng = np.random.default_rng(seed)
    masks = [None, rng.random(faces.shape[0]) < 0.05, np.zeros(faces.shape[0], dtype=bool)]
    for among in masks:
        for cell in (None, 0.03):
            got = candidate_pairs(pts, faces, cell, among)
            want = _ref_candidate_pairs(pts, faces, cell, among)
            assert got.dtype == want.dtype and np.array_equal(got, want)
    assert candidate_pairs(pts, faces).shape[0] > faces.shape[0]
    # the packed sort and the stable argsort it replaces give one order
    keys = rng.integers(0, 50, 1000)
    assert np.array_equal(stable_argsort(keys, 50), np.argsort(keys, kind="stable"))
    assert np.array_equal(stable_argsort(keys, 2**61), np.argsort(keys, kind="stable"))


def test_smoothed_mask_distance_equals_the_masked_writes_it_replaced():
    from scipy import ndimage as ndi
    from scipy.special import ndtri

    from meshgen.surface.field import SmoothedMask

    rng = np.random.default_rng(7)
    values = np.clip(ndi.gaussian_filter(rng.random((30, 30, 30)), 2.0) * 8 - 3.5, 0, 1)
    values = values.astype(np.float32)
    assert (values == 0).any() and (values == 1).any() and ((values > 0) & (values < 1)).any()
    affine = np.diag([1.5, 1.5, 2.0, 1.0])
    mask = SmoothedMask(values, affine, sigma=1.7, volume_ml=1.0)
    pts = rng.random((20000, 3)) * np.array([45.0, 45.0, 60.0]) - 2.0
    got = mask.distance(pts)
    inv = np.linalg.inv(affine)
    ijk = pts @ inv[:3, :3].T + inv[:3, 3]
    v = ndi.map_coordinates(values, ijk.T, order=1, mode="constant", cval=0.0)
    v = v.astype(np.float64)
    lo, hi = v <= 1e-6, v >= 1.0 - 1e-6
    want = np.empty_like(v)
    want[lo], want[hi] = ndtri(1e-6), ndtri(1.0 - 1e-6)
    want[~(lo | hi)] = ndtri(v[~(lo | hi)])
    assert np.array_equal(got, 1.7 * want)
