"""The surface patch around an electrode and its 2D chart.

The unmarked triangles within a radius of the centre (leaving earlier electrodes'
neighbourhoods to them, and dropping faces that are folded or too steep as seen from the
electrode) form the patch. A vertex ``x`` maps to ``u = P(x - c) |x - c| / |P(x - c)|``
with ``P`` the projection on the tangent plane, so chart distance from the origin equals
the 3D chord distance.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from meshgen.electrodes.geometry import face_normals, unique_edges
from meshgen.electrodes.layout import ElectrodeShape
from meshgen.electrodes.tri2d import TriangleGrid
from meshgen.errors import ElectrodeError
from meshgen.surface.topology import vertex_sums
from meshgen.types import transform_points
from solver.topology import face_keys

__all__ = [
    "Patch",
    "chart",
    "inside_convex",
    "local_edge_length",
    "outside_neighbours",
    "segment_distance",
    "shape_params",
]


def chart(x: np.ndarray, c: np.ndarray, t: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = x - c
    uv = transform_points(d, np.stack([t, b]))  # not d @ t: the same bits on any CPU
    rho = np.linalg.norm(uv, axis=1)
    chord = np.linalg.norm(d, axis=1)
    scale = np.divide(chord, rho, out=np.ones_like(rho), where=rho > 0)
    return uv * scale[:, None]


def inside_convex(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    e = np.roll(poly, -1, axis=0) - poly
    w = xy[:, None, :] - poly[None]
    cr = e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0]
    return np.all(cr > 0, axis=1)


def segment_distance(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to the nearest segment and that segment's index."""
    d = b - a
    ll = np.einsum("kd,kd->k", d, d)
    t = np.clip(np.einsum("pkd,kd->pk", xy[:, None] - a, d) / ll, 0, 1)
    dist = np.linalg.norm(a + t[..., None] * d - xy[:, None], axis=2)
    j = np.argmin(dist, axis=1)
    return dist[np.arange(j.size), j], j


def shape_params(shape: ElectrodeShape, s: float) -> tuple[str, float, float]:
    if shape.kind == "circle":
        return "circle", shape.radius * s, 0.0
    return "rect", 0.5 * shape.width * s, 0.5 * shape.height * s


class Patch:
    """The unmarked triangles around a centre, their chart and boundary."""

    def __init__(self, pts, faces, markers, site, f0, radius, others, keep_near, extra=()):
        c, t = site.centre, site.tangent
        b = site.bitangent
        dist = np.linalg.norm(pts - c, axis=1)
        cand = np.flatnonzero((dist[faces] <= radius).all(axis=1) & (markers == 0))
        extra = np.asarray(extra, dtype=np.int64)
        # Leave faces in an earlier electrode's (additively weighted) Voronoi cell to it,
        # unless they are close to this outline: its graded ring stays intact.
        self.ceded = np.zeros(faces.shape[0], dtype=bool)
        if len(others) and cand.size:
            oc = np.array([o[0] for o in others])
            orad = np.array([o[1] for o in others])
            x = pts[faces[cand]].mean(axis=1)
            mine = np.linalg.norm(x - c, axis=1) - site.shape.circumradius
            theirs = (np.linalg.norm(x[:, None] - oc[None], axis=2) - orad[None]).min(axis=1)
            cede = (mine > theirs) & (mine > keep_near) & ~np.isin(cand, extra)
            self.ceded[cand[cede]] = True
            cand = cand[~cede]
        cand = np.union1d(cand, extra[markers[extra] == 0])
        if f0 not in cand:
            cand = np.union1d(cand, [f0])
        fc = faces[cand]
        verts, inv = np.unique(fc, return_inverse=True)
        loc = inv.reshape(-1, 3)
        uv = chart(pts[verts], c, t, b)
        p2 = uv[loc]
        area2 = 0.5 * (
            (p2[:, 1, 0] - p2[:, 0, 0]) * (p2[:, 2, 1] - p2[:, 0, 1])
            - (p2[:, 1, 1] - p2[:, 0, 1]) * (p2[:, 2, 0] - p2[:, 0, 0])
        )
        _, area3 = face_normals(pts, fc)
        # Drop folded faces and steep ones (they become holes): near the electrode, steeper
        # than 75 degrees to its normal (the chart would squash them 4x); farther out,
        # where only the graded ring lives, steeper than 87 degrees.
        near_e = dist[fc].min(axis=1) <= site.shape.circumradius + keep_near / 2
        ok = area2 > np.where(near_e, 0.25, 0.05) * area3
        # Keep the edge-connected component holding the centre face.
        _edges, fe = unique_edges(loc)
        use = np.flatnonzero(ok)
        e_of = fe[use].ravel()
        f_of = np.repeat(use, 3)
        order = np.argsort(e_of, kind="stable")
        e_s, f_s = e_of[order], f_of[order]
        pair = np.flatnonzero(e_s[1:] == e_s[:-1])
        g = sp.coo_matrix(
            (np.ones(pair.size), (f_s[pair], f_s[pair + 1])), shape=(cand.size, cand.size)
        )
        _, comp = connected_components(g, directed=False)
        i0 = int(np.flatnonzero(cand == f0)[0])
        if not ok[i0]:
            raise ElectrodeError(
                f"electrode {site.number}: the surface at its centre is folded or "
                "nearly parallel to the electrode normal; smooth the surface"
            )
        keep = ok & (comp == comp[i0])
        self.rejected = np.zeros(faces.shape[0], dtype=bool)
        self.rejected[cand[~ok]] = True  # steep or folded as seen from the electrode
        self.faces_idx = cand[keep]
        loc = loc[keep]
        used, inv2 = np.unique(loc, return_inverse=True)
        self.verts = verts[used]  # global ids of patch vertices
        self.loc = inv2.reshape(-1, 3)
        self.uv = uv[used]
        self.tri_xy = self.uv[self.loc]
        #: The chart triangles binned once: every point location in the patch uses them.
        self.grid = TriangleGrid(self.tri_xy)
        # Vertex normals (area-weighted over all faces at each vertex) for Phong lifting.
        is_vert = np.zeros(pts.shape[0], dtype=bool)
        is_vert[self.verts] = True  # a lookup, not np.isin over every face of the skin
        touch = np.flatnonzero(is_vert[faces].any(axis=1))
        fn, fa = face_normals(pts, faces[touch])
        vn = vertex_sums(faces[touch], fn * fa[:, None], pts.shape[0])[self.verts]
        self.vnormals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        self.area2 = float(area2[keep].sum())
        # Boundary half-edges (directed as in the patch faces).
        half = np.stack([self.loc, np.roll(self.loc, -1, axis=1)], axis=2).reshape(-1, 2)
        key = face_keys(half, used.size)
        _, inv3, cnt = np.unique(key, return_inverse=True, return_counts=True)
        self.bdy = half[cnt[inv3.ravel()] == 1]  # local vertex ids
        in_patch = np.zeros(faces.shape[0], dtype=bool)
        in_patch[self.faces_idx] = True
        self.bdy_nb, _ = outside_neighbours(
            faces, in_patch, self.verts[self.bdy[:, 0]], self.verts[self.bdy[:, 1]]
        )
        # Boundary edges that may be split (bisecting the triangle beyond): next to another
        # electrode (same area and marker afterwards) or to a steep face the patch cannot
        # grow into.
        self.bdy_other = (markers[self.bdy_nb] > 0) | self.rejected[self.bdy_nb]


def outside_neighbours(faces: np.ndarray, skip: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Index of the face holding directed edge ``b -> a`` (the far side of ``a -> b``)."""
    n = int(faces.max()) + 1
    # Candidates: faces outside ``skip`` holding one of the edge end points.
    end = np.zeros(max(n, int(max(a.max(initial=-1), b.max(initial=-1))) + 1), dtype=bool)
    end[a] = True
    end[b] = True
    near = end[faces].any(axis=1)
    f = np.flatnonzero(~skip & near)
    fc = faces[f]
    keys = np.concatenate(
        [fc[:, 0] * n + fc[:, 1], fc[:, 1] * n + fc[:, 2], fc[:, 2] * n + fc[:, 0]]
    )
    owner = np.tile(f, 3)
    slot = np.repeat(np.arange(3), f.size)
    order = np.argsort(keys)
    want = b * n + a
    pos = np.searchsorted(keys[order], want)
    pos = np.minimum(pos, keys.size - 1)
    if np.any(keys[order][pos] != want):
        raise ElectrodeError("the surface is not a closed, consistently oriented manifold")
    return owner[order][pos], slot[order][pos]


def local_edge_length(
    points: np.ndarray, faces: np.ndarray, centre: np.ndarray, radius: float
) -> float:
    """Typical (75th percentile) edge length of the faces within ``radius`` of ``centre``."""
    d = np.linalg.norm(points - centre, axis=1)
    near = faces[(d[faces] <= radius).any(axis=1)]
    if near.size == 0:
        near = faces[np.argmin(d[faces].min(axis=1))][None]
    pe = points[near]
    return float(np.percentile(np.linalg.norm(pe - np.roll(pe, 1, axis=1), axis=2), 75))
