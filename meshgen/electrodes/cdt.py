"""Conforming Delaunay triangulation, refinement and smoothing in a 2D chart.

The triangulation contains every constraint segment (electrode outline and patch
boundary): a missing segment first loses the free points inside its diametral circle,
else it is split at its midpoint, unless splitting is forbidden for it (then the caller
grows the patch). Circumcentres of poor triangles are inserted (Delaunay refinement) and
free points are smoothed without letting any local worst angle drop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from meshgen.electrodes.tri2d import circumcentres, triangle_min_angles
from solver.topology import TRI_EDGES, face_keys

__all__ = [
    "Segments",
    "UnsplittableSegments",
    "conforming_delaunay",
    "refinement_points",
    "smooth_points",
]


class UnsplittableSegments(RuntimeError):
    """Constraint segments that are missing, encroached by fixed points, and may not be split.

    ``parents`` holds their input segment indices.
    """

    def __init__(self, parents: np.ndarray, quality: bool = False):
        super().__init__(f"{parents.size} constraint segments cannot be recovered")
        self.parents = parents
        #: True when raised for poor triangles on the segments rather than missing ones.
        self.quality = quality


@dataclass
class Segments:
    """Constraint segments: end points, and where each lies on its parent input segment.

    ``parent[i]`` indexes the input segment that segment ``i`` is part of; ``t0, t1`` are
    the positions of its end points along the parent (0 at its first point, 1 at its
    second).
    """

    ends: np.ndarray
    parent: np.ndarray
    t0: np.ndarray
    t1: np.ndarray


def conforming_delaunay(
    xy: np.ndarray,
    segments: np.ndarray | Segments,
    free: np.ndarray,
    max_rounds: int = 40,
    active: np.ndarray | None = None,
    splittable: np.ndarray | None = None,
    min_length: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Segments]:
    """Delaunay triangulation that contains every constraint segment as an edge.

    A missing segment first loses the free points inside its diametral circle; if none
    are there (other constrained points encroach), it is split at its midpoint.

    Parameters
    ----------
    xy : ndarray of shape (p, 2)
        Points; no duplicates.
    segments : ndarray of shape (s, 2) or Segments
        Point index pairs that must become edges (or the ``Segments`` of an earlier call).
    free : ndarray of bool, shape (p,)
        Points that may be deleted.
    max_rounds : int
        Limit on recovery rounds.
    active : ndarray of bool, shape (p,), optional
        Points to use (default all).
    splittable : ndarray of bool, shape (s,), optional
        Per input segment (``parent``): may it be split? Default all.
    min_length : float
        Segments shorter than twice this are never split (no slivers from repeated
        splitting next to a small input angle).

    Returns
    -------
    xy : ndarray of shape (p2, 2)
        Points, the input ones first, then segment midpoints.
    active : ndarray of bool, shape (p2,)
        Points still in the triangulation.
    tri : ndarray of shape (t, 3)
        Counter-clockwise triangles (indices into ``xy``) covering the convex hull.
    segs : Segments
        Final constraint segments (split ones replaced by their halves).

    Raises
    ------
    UnsplittableSegments
        If missing segments would need a split that ``splittable`` forbids.
    RuntimeError
        If the segments are still missing after ``max_rounds`` rounds.
    """
    xy = np.asarray(xy, dtype=np.float64)
    active = np.ones(xy.shape[0], dtype=bool) if active is None else active.copy()
    free = np.asarray(free, dtype=bool).copy()
    if isinstance(segments, Segments):
        segs = Segments(
            segments.ends.copy(), segments.parent.copy(), segments.t0.copy(), segments.t1.copy()
        )
    else:
        s = np.asarray(segments, dtype=np.int64)
        segs = Segments(s.copy(), np.arange(s.shape[0]), np.zeros(s.shape[0]), np.ones(s.shape[0]))
    for _ in range(max_rounds):
        idx = np.flatnonzero(active)
        tri = idx[Delaunay(xy[idx]).simplices]
        n = xy.shape[0]
        tri_edges = face_keys(tri[:, TRI_EDGES].reshape(-1, 2), n, unique=True)
        have = np.isin(face_keys(segs.ends, n), tri_edges)
        if have.all():
            return xy, active, _ccw(xy, tri), segs
        new_pts, keep, halves = [], np.ones(segs.ends.shape[0], dtype=bool), []
        stuck = []
        for i in np.flatnonzero(~have):  # loop over the few missing segments
            p, q = xy[segs.ends[i, 0]], xy[segs.ends[i, 1]]
            mid, rad = 0.5 * (p + q), 0.5 * float(np.hypot(*(q - p)))  # BLAS-free
            near = active & free & (np.linalg.norm(xy - mid, axis=1) < rad * (1 + 1e-9))
            if near.any():
                active &= ~near
                continue
            too_short = 2.0 * rad < 2.0 * min_length
            if too_short or (splittable is not None and not splittable[segs.parent[i]]):
                stuck.append(segs.parent[i])
                continue
            m_id = n + len(new_pts)
            new_pts.append(mid)
            tm = 0.5 * (segs.t0[i] + segs.t1[i])
            keep[i] = False
            halves.append((segs.ends[i, 0], m_id, segs.parent[i], segs.t0[i], tm))
            halves.append((m_id, segs.ends[i, 1], segs.parent[i], tm, segs.t1[i]))
        if stuck:
            raise UnsplittableSegments(np.unique(stuck))
        if new_pts:
            xy = np.vstack([xy, np.array(new_pts)])
            active = np.concatenate([active, np.ones(len(new_pts), dtype=bool)])
            free = np.concatenate([free, np.zeros(len(new_pts), dtype=bool)])
            h = np.array(halves, dtype=np.float64)
            segs = Segments(
                np.vstack([segs.ends[keep], h[:, :2].astype(np.int64)]),
                np.concatenate([segs.parent[keep], h[:, 2].astype(np.int64)]),
                np.concatenate([segs.t0[keep], h[:, 3]]),
                np.concatenate([segs.t1[keep], h[:, 4]]),
            )
    raise RuntimeError("constraint segments could not be recovered")


def _ccw(xy: np.ndarray, tri: np.ndarray) -> np.ndarray:
    p = xy[tri]
    det = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    tri = tri.copy()
    neg = det < 0
    tri[neg] = tri[neg][:, [0, 2, 1]]
    return tri[np.abs(det) > 0]


def smooth_points(
    xy: np.ndarray, tri: np.ndarray, movable: np.ndarray, n_iter: int = 4
) -> np.ndarray:
    """Laplacian smoothing of ``movable`` points that never lowers the worst angle locally.

    Each round moves every movable point to the mean of its neighbours, then puts back
    each point whose star (the triangles around it) got a smaller worst angle; points
    whose star then holds an inverted triangle are put back too.

    Returns
    -------
    ndarray of shape (p, 2)
        New positions (fixed points unchanged); the triangulation stays valid.
    """
    xy = xy.copy()
    n = xy.shape[0]
    e = np.sort(tri[:, TRI_EDGES].reshape(-1, 2), axis=1)
    _, first = np.unique(face_keys(e, n), return_index=True)
    e = e[first]  # distinct edges in row order, as np.unique(e, axis=0)
    deg = np.bincount(e.ravel(), minlength=n).astype(np.float64)
    mov = np.asarray(movable, dtype=bool) & (deg > 0)
    # Corners grouped by point, for the worst angle around each point (a minimum, so the
    # grouping order does not matter) and the neighbour sums (each point's terms in the
    # order np.add.at would add them: all "e[:, 0]" rows, then all "e[:, 1]" rows).
    by_pt = np.argsort(tri.ravel(), kind="stable")
    pts_at = tri.ravel()[by_pt]
    star_pts = np.unique(pts_at)
    star_start = np.searchsorted(pts_at, star_pts)
    corner_tri = by_pt // 3
    nb_to = np.concatenate([e[:, 0], e[:, 1]])
    nb_from = np.concatenate([e[:, 1], e[:, 0]])

    def worst(angles: np.ndarray) -> np.ndarray:
        out = np.full(n, np.inf)
        if star_pts.size:
            out[star_pts] = np.minimum.reduceat(angles[corner_tri], star_start)
        return out

    before = triangle_min_angles(xy, tri)
    for _ in range(n_iter):
        acc = np.stack(
            [np.bincount(nb_to, weights=xy[nb_from, k], minlength=n) for k in range(2)], axis=1
        )
        prop = xy.copy()
        prop[mov] = acc[mov] / deg[mov, None]
        after = triangle_min_angles(prop, tri)
        take = mov & (worst(after) > worst(before))
        new = np.where(take[:, None], prop, xy)
        now = triangle_min_angles(new, tri)
        while (now <= 0).any():  # undo moves around inverted triangles (rare)
            undo = np.zeros(n, dtype=bool)
            undo[tri[now <= 0].ravel()] = True
            new[undo & take] = xy[undo & take]
            take &= ~undo
            now = triangle_min_angles(new, tri)
        if not take.any():
            break
        xy, before = new, now  # the angles of the new positions are the next "before"
    return xy


def refinement_points(
    xy: np.ndarray, tri: np.ndarray, segs: Segments, min_angle: float
) -> np.ndarray:
    """Circumcentres of the triangles with a smallest angle below ``min_angle`` degrees.

    Circumcentres inside the diametral circle of a constraint segment are dropped (they
    would need the segment split), as are those crowding an existing vertex or each other.

    Returns
    -------
    ndarray of shape (q, 2)
    """
    from scipy.spatial import cKDTree

    ang = triangle_min_angles(xy, tri)
    bad = np.flatnonzero(ang < min_angle)
    if bad.size == 0:
        return np.zeros((0, 2))
    p = xy[tri[bad]]
    cc = circumcentres(p)
    short = np.min(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2), axis=1)
    a, b = xy[segs.ends[:, 0]], xy[segs.ends[:, 1]]
    mid, rad = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
    # Encroachment: a candidate inside some segment's diametral circle (all close pairs).
    close = cKDTree(cc).sparse_distance_matrix(
        cKDTree(mid), float(rad.max()) + 1e-15, output_type="coo_matrix"
    )
    enc = np.zeros(cc.shape[0], dtype=bool)
    enc[close.row[close.data < rad[close.col]]] = True
    used = np.unique(tri)
    d, _ = cKDTree(xy[used]).query(cc)
    ok = ~enc & (d > 0.5 * short) & np.all(np.isfinite(cc), axis=1)
    cc, short = cc[ok], short[ok]
    # Worst triangles first; drop candidates too close to an earlier accepted one.
    order = np.argsort(ang[bad][ok])
    cc, short = cc[order], short[order]
    keep = np.ones(cc.shape[0], dtype=bool)
    if cc.shape[0] > 1:
        for i, j in sorted(cKDTree(cc).query_pairs(float(short.max()) * 0.5)):
            if (
                keep[i]
                and keep[j]
                and float(np.hypot(*(cc[i] - cc[j]))) < 0.5 * min(short[i], short[j])
            ):
                keep[j] = False
    return cc[keep]
