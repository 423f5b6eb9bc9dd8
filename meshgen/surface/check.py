"""Geometric checks of triangle surfaces: self-intersections, clearances, inside tests.

Triangle pairs that may touch come from a uniform grid (every triangle is listed in the
cells its bounding box covers); the pairs are then tested on whole arrays:

* pairs without a shared vertex intersect when an edge of one crosses the other
  (six segment-triangle tests with orientation predicates);
* pairs sharing one vertex intersect when the opposite edge of either crosses the other;
* pairs sharing an edge intersect when they fold onto each other (angle below 1 degree).

Coplanar overlaps of unrelated triangles are not detected; on surfaces remeshed from a
smooth field they do not occur in practice.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from solver.sorting import stable_argsort
from solver.topology import face_keys

__all__ = [
    "candidate_pairs",
    "closest_distance",
    "intersecting_pairs",
    "point_triangle_distance",
    "winding_number",
]


def candidate_pairs(
    points: np.ndarray,
    faces: np.ndarray,
    cell: float | None = None,
    among: np.ndarray | None = None,
) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, of faces whose bounding boxes share a grid cell.

    With ``among`` (a boolean mask of faces) only the pairs with at least one face in it.
    """
    p = points[faces]
    # the corners' min / max columnwise: the same values as p.min(axis=1), at a fifth
    lo = np.minimum(np.minimum(p[:, 0], p[:, 1]), p[:, 2])
    hi = np.maximum(np.maximum(p[:, 0], p[:, 1]), p[:, 2])
    if cell is None:
        cell = float(np.median(np.linalg.norm(p[:, 1] - p[:, 0], axis=1))) * 1.5
    origin = lo.min(axis=0)
    ilo = np.floor((lo - origin) / cell).astype(np.int64)
    ihi = np.floor((hi - origin) / cell).astype(np.int64)
    span = ihi - ilo + 1
    count = span.prod(axis=1)
    face_of = np.repeat(np.arange(faces.shape[0]), count)
    # Offset of every (face, cell) entry inside its face's box, decoded into (dx, dy, dz).
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    sy, sz = span[face_of, 1], span[face_of, 2]
    dx = local // (sy * sz)
    dy = (local // sz) % sy
    dz = local % sz
    ijk = ilo[face_of] + np.stack([dx, dy, dz], axis=1)
    dims = ihi.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    # face_of ascends, so the stable order by key is lexsort((face_of, key))
    order = stable_argsort(key, int(np.prod(dims)))
    key, face_of = key[order], face_of[order]
    if among is not None:
        # Only the cells an ``among`` face covers can give a wanted pair (both sorted).
        wanted = key[among[face_of]]
        at = np.searchsorted(wanted, key).clip(max=max(wanted.size - 1, 0))
        keep = wanted[at] == key if wanted.size else np.zeros(key.size, dtype=bool)
        key, face_of = key[keep], face_of[keep]
    # cells as runs of the sorted keys (np.unique's index and counts)
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if key.size else key[:0]
    size = np.diff(np.r_[start, key.size])
    # All pairs within each cell: entry at rank r in a cell of size s pairs with the s-1-r after it.
    rank = np.arange(key.size) - np.repeat(start, size)
    n_after = np.repeat(size, size) - 1 - rank
    first = np.repeat(np.arange(key.size), n_after)
    step = np.arange(n_after.sum()) - np.repeat(np.cumsum(n_after) - n_after, n_after) + 1
    a = face_of[first]
    b = face_of[first + step]
    pair = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    pair = pair[pair[:, 0] != pair[:, 1]]
    if among is not None:
        pair = pair[among[pair[:, 0]] | among[pair[:, 1]]]
    if pair.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # distinct pairs in (i, j) order, each at its first occurrence (np.unique's index)
    nf = faces.shape[0]
    if nf * nf < 2**62:
        pk = pair[:, 0] * nf + pair[:, 1]  # face_keys of rows with i < j
        order = stable_argsort(pk, nf * nf)
    else:
        pk = face_keys(pair, nf)
        order = np.argsort(pk, kind="stable")
    sk = pk[order]
    return pair[order[np.r_[True, sk[1:] != sk[:-1]]]]


def _orient(a, b, c, d):
    """Six times the signed volume of (a, b, c, d), all (k, 3)."""
    u, v, w = (b - a).T, (c - a).T, (d - a).T
    return (
        u[0] * (v[1] * w[2] - v[2] * w[1])
        + u[1] * (v[2] * w[0] - v[0] * w[2])
        + u[2] * (v[0] * w[1] - v[1] * w[0])
    )


def _segment_hits_triangle(p, q, a, b, c):
    """Strict crossing of segment p-q through triangle a-b-c (all (k, 3)).

    The in-triangle test is made only for the segments whose ends lie on opposite sides
    of the plane (few: most candidate pairs are neighbours that do not cross), on those
    rows alone; ``_orient`` is elementwise, so the answers are those of testing all rows.
    """
    s1 = _orient(a, b, c, p)
    s2 = _orient(a, b, c, q)
    out = s1 * s2 < 0
    rows = np.flatnonzero(out)
    if rows.size:
        p, q, a, b, c = p[rows], q[rows], a[rows], b[rows], c[rows]
        t1 = _orient(p, q, a, b)
        t2 = _orient(p, q, b, c)
        t3 = _orient(p, q, c, a)
        out[rows] = ((t1 > 0) & (t2 > 0) & (t3 > 0)) | ((t1 < 0) & (t2 < 0) & (t3 < 0))
    return out


def intersecting_pairs(
    points: np.ndarray,
    faces: np.ndarray,
    cell: float | None = None,
    among: np.ndarray | None = None,
) -> np.ndarray:
    """Pairs of faces that intersect other than along their shared vertices/edge, ``(k, 2)``.

    ``among`` (a boolean mask of faces) keeps only the pairs with at least one face in it:
    after a local change only the changed faces need testing against the rest.

    Examples
    --------
    >>> import pyvista as pv
    >>> s = pv.Icosphere(radius=1.0, nsub=2)
    >>> f = s.faces.reshape(-1, 4)[:, 1:]
    >>> intersecting_pairs(np.asarray(s.points, float), f).shape[0]
    0
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if among is not None:
        among = np.asarray(among, dtype=bool)
        if among.shape != (faces.shape[0],):
            raise ValueError(f"among must be a mask of the {faces.shape[0]} faces")
    pairs = candidate_pairs(points, faces, cell, among)
    if pairs.size == 0:
        return pairs
    # Boxes of the faces first (a face is in many candidate pairs; the minimum of three
    # vertices is exact, so the same pairs pass as with boxes made per pair), and the
    # vertices gathered only for the pairs whose boxes overlap.
    corner = points[faces]
    lo = np.minimum(np.minimum(corner[:, 0], corner[:, 1]), corner[:, 2])
    hi = np.maximum(np.maximum(corner[:, 0], corner[:, 1]), corner[:, 2])
    a, b = pairs[:, 0], pairs[:, 1]
    # per coordinate on 1-d columns (gathers of rows and np.all along the short axis cost
    # four times as much)
    overlap = np.ones(a.size, dtype=bool)
    for x in range(3):
        lo_x, hi_x = np.ascontiguousarray(lo[:, x]), np.ascontiguousarray(hi[:, x])
        overlap &= lo_x[a] <= hi_x[b]
        overlap &= lo_x[b] <= hi_x[a]
    pairs = pairs[overlap]
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    pa, pb = corner[pairs[:, 0]], corner[pairs[:, 1]]
    # eq[i][j]: corner i of the first face is corner j of the second (1-d columns: the
    # (k, 3, 3) comparison and its sums along short axes cost three times as much)
    eq = [[fa[:, i] == fb[:, j] for j in range(3)] for i in range(3)]
    in_b = [eq[i][0] | eq[i][1] | eq[i][2] for i in range(3)]  # corner i of a is in b
    in_a = [eq[0][j] | eq[1][j] | eq[2][j] for j in range(3)]  # corner j of b is in a
    shared = sum(eq[i][j].view(np.int8) for i in range(3) for j in range(3))
    hit = np.zeros(pairs.shape[0], dtype=bool)

    none = shared == 0
    if none.any():
        A, B = pa[none], pb[none]
        h = np.zeros(A.shape[0], dtype=bool)
        for j in range(3):
            k = (j + 1) % 3
            h |= _segment_hits_triangle(A[:, j], A[:, k], B[:, 0], B[:, 1], B[:, 2])
            h |= _segment_hits_triangle(B[:, j], B[:, k], A[:, 0], A[:, 1], A[:, 2])
        hit[none] = h

    one = shared == 1
    if one.any():
        A, B = pa[one], pb[one]
        # Local position of the shared vertex in each face; the opposite edge is the other two.
        # (the one shared corner: the index of the only true column)
        ja = in_b[1][one].view(np.int8) + 2 * in_b[2][one].view(np.int8)
        jb = in_a[1][one].view(np.int8) + 2 * in_a[2][one].view(np.int8)
        r = np.arange(A.shape[0])
        a1, a2 = A[r, (ja + 1) % 3], A[r, (ja + 2) % 3]
        b1, b2 = B[r, (jb + 1) % 3], B[r, (jb + 2) % 3]
        h = _segment_hits_triangle(a1, a2, B[:, 0], B[:, 1], B[:, 2])
        h |= _segment_hits_triangle(b1, b2, A[:, 0], A[:, 1], A[:, 2])
        hit[one] = h

    two = shared == 2
    if two.any():
        A, B = pa[two], pb[two]
        na = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
        nb = np.cross(B[:, 1] - B[:, 0], B[:, 2] - B[:, 0])
        cos = np.einsum("ij,ij->i", na, nb) / (
            np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1) + 1e-300
        )
        # Consistently oriented neighbours folded onto each other have opposite normals.
        hit[two] = cos < -np.cos(np.radians(1.0))
    return pairs[hit]


def point_triangle_distance(
    x: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Euclidean distance from points ``x`` to triangles ``(a, b, c)``, all shape (k, 3)."""
    ab, ac, ax = b - a, c - a, x - a
    d1 = np.einsum("ij,ij->i", ab, ax)
    d2 = np.einsum("ij,ij->i", ac, ax)
    bx = x - b
    d3 = np.einsum("ij,ij->i", ab, bx)
    d4 = np.einsum("ij,ij->i", ac, bx)
    cx = x - c
    d5 = np.einsum("ij,ij->i", ab, cx)
    d6 = np.einsum("ij,ij->i", ac, cx)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        closest = a + v[:, None] * ab + w[:, None] * ac
        # Edges and vertices (Voronoi regions of the triangle's features).
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    closest = np.where(on_bc[:, None], b + t_bc[:, None] * (c - b), closest)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    closest = np.where(on_ac[:, None], a + t_ac[:, None] * ac, closest)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    closest = np.where(on_ab[:, None], a + t_ab[:, None] * ab, closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, closest)
    return np.linalg.norm(x - closest, axis=1)


def closest_distance(
    x: np.ndarray, points: np.ndarray, faces: np.ndarray, k: int = 12
) -> np.ndarray:
    """Distance from each point of ``x`` (n, 3) to the surface ``(points, faces)``.

    Exact among the ``k`` triangles with the nearest centroids (enough on quasi-uniform
    surfaces, where the closest triangle is always among them).
    """
    cen = points[faces].mean(axis=1)
    k = min(k, faces.shape[0])
    _, idx = cKDTree(cen).query(x, k=k)
    idx = idx.reshape(x.shape[0], k)
    tri = points[faces[idx.ravel()]]
    d = point_triangle_distance(np.repeat(x, k, axis=0), tri[:, 0], tri[:, 1], tri[:, 2])
    return d.reshape(-1, k).min(axis=1)


def winding_number(x: np.ndarray, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of the closed surface at points ``x`` (n, 3).

    About 1 inside an outward-oriented closed surface, 0 outside.
    """
    out = np.zeros(x.shape[0])
    tri = points[faces]
    for start in range(0, x.shape[0], 64):
        xs = x[start : start + 64]
        a = tri[None, :, 0] - xs[:, None]
        b = tri[None, :, 1] - xs[:, None]
        c = tri[None, :, 2] - xs[:, None]
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        num = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ijk,ijk->ij", a, b) * lc
            + np.einsum("ijk,ijk->ij", b, c) * la
            + np.einsum("ijk,ijk->ij", c, a) * lb
        )
        out[start : start + 64] = (2.0 * np.arctan2(num, den)).sum(axis=1) / (4.0 * np.pi)
    return out
