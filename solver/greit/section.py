"""Cross-sections of a tetrahedral mesh by a plane z = level, and points inside them."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["in_triangles", "plane_section"]


def plane_section(
    nodes: np.ndarray, elems: np.ndarray, level: float
) -> tuple[np.ndarray, np.ndarray]:
    """Cross-section of a tetrahedral mesh by the plane ``z = level``.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, 3)
    elems : ndarray of shape (m, 4)
    level : float

    Returns
    -------
    points : ndarray of shape (k, 2)
        x, y of every edge crossing (the section's vertices, with repeats).
    triangles : ndarray of shape (t, 3, 2)
        The section as triangles (a quadrilateral cut is split in two).

    Examples
    --------
    >>> nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> pts, tri = plane_section(nodes, np.array([[0, 1, 2, 3]]), 0.5)
    >>> tri.shape, float(np.ptp(pts[:, 0]))
    ((1, 3, 2), 0.5)
    """
    d = nodes[:, 2] - level
    s = d[elems]
    neg = s < 0  # a node on the plane counts as above; its edges from below end on it
    n_neg = neg.sum(axis=1)
    cut = (n_neg > 0) & (n_neg < 4)
    el, neg, n_neg = elems[cut], neg[cut], n_neg[cut]
    order = np.argsort(~neg, axis=1, kind="stable")  # nodes below first
    el = np.take_along_axis(el, order, axis=1)

    def crossing(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        a, b = el[np.arange(el.shape[0]), i], el[np.arange(el.shape[0]), j]
        # pairs on one side give inf/NaN here; they are discarded by the case masks
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -d[a] / (d[b] - d[a])
            return nodes[a, :2] + t[:, None] * (nodes[b, :2] - nodes[a, :2])

    def at(k: int) -> np.ndarray:
        return np.full(el.shape[0], k)

    tris = []
    one, three, two = n_neg == 1, n_neg == 3, n_neg == 2
    # one node below: the three edges from it; three below: the three edges to the 4th
    p = [crossing(at(0), at(k)) for k in (1, 2, 3)]
    tris.append(np.stack(p, axis=1)[one])
    p = [crossing(at(k), at(3)) for k in (0, 1, 2)]
    tris.append(np.stack(p, axis=1)[three])
    # two below (0, 1), two above (2, 3): the quadrilateral 02-03-13-12
    q = [crossing(at(i), at(j)) for i, j in ((0, 2), (0, 3), (1, 3), (1, 2))]
    q = np.stack(q, axis=1)[two]
    tris.append(q[:, [0, 1, 2]])
    tris.append(q[:, [0, 2, 3]])
    triangles = np.concatenate(tris, axis=0)
    return triangles.reshape(-1, 2), triangles


def in_triangles(points: np.ndarray, triangles: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Which of ``points`` (n, 2) lie in any of ``triangles`` (t, 3, 2), as a bool mask."""
    inside = np.zeros(points.shape[0], dtype=bool)
    if triangles.shape[0] == 0 or points.shape[0] == 0:
        return inside
    a = triangles[:, 0]
    e1, e2 = triangles[:, 1] - a, triangles[:, 2] - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = det != 0
    tri, a, e1, e2, det = triangles[ok], a[ok], e1[ok], e2[ok], det[ok]
    # candidate points: within the largest centroid-to-vertex distance of the triangle
    ctr = tri.mean(axis=1)
    reach = np.sqrt(((tri - ctr[:, None]) ** 2).sum(axis=2)).max(axis=1)
    cand = cKDTree(points).query_ball_point(ctr, reach * (1 + 1e-9) + eps)
    it = np.repeat(np.arange(tri.shape[0]), [len(c) for c in cand])
    ip = np.concatenate([np.asarray(c, dtype=np.int64) for c in cand])
    r = points[ip] - a[it]
    u = (r[:, 0] * e2[it, 1] - r[:, 1] * e2[it, 0]) / det[it]
    v = (e1[it, 0] * r[:, 1] - e1[it, 1] * r[:, 0]) / det[it]
    hit = (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps)
    inside[ip[hit]] = True
    return inside
