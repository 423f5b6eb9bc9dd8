"""Plane cuts of a closed surface and equal arc-length electrode centres on them.

A horizontal plane ``z = z0`` cuts every surface edge whose end points lie on opposite
sides of it (the paper's eqs. 9-10: ``t = w1 / (w1 - w2)``, ``M = p1 + t (p2 - p1)`` with
``w = z - z0``); the crossing points of the two cut edges of each triangle are joined,
which gives closed loops. A ring needs exactly one loop. Its centres are placed at equal
arc length on a periodic cubic spline through the loop, starting on a ray from the loop's
centroid at a clinical angle (0 = anterior midline, 90 = patient's right), and are then
snapped back onto the cut polyline, which lies on the surface.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import splev, splprep
from scipy.sparse.csgraph import connected_components, depth_first_order

from meshgen.electrodes.geometry import unique_edges
from meshgen.errors import ElectrodeError

__all__ = ["Perimeter", "perimeter_at", "plane_loops", "ring_centres"]

log = logging.getLogger(__name__)

DIRECTIONS = ("right", "left")


def plane_loops(points: np.ndarray, faces: np.ndarray, z: float) -> list[np.ndarray]:
    """All closed loops in which the plane ``z`` cuts a closed triangle surface.

    Vertices exactly on the plane count as above it (a symbolic perturbation), so every
    triangle is cut in 0 or 2 edges and the loops are well defined.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
        Vertex coordinates, metres.
    faces : ndarray of shape (m, 3)
        Triangles of a closed manifold surface.
    z : float
        Height of the cutting plane, metres.

    Returns
    -------
    list of ndarray of shape (k_i, 3)
        One ordered point loop per connected cut (first point not repeated), longest
        first.

    Raises
    ------
    ElectrodeError
        If the surface is open or non-manifold where the plane cuts it.
    """
    points = np.asarray(points, dtype=np.float64)
    above = points[:, 2] >= z
    # Only triangles with vertices on both sides are cut; both triangles of a cut edge are.
    fa = above[faces]
    faces = faces[fa.any(axis=1) & ~fa.all(axis=1)]
    if faces.shape[0] == 0:
        return []
    edges, face_edges = unique_edges(faces)
    crossing = above[edges[:, 0]] != above[edges[:, 1]]
    if not crossing.any():
        return []
    node_of_edge = np.full(edges.shape[0], -1, dtype=np.int64)
    node_of_edge[crossing] = np.arange(int(crossing.sum()))
    e = edges[crossing]
    w1 = points[e[:, 0], 2] - z
    w2 = points[e[:, 1], 2] - z
    t = w1 / (w1 - w2)  # eq. 9 with n = z-axis
    cut = points[e[:, 0]] + t[:, None] * (points[e[:, 1]] - points[e[:, 0]])  # eq. 10
    cut[:, 2] = z
    fc = crossing[face_edges]
    per_face = fc.sum(axis=1)
    two = per_face == 2
    # Each cut face links the crossing points of its two cut edges.
    links = node_of_edge[face_edges[two]][fc[two]].reshape(-1, 2)
    k = cut.shape[0]
    adj = sp.coo_matrix(
        (np.ones(2 * links.shape[0]), (links.ravel(), links[:, ::-1].ravel())), shape=(k, k)
    ).tocsr()
    adj.sum_duplicates()
    degree = np.diff(adj.indptr)
    if np.any(degree != 2):
        bad = cut[degree != 2][0] * 1000
        raise ElectrodeError(
            f"the surface is open or non-manifold where the plane z = {z * 1000:.1f} mm cuts "
            f"it (near x = {bad[0]:.1f}, y = {bad[1]:.1f} mm); close and repair the surface "
            "or move the ring"
        )
    n_comp, comp = connected_components(adj, directed=False)
    loops = []
    for c in range(n_comp):  # loop over cut components (a handful), not over faces
        start = int(np.flatnonzero(comp == c)[0])
        order = depth_first_order(adj, start, directed=False, return_predecessors=False)
        loop = cut[order]
        step = np.linalg.norm(np.diff(loop, axis=0, append=loop[:1]), axis=1)
        loop = loop[step > 1e-12]
        if loop.shape[0] >= 3:
            loops.append(loop)
    loops.sort(key=lambda lp: -_length(lp))
    return loops


def _length(loop: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(loop, axis=0, append=loop[:1]), axis=1).sum())


def _signed_area_xy(loop: np.ndarray) -> float:
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _centroid_xy(loop: np.ndarray) -> np.ndarray:
    x, y = loop[:, 0], loop[:, 1]
    cr = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cr.sum() / 2.0
    cx = np.sum((x + np.roll(x, -1)) * cr) / (6.0 * a)
    cy = np.sum((y + np.roll(y, -1)) * cr) / (6.0 * a)
    return np.array([cx, cy])


@dataclass(frozen=True, eq=False)
class Perimeter:
    """One closed plane cut of a surface, ordered in the numbering direction.

    Parameters
    ----------
    points : ndarray of shape (k, 3)
        Cut points on the surface, metres, in order (first point not repeated). For
        ``direction="right"`` the loop runs from anterior towards the patient's right,
        i.e. clockwise seen from the head.
    z : float
        Plane height, metres.
    direction : str
        ``"right"`` or ``"left"``.
    """

    points: np.ndarray
    z: float
    direction: str = "right"

    @property
    def cumulative(self) -> np.ndarray:
        """Arc length at each point and at the closing point, shape ``(k + 1,)``, metres."""
        seg = np.linalg.norm(np.diff(self.points, axis=0, append=self.points[:1]), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        """Perimeter in metres."""
        return float(self.cumulative[-1])

    @property
    def centroid(self) -> np.ndarray:
        """Area centroid of the cut, shape ``(3,)``."""
        return np.append(_centroid_xy(self.points), self.z)

    def arc_position(self, q: np.ndarray) -> np.ndarray:
        """Arc coordinate (metres from point 0) of the loop point closest to each ``q``.

        Parameters
        ----------
        q : ndarray of shape (j, 3)

        Returns
        -------
        ndarray of shape (j,)
        """
        a = self.points[:, :2]
        b = np.roll(a, -1, axis=0)
        d = b - a
        qq = np.atleast_2d(q)[:, None, :2]
        t = np.clip(np.einsum("qkd,kd->qk", qq - a, d) / np.einsum("kd,kd->k", d, d), 0, 1)
        dist = np.linalg.norm(a + t[..., None] * d - qq, axis=2)
        i = np.argmin(dist, axis=1)
        seg = np.linalg.norm(d, axis=1)
        return self.cumulative[i] + t[np.arange(i.size), i] * seg[i]

    def snap(self, q: np.ndarray) -> np.ndarray:
        """Closest point of the cut polyline (which lies on the surface) to each ``q``."""
        s = self.arc_position(q)
        return self.at(s)

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points of the cut polyline at arc coordinates ``s`` (metres, taken modulo L)."""
        cum = self.cumulative
        s = np.mod(np.asarray(s, dtype=np.float64), cum[-1])
        closed = np.vstack([self.points, self.points[:1]])
        return np.stack([np.interp(s, cum, closed[:, j]) for j in range(3)], axis=-1)

    def ray_hit(self, angle_deg: float) -> float:
        """Arc coordinate where the ray from the centroid at a clinical angle leaves the cut.

        ``angle_deg`` is measured from the anterior direction (+y) towards the patient's
        right (+x): 0 anterior midline, 90 right, 180 posterior, 270 left. When the ray
        meets the loop several times (a non-star-shaped cut) the outermost hit is used.
        """
        c = _centroid_xy(self.points)
        th = np.deg2rad(angle_deg)
        d = np.array([np.sin(th), np.cos(th)])
        a = self.points[:, :2]
        e = np.roll(a, -1, axis=0) - a
        den = d[0] * e[:, 1] - d[1] * e[:, 0]
        w = a - c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den  # distance along the ray
            u = (w[:, 0] * d[1] - w[:, 1] * d[0]) / den  # position on the segment
        ok = (den != 0) & (u >= 0) & (u < 1) & (t > 0)
        if not ok.any():
            raise ElectrodeError(
                f"the ray at {angle_deg:g} deg from the centroid misses the cut at "
                f"z = {self.z * 1000:.1f} mm; the cross-section is degenerate"
            )
        i = np.flatnonzero(ok)[np.argmax(t[ok])]
        return float(self.cumulative[i] + u[i] * np.linalg.norm(e[i]))


def perimeter_at(
    points: np.ndarray, faces: np.ndarray, z: float, direction: str = "right"
) -> Perimeter:
    """The single closed cut of a surface by the plane ``z``.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
    z : float
        Plane height in metres.
    direction : {"right", "left"}
        Numbering direction seen from the front: from the anterior midline towards the
        patient's right (clinical convention, the default) or left.

    Returns
    -------
    Perimeter

    Raises
    ------
    ElectrodeError
        If the plane misses the surface or cuts it into several loops.
    """
    if direction not in DIRECTIONS:
        raise ElectrodeError(f"direction must be 'right' or 'left', got {direction!r}")
    zmin, zmax = float(points[:, 2].min()), float(points[:, 2].max())
    loops = plane_loops(points, faces, z)
    if not loops:
        raise ElectrodeError(
            f"ring plane z = {z * 1000:.1f} mm is outside the body: the surface spans "
            f"z = {zmin * 1000:.1f} .. {zmax * 1000:.1f} mm; choose a height inside it"
        )
    if len(loops) > 1:
        lens = ", ".join(f"{_length(lp) * 1000:.0f}" for lp in loops[:6])
        raise ElectrodeError(
            f"ring plane z = {z * 1000:.1f} mm cuts the surface into {len(loops)} separate "
            f"loops (perimeters {lens} mm), e.g. through the arms or a fold; a ring needs "
            "one closed perimeter: move the ring or remove the extra parts from the surface"
        )
    loop = loops[0]
    area = _signed_area_xy(loop)
    # Clockwise seen from the head (negative area) runs anterior -> patient's right.
    if (area > 0) == (direction == "right"):
        loop = loop[::-1]
    return Perimeter(points=loop, z=float(z), direction=direction)


def ring_centres(
    perimeter: Perimeter,
    n_elec: int,
    start_angle_deg: float = 0.0,
    fractions: np.ndarray | None = None,
    smoothing: float = 0.0,
) -> np.ndarray:
    """Electrode centres at equal arc length around a perimeter.

    A periodic cubic spline is fitted through the cut points (chord-length parameter);
    centre ``j`` sits at arc length ``s0 + f_j L`` on the spline, where ``s0`` is where the
    ray at ``start_angle_deg`` leaves it and ``f_j = j / n_elec`` unless ``fractions`` are
    given; each centre is then snapped onto the cut polyline, i.e. onto the surface.

    Parameters
    ----------
    perimeter : Perimeter
    n_elec : int
        Number of centres.
    start_angle_deg : float
        Clinical angle of centre 0 (0 anterior midline, 90 patient's right).
    fractions : ndarray of shape (n_elec,), optional
        Arc fractions (0..1) in the perimeter's direction; default ``arange(n) / n``.
    smoothing : float
        ``splprep`` smoothing per point in m^2 (0: interpolate the cut points).

    Returns
    -------
    ndarray of shape (n_elec, 3)
        Centres on the surface, metres.

    Examples
    --------
    >>> th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    >>> loop = np.stack([0.1 * np.sin(th), 0.1 * np.cos(th), np.zeros_like(th)], 1)
    >>> c = ring_centres(Perimeter(loop, 0.0), 4)
    >>> np.round(c[:, :2] * 10, 3) + 0.0
    array([[ 0.,  1.],
           [ 1.,  0.],
           [ 0., -1.],
           [-1.,  0.]])
    """
    loop = perimeter.points
    closed = np.vstack([loop, loop[:1]])
    chord = np.linalg.norm(np.diff(closed[:, :2], axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(chord)])
    u /= u[-1]
    m = loop.shape[0]
    tck, _ = splprep([closed[:, 0], closed[:, 1]], u=u, s=smoothing * m, per=1, k=3, quiet=2)
    ud = np.linspace(0.0, 1.0, max(4000, 16 * m) + 1)
    xs, ys = splev(ud, tck)
    dense = np.stack([xs, ys, np.full_like(xs, perimeter.z)], axis=1)
    spl = Perimeter(dense[:-1], perimeter.z, perimeter.direction)
    s0 = spl.ray_hit(start_angle_deg)
    if fractions is None:
        fractions = np.arange(n_elec) / n_elec
    targets = s0 + np.asarray(fractions, dtype=np.float64) * spl.length
    on_spline = spl.at(targets)
    centres = perimeter.snap(on_spline)
    log.debug(
        "ring z=%.1f mm: perimeter %.1f mm (spline %.1f mm), %d centres",
        perimeter.z * 1000,
        perimeter.length * 1000,
        spl.length * 1000,
        n_elec,
    )
    return centres
