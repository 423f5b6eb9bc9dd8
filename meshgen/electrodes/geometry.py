"""Small vectorised triangle-mesh helpers shared by the electrode modules.

Everything works on plain ``points (n, 3)`` / ``faces (m, 3)`` arrays in metres.
"""

from __future__ import annotations

import numpy as np

from meshgen.surface.ops import face_area_vectors
from solver.topology import face_keys

__all__ = [
    "closest_point_on_surface",
    "closest_point_on_triangles",
    "face_normals",
    "unique_edges",
]


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges of a triangle set.

    Parameters
    ----------
    faces : ndarray of shape (m, 3)
        Triangles, 0-based.

    Returns
    -------
    edges : ndarray of shape (n_edges, 2)
        Each edge once, ``edges[:, 0] < edges[:, 1]``.
    face_edges : ndarray of shape (m, 3)
        ``face_edges[f, i]`` is the edge from corner ``i`` to corner ``(i + 1) % 3`` of
        face ``f``.

    Examples
    --------
    >>> e, fe = unique_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    >>> e.tolist(), fe.tolist()
    ([[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]], [[0, 2, 1], [2, 3, 4]])
    """
    faces = np.asarray(faces, dtype=np.int64)
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    half.sort(axis=1)
    n = int(faces.max()) + 1 if faces.size else 1
    # Keys sort like the rows: the same edges and inverse as np.unique(half, axis=0).
    _, first, inverse = np.unique(face_keys(half, n), return_index=True, return_inverse=True)
    return half[first], inverse.reshape(-1, 3)


def face_normals(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals and areas of triangles.

    The unit-length, area-split form of :func:`meshgen.surface.ops.face_area_vectors`.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)

    Returns
    -------
    normals : ndarray of shape (m, 3)
        Right-hand-rule unit normals (zero for degenerate triangles).
    areas : ndarray of shape (m,)
        Areas in m^2.
    """
    cr = face_area_vectors(points, faces)
    norm = np.linalg.norm(cr, axis=1)
    normals = np.divide(cr, norm[:, None], out=np.zeros_like(cr), where=norm[:, None] > 0)
    return normals, 0.5 * norm


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", u, v)


def closest_point_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest point to ``p[i]`` on triangle ``(a[i], b[i], c[i])``, row by row.

    The Voronoi-region test of Ericson (Real-Time Collision Detection, 5.1.5), evaluated
    for all rows at once.

    Parameters
    ----------
    p, a, b, c : ndarray of shape (k, 3)

    Returns
    -------
    ndarray of shape (k, 3)

    Examples
    --------
    >>> a, b, c = np.eye(3)[None, 0], np.eye(3)[None, 1], np.eye(3)[None, 2]
    >>> closest_point_on_triangles(np.zeros((1, 3)), a, b, c).round(4).tolist()
    [[0.3333, 0.3333, 0.3333]]
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        s = va + vb + vc
        v = np.where(s != 0, vb / s, 0.0)
        w = np.where(s != 0, vc / s, 0.0)
        q = a + ab * v[:, None] + ac * w[:, None]
        # Edge and vertex regions override the interior formula (regions are disjoint up to
        # their shared borders, where both formulas agree).
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        q = np.where(m[:, None], b + t_bc[:, None] * (c - b), q)
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        q = np.where(m[:, None], a + t_ac[:, None] * ac, q)
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        q = np.where(m[:, None], a + t_ab[:, None] * ab, q)
    q = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, q)
    return q


def closest_point_on_surface(
    points: np.ndarray, faces: np.ndarray, queries: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point on a triangle mesh for each query point.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
    queries : ndarray of shape (q, 3)

    Returns
    -------
    closest : ndarray of shape (q, 3)
        Closest surface points.
    face : ndarray of shape (q,)
        Index of the face each closest point lies on.
    distance : ndarray of shape (q,)
        Euclidean distance, metres.

    Examples
    --------
    >>> pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> c, f, d = closest_point_on_surface(pts, np.array([[0, 1, 2]]), [[0.2, 0.2, 0.5]])
    >>> c.round(6).tolist(), int(f[0]), round(float(d[0]), 6)
    ([[0.2, 0.2, 0.0]], 0, 0.5)
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    queries = np.atleast_2d(np.asarray(queries, dtype=np.float64))
    p = points[faces]
    max_edge = float(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max())
    out_q = np.empty_like(queries)
    out_f = np.empty(queries.shape[0], dtype=np.int64)
    out_d = np.empty(queries.shape[0])
    for i, q in enumerate(queries):  # loop over query points (electrodes), not faces
        d = np.linalg.norm(points - q, axis=1)
        # The closest face has a vertex within (nearest vertex distance + its diameter).
        cand = np.flatnonzero((d[faces] <= d[faces].min() + max_edge + 1e-12).any(axis=1))
        tri = p[cand]
        qq = np.broadcast_to(q, (cand.size, 3))
        cp = closest_point_on_triangles(qq, tri[:, 0], tri[:, 1], tri[:, 2])
        dist = np.linalg.norm(cp - q, axis=1)
        j = int(np.argmin(dist))
        out_q[i], out_f[i], out_d[i] = cp[j], cand[j], dist[j]
    return out_q, out_f, out_d
