"""Planar point sets for electrode imprinting: outlines, fill points, point location.

In the local 2D chart of a surface patch around an electrode centre (origin), the
electrode outline is a polygon and the electrode interior and a graded annulus around it
are filled with well-spaced points; :mod:`meshgen.electrodes.cdt` triangulates them.

Shapes are given as ``(kind, a, b)``: a circle of radius ``a`` (``b`` ignored) or a
rectangle of half-width ``a`` (chart x, the ring tangent) and half-height ``b`` (chart y).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "TriangleGrid",
    "circumcentres",
    "locate",
    "offset_rings",
    "shape_interior",
    "shape_outline",
    "signed_distance",
    "triangle_min_angles",
]


#: Fewest vertices of a circle's outline polygon (a hexagon, for very coarse meshes).
MIN_OUTLINE = 6


def shape_outline(kind: str, a: float, b: float, h: float) -> np.ndarray:
    """Outline polygon, counter-clockwise, vertex spacing about ``h``.

    The circle polygon's radius is enlarged so that the polygon's area is exactly
    ``pi a^2``.

    Returns
    -------
    ndarray of shape (k, 2)

    Examples
    --------
    >>> p = shape_outline("circle", 1.0, 0.0, 0.5)
    >>> x, y = p.T
    >>> round(0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)), 12)
    3.14159265359
    """
    if kind == "circle":
        n = max(MIN_OUTLINE, math.ceil(2 * math.pi * a / h))
        ang = 2 * math.pi * np.arange(n) / n
        rr = a * math.sqrt((2 * math.pi / n) / math.sin(2 * math.pi / n))
        return rr * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    nx, ny = _rect_counts(a, b, h)
    xs = np.linspace(-a, a, nx + 1)
    ys = np.linspace(-b, b, ny + 1)
    bottom = np.stack([xs[:-1], np.full(nx, -b)], 1)
    right = np.stack([np.full(ny, a), ys[:-1]], 1)
    top = np.stack([xs[::-1][:-1], np.full(nx, b)], 1)
    left = np.stack([np.full(ny, -a), ys[::-1][:-1]], 1)
    return np.vstack([bottom, right, top, left])


def _rect_counts(a: float, b: float, h: float) -> tuple[int, int]:
    # Even counts put a grid point on the centre, so the centre is a mesh vertex.
    nx = max(2, 2 * math.ceil(a / h))
    ny = max(2, 2 * math.ceil(b / h))
    return nx, ny


def shape_interior(kind: str, a: float, b: float, h: float) -> np.ndarray:
    """Interior points (strictly inside the outline); the first one is the origin.

    Circles get concentric rings (spacing ``h``, alternate rings rotated half a step);
    rectangles a grid matching :func:`shape_outline`.

    Returns
    -------
    ndarray of shape (q, 2)
    """
    if kind == "circle":
        m = max(1, round(a / h))
        pts = [np.zeros((1, 2))]
        for i in range(1, m):
            r = a * i / m
            n = max(6, round(2 * math.pi * r / h))
            ang = 2 * math.pi * (np.arange(n) + 0.5 * (i % 2)) / n
            pts.append(r * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        return np.vstack(pts)
    nx, ny = _rect_counts(a, b, h)
    xs = np.linspace(-a, a, nx + 1)[1:-1]
    ys = np.linspace(-b, b, ny + 1)[1:-1]
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    # The origin first, as for circles (counts are even, so it is a grid point).
    first = int(np.argmin(np.linalg.norm(grid, axis=1)))
    grid[[0, first]] = grid[[first, 0]]
    grid[0] = 0.0
    return grid


def signed_distance(kind: str, a: float, b: float, xy: np.ndarray) -> np.ndarray:
    """Signed distance to the shape (negative inside), shape ``(q,)``.

    Examples
    --------
    >>> signed_distance("rect", 1.0, 0.5, np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5]])).round(3)
    array([-0.5  ,  1.   ,  1.414])
    """
    xy = np.atleast_2d(xy)
    if kind == "circle":
        return np.linalg.norm(xy, axis=1) - a
    q = np.abs(xy) - np.array([a, b])
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0.0)
    return outside + inside


def offset_rings(
    kind: str, a: float, b: float, h0: float, growth: float, h_max: float, d_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points on offset curves of the shape, graded outwards.

    Ring ``k`` lies at distance ``d_k = s_1 + ... + s_k`` from the outline with spacing
    ``s_k = min(h0 * growth**(k-1), h_max)``; rings stop beyond ``d_max``.

    Returns
    -------
    points : ndarray of shape (q, 2)
    spacing : ndarray of shape (q,)
        Local point spacing of each point's ring.
    """
    pts, sp = [], []
    d, k = 0.0, 0
    while True:
        s = min(h0 * growth**k, h_max)
        d += s
        k += 1
        if d > d_max:
            break
        if kind == "circle":
            r = a + d
            n = max(8, round(2 * math.pi * r / s))
            ang = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
            ring = r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        else:
            ring = _rounded_rect(a, b, d, s, shift=0.5 * (k % 2))
        pts.append(ring)
        sp.append(np.full(ring.shape[0], s))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0)
    return np.vstack(pts), np.concatenate(sp)


def _rounded_rect(a: float, b: float, d: float, s: float, shift: float) -> np.ndarray:
    """Points at spacing ~``s`` on the boundary of the rectangle grown by ``d``."""
    sides = np.array([2 * a, 2 * b, 2 * a, 2 * b])
    arc = 0.5 * math.pi * d
    total = float(sides.sum() + 4 * arc)
    n = max(8, round(total / s))
    t = (np.arange(n) + shift) * total / n
    # Walk: bottom side (left to right), corner, right side (up), corner, top, corner, left.
    starts = np.array([[-a, -b - d], [a + d, -b], [a, b + d], [-a - d, b]])
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    centres = np.array([[a, -b], [a, b], [-a, b], [-a, -b]])
    ang0 = np.array([-0.5 * math.pi, 0.0, 0.5 * math.pi, math.pi])
    out = np.empty((n, 2))
    edges = np.cumsum(np.ravel(np.stack([sides, np.full(4, arc)], 1)))
    seg = np.searchsorted(edges, t, side="right").clip(0, 7)
    local = t - np.concatenate([[0.0], edges])[seg]
    side = seg // 2
    on_side = seg % 2 == 0
    out[on_side] = starts[side[on_side]] + local[on_side, None] * dirs[side[on_side]]
    c = ~on_side
    phi = ang0[side[c]] + local[c] / max(d, 1e-300)
    out[c] = centres[side[c]] + d * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    return out


def locate(xy: np.ndarray, tri_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle containing each point and its barycentric coordinates.

    Triangles are binned on a uniform grid by their bounding boxes; each point is tested
    only against the triangles of its grid cell (all pairs at once).

    Parameters
    ----------
    xy : ndarray of shape (q, 2)
    tri_xy : ndarray of shape (t, 3, 2)
        Counter-clockwise triangles.

    Returns
    -------
    tri : ndarray of shape (q,)
        Index of the containing triangle (the one with the largest smallest barycentric
        coordinate), -1 if the point lies outside all of them (tolerance 1e-9).
    bary : ndarray of shape (q, 3)

    Examples
    --------
    >>> t = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    >>> i, b = locate(np.array([[0.2, 0.2], [0.9, 0.9], [2.0, 0.0]]), t)
    >>> i.tolist(), b[0].round(2).tolist()
    ([0, 1, -1], [0.6, 0.2, 0.2])
    """
    return TriangleGrid(tri_xy).locate(xy)


class TriangleGrid:
    """Triangles binned on a uniform grid by their bounding boxes, for :func:`locate`.

    Build it once for a triangle set that many point sets are located in (an electrode
    patch's chart); :meth:`locate` gives what :func:`locate` gives.

    Parameters
    ----------
    tri_xy : ndarray of shape (t, 3, 2)
        Counter-clockwise triangles.
    """

    def __init__(self, tri_xy: np.ndarray) -> None:
        self.tri_xy = tri_xy
        nt = tri_xy.shape[0]
        if nt == 0:
            return
        lo, hi = tri_xy.min(axis=1), tri_xy.max(axis=1)
        h = float(np.median(np.max(hi - lo, axis=1))) or 1.0
        origin = lo.min(axis=0)
        i0 = np.floor((lo - origin) / h).astype(np.int64)
        i1 = np.floor((hi - origin) / h).astype(np.int64)
        ncell = int(i1[:, 1].max()) + 1
        span = i1 - i0 + 1
        cnt = span[:, 0] * span[:, 1]
        t_idx = np.repeat(np.arange(nt), cnt)
        off = np.arange(t_idx.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = span[t_idx, 0]
        cell = (i0[t_idx, 0] + off % w) * ncell + (i0[t_idx, 1] + off // w)
        order = np.argsort(cell, kind="stable")
        cell, t_idx = cell[order], t_idx[order]
        self.grid = (origin, h, ncell, i1.max(axis=0), cell, t_idx)

    def locate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Containing triangle and barycentric coordinates of each point (see :func:`locate`)."""
        tri_xy = self.tri_xy
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        nq, nt = xy.shape[0], tri_xy.shape[0]
        out_t = np.full(nq, -1, dtype=np.int64)
        out_b = np.zeros((nq, 3))
        if nq == 0 or nt == 0:
            return out_t, out_b
        origin, h, ncell, top, cell, t_idx = self.grid
        qi = np.floor((xy - origin) / h).astype(np.int64)
        inside = (qi >= 0).all(axis=1) & (qi <= top).all(axis=1)
        qcell = np.where(inside, qi[:, 0] * ncell + qi[:, 1], -1)
        a = np.searchsorted(cell, qcell, side="left")
        b = np.searchsorted(cell, qcell, side="right")
        nc = np.where(inside, b - a, 0)
        q_idx = np.repeat(np.arange(nq), nc)
        cand = t_idx[np.repeat(a, nc) + np.arange(q_idx.size) - np.repeat(np.cumsum(nc) - nc, nc)]
        p = xy[q_idx]
        ta, tb, tc = tri_xy[cand, 0], tri_xy[cand, 1], tri_xy[cand, 2]
        det = (tb[:, 0] - ta[:, 0]) * (tc[:, 1] - ta[:, 1]) - (tb[:, 1] - ta[:, 1]) * (
            tc[:, 0] - ta[:, 0]
        )
        px, py = p[:, 0], p[:, 1]
        l1 = ((tb[:, 0] - px) * (tc[:, 1] - py) - (tb[:, 1] - py) * (tc[:, 0] - px)) / det
        l2 = ((tc[:, 0] - px) * (ta[:, 1] - py) - (tc[:, 1] - py) * (ta[:, 0] - px)) / det
        l3 = 1.0 - l1 - l2
        mn = np.minimum(np.minimum(l1, l2), l3)
        if q_idx.size == 0:
            return out_t, out_b
        # Per query (its candidates are consecutive) the first candidate with the largest
        # smallest coordinate; NaN (degenerate triangles) never wins over a number.
        has = np.flatnonzero(nc)
        n_of = nc[has]
        key = np.where(np.isnan(mn), -np.inf, mn)
        best = np.maximum.reduceat(key, np.cumsum(n_of) - n_of)
        pos = np.flatnonzero(key == np.repeat(best, n_of))
        grp = q_idx[pos]
        first = pos[np.concatenate([[True], grp[1:] != grp[:-1]])]
        ok = mn[first] > -1e-9
        sel = first[ok]
        out_t[q_idx[sel]] = cand[sel]
        out_b[q_idx[sel]] = np.stack([l1[sel], l2[sel], l3[sel]], axis=1)
        return out_t, out_b


def triangle_min_angles(xy: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Smallest angle of each triangle in degrees, negative for clockwise triangles.

    Works for 2D or 3D points (3D triangles are never negative).

    Examples
    --------
    >>> triangle_min_angles(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]]))
    array([45.])
    """
    p = xy[tri]
    e = [p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]]
    ln = [np.linalg.norm(v, axis=1) for v in e]
    # The smallest angle has the largest cosine: one arccos per triangle, not three.
    cos = None
    for i in range(3):
        c = -np.einsum("ij,ij->i", e[i - 1], e[i]) / np.maximum(ln[i - 1] * ln[i], 1e-300)
        cos = c if cos is None else np.maximum(cos, c)
    out = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    if p.shape[2] == 2:
        det = e[0][:, 0] * (-e[2][:, 1]) - e[0][:, 1] * (-e[2][:, 0])
        out = np.where(det > 0, out, -out)
    return out


def circumcentres(p: np.ndarray) -> np.ndarray:
    """Circumcentres of 2D triangles ``p`` of shape (t, 3, 2), shape ``(t, 2)``."""
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    d = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux = (cy * b2 - by * c2) / d
    uy = (bx * c2 - cx * b2) / d
    return a + np.stack([ux, uy], axis=1)
