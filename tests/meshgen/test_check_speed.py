"""intersecting_pairs with per-face boxes (issue 15) finds exactly the pairs it found before.

The reference is the replaced implementation (boxes made per candidate pair, the
in-triangle test on every row), kept here only to compare with.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshgen.surface import check
from meshgen.surface.check import candidate_pairs, intersecting_pairs
from tests.meshgen.electrode_surfaces import ellipsoid_surface


def _ref_segment_hits_triangle(p, q, a, b, c):
    s1 = check._orient(a, b, c, p)
    s2 = check._orient(a, b, c, q)
    cross = s1 * s2 < 0
    t1 = check._orient(p, q, a, b)
    t2 = check._orient(p, q, b, c)
    t3 = check._orient(p, q, c, a)
    inside = ((t1 > 0) & (t2 > 0) & (t3 > 0)) | ((t1 < 0) & (t2 < 0) & (t3 < 0))
    return cross & inside


def _ref_intersecting_pairs(points, faces, cell=None, among=None):
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    pairs = candidate_pairs(points, faces, cell, among)
    if pairs.size == 0:
        return pairs
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    pa, pb = points[fa], points[fb]
    overlap = np.all(pa.min(1) <= pb.max(1), axis=1) & np.all(pb.min(1) <= pa.max(1), axis=1)
    pairs, fa, fb, pa, pb = pairs[overlap], fa[overlap], fb[overlap], pa[overlap], pb[overlap]
    shared = (fa[:, :, None] == fb[:, None, :]).sum(axis=(1, 2))
    hit = np.zeros(pairs.shape[0], dtype=bool)
    none = shared == 0
    if none.any():
        A, B = pa[none], pb[none]
        h = np.zeros(A.shape[0], dtype=bool)
        for j in range(3):
            k = (j + 1) % 3
            h |= _ref_segment_hits_triangle(A[:, j], A[:, k], B[:, 0], B[:, 1], B[:, 2])
            h |= _ref_segment_hits_triangle(B[:, j], B[:, k], A[:, 0], A[:, 1], A[:, 2])
        hit[none] = h
    one = shared == 1
    if one.any():
        ia, ib = fa[one], fb[one]
        A, B = pa[one], pb[one]
        ja = np.argmax((ia[:, :, None] == ib[:, None, :]).any(axis=2), axis=1)
        jb = np.argmax((ib[:, :, None] == ia[:, None, :]).any(axis=2), axis=1)
        r = np.arange(A.shape[0])
        a1, a2 = A[r, (ja + 1) % 3], A[r, (ja + 2) % 3]
        b1, b2 = B[r, (jb + 1) % 3], B[r, (jb + 2) % 3]
        h = _ref_segment_hits_triangle(a1, a2, B[:, 0], B[:, 1], B[:, 2])
        h |= _ref_segment_hits_triangle(b1, b2, A[:, 0], A[:, 1], A[:, 2])
        hit[one] = h
    two = shared == 2
    if two.any():
        A, B = pa[two], pb[two]
        na = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
        nb = np.cross(B[:, 1] - B[:, 0], B[:, 2] - B[:, 0])
        cos = np.einsum("ij,ij->i", na, nb) / (
            np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1) + 1e-300
        )
        hit[two] = cos < -np.cos(np.radians(1.0))
    return pairs[hit]


def _crossing_surface(seed: int):
    """Two overlapping ellipsoids as one face set, one of them with jittered vertices and a
    folded-over vertex, so that pairs of every kind (0, 1, 2 shared vertices) intersect."""
    s = ellipsoid_surface(subdiv=3)
    rng = np.random.default_rng(seed)
    p2 = s.points * 0.9 + [0.05, 0.0, 0.02] + rng.normal(scale=2e-3, size=s.points.shape)
    p2[0] *= -0.3  # a vertex pulled through the surface: its faces fold
    points = np.concatenate([s.points, p2])
    faces = np.concatenate([s.faces, s.faces + s.points.shape[0]])
    return points, faces


@pytest.mark.parametrize("seed", range(3))
def test_face_boxes_give_the_same_pairs(seed):
    points, faces = _crossing_surface(seed)
    ref = _ref_intersecting_pairs(points, faces)
    got = intersecting_pairs(points, faces)
    assert ref.shape[0] > 100  # the surfaces do cross, so a wrong box filter would show
    assert np.array_equal(got, ref)
    among = np.zeros(faces.shape[0], dtype=bool)
    among[np.random.default_rng(seed).choice(faces.shape[0], 200, replace=False)] = True
    assert np.array_equal(
        intersecting_pairs(points, faces, among=among),
        _ref_intersecting_pairs(points, faces, among=among),
    )


def test_a_clean_surface_has_no_pairs():
    s = ellipsoid_surface(subdiv=3)
    assert intersecting_pairs(s.points, s.faces).shape == (0, 2)


def test_segment_test_on_the_crossing_rows_matches_all_rows():
    rng = np.random.default_rng(5)
    p, q, a, b, c = (rng.normal(size=(4000, 3)) for _ in range(5))
    got = check._segment_hits_triangle(p, q, a, b, c)
    assert np.array_equal(got, _ref_segment_hits_triangle(p, q, a, b, c))
    assert 0 < got.sum() < got.size
