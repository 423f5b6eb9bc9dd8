"""Imprint electrodes into a closed triangle surface as sets of whole triangles.

For each electrode (one after the other) the unmarked triangles within a radius of its
centre form a patch. The patch is mapped to a 2D chart around the centre: a vertex ``x``
goes to ``u = P(x - c) |x - c| / |P(x - c)|`` with ``P`` the projection on the tangent
plane, so chart distance from the origin equals the 3D chord distance (a circular
electrode is the part of the skin inside a ball about its centre, as in the paper). The
patch is re-triangulated in the chart: the electrode outline is inserted as a polygon, the
electrode and a graded annulus around it are filled with well-spaced points, a conforming
Delaunay triangulation keeps every patch-boundary edge (so the rest of the surface is
untouched, apart from bisections of a neighbour triangle when a boundary edge had to be
split), and the new points are lifted back onto the original piecewise-linear surface.
The outline is then scaled so that the electrode's area on the surface equals the
requested area (``pi r^2`` or ``w h``) to ``area_tol``; every electrode triangle is whole
and lies inside the outline.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from meshgen.electrodes.geometry import closest_point_on_surface, face_normals, unique_edges
from meshgen.electrodes.layout import ElectrodeShape
from meshgen.electrodes.placement import ElectrodeSite
from meshgen.electrodes.tri2d import (
    UnsplittableSegments,
    conforming_delaunay,
    locate,
    offset_rings,
    refinement_points,
    shape_interior,
    shape_outline,
    signed_distance,
    smooth_points,
    triangle_min_angles,
)
from meshgen.errors import ElectrodeError
from meshgen.types import TriSurface

__all__ = ["ElectrodeInfo", "imprint_electrodes", "local_edge_length"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ElectrodeInfo:
    """One imprinted electrode.

    Parameters
    ----------
    number, ring : int
        Electrode number (1-based, the surface marker) and ring (0: explicit).
    centre : ndarray of shape (3,)
        Centre (a vertex of the surface), metres.
    normal, tangent : ndarray of shape (3,)
        Local frame (see :class:`~meshgen.electrodes.placement.ElectrodeSite`).
    shape : ElectrodeShape
    z_contact : float
        Contact impedance, ohm m^2.
    area : float
        Area of the electrode's triangles, m^2.
    n_faces : int
        Number of triangles.
    outline_error : float
        Largest distance of the outline's vertices and edge midpoints from the requested
        shape's outline, measured in the chart (chord distances), metres.
    arc_fraction, start_angle_deg, direction, plane_z
        Ring placement (see :class:`~meshgen.electrodes.placement.ElectrodeSite`).
    """

    number: int
    ring: int
    centre: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    shape: ElectrodeShape
    z_contact: float
    area: float
    n_faces: int
    outline_error: float
    arc_fraction: float | None = None
    start_angle_deg: float = 0.0
    direction: str = "right"
    plane_z: float | None = None

    @property
    def requested_area(self) -> float:
        """Area of the requested shape, m^2."""
        return self.shape.area


def _chart(x: np.ndarray, c: np.ndarray, t: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = x - c
    uv = np.stack([d @ t, d @ b], axis=1)
    rho = np.linalg.norm(uv, axis=1)
    chord = np.linalg.norm(d, axis=1)
    scale = np.divide(chord, rho, out=np.ones_like(rho), where=rho > 0)
    return uv * scale[:, None]


def _inside_convex(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    e = np.roll(poly, -1, axis=0) - poly
    w = xy[:, None, :] - poly[None]
    cr = e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0]
    return np.all(cr > 0, axis=1)


def _seg_distance(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to the nearest segment and that segment's index."""
    d = b - a
    ll = np.einsum("kd,kd->k", d, d)
    t = np.clip(np.einsum("pkd,kd->pk", xy[:, None] - a, d) / ll, 0, 1)
    dist = np.linalg.norm(a + t[..., None] * d - xy[:, None], axis=2)
    j = np.argmin(dist, axis=1)
    return dist[np.arange(j.size), j], j


def _shape_params(shape: ElectrodeShape, s: float) -> tuple[str, float, float]:
    if shape.kind == "circle":
        return "circle", shape.radius * s, 0.0
    return "rect", 0.5 * shape.width * s, 0.5 * shape.height * s


class _Patch:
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
        uv = _chart(pts[verts], c, t, b)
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
        # Vertex normals (area-weighted over all faces at each vertex) for Phong lifting.
        touch = np.flatnonzero(np.isin(faces, self.verts).any(axis=1))
        fn, fa = face_normals(pts, faces[touch])
        acc = np.zeros((pts.shape[0], 3))
        for j in range(3):  # the three corners of every touching face
            np.add.at(acc, faces[touch, j], fn * fa[:, None])
        vn = acc[self.verts]
        self.vnormals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
        self.area2 = float(area2[keep].sum())
        # Boundary half-edges (directed as in the patch faces).
        half = np.stack([self.loc, np.roll(self.loc, -1, axis=1)], axis=2).reshape(-1, 2)
        key = np.sort(half, axis=1)
        _, inv3, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        self.bdy = half[cnt[inv3.ravel()] == 1]  # local vertex ids
        in_patch = np.zeros(faces.shape[0], dtype=bool)
        in_patch[self.faces_idx] = True
        self.bdy_nb, _ = _outside_neighbours(
            faces, in_patch, self.verts[self.bdy[:, 0]], self.verts[self.bdy[:, 1]]
        )
        # Boundary edges that may be split (bisecting the triangle beyond): next to another
        # electrode (same area and marker afterwards) or to a steep face the patch cannot
        # grow into.
        self.bdy_other = (markers[self.bdy_nb] > 0) | self.rejected[self.bdy_nb]


def _outside_neighbours(faces: np.ndarray, skip: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Index of the face holding directed edge ``b -> a`` (the far side of ``a -> b``)."""
    n = int(faces.max()) + 1
    # Candidates: faces outside ``skip`` holding one of the edge end points.
    near = np.isin(faces, np.concatenate([a, b])).any(axis=1)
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


def _imprint_one(
    pts, faces, markers, site: ElectrodeSite, h_s, mesh_size, growth, area_tol, others, pending
):
    shape = site.shape
    k = site.number
    cp, f0a, _ = closest_point_on_surface(pts, faces, site.centre[None])
    c, f0 = cp[0], int(f0a[0])
    if markers[f0] != 0:
        raise ElectrodeError(
            f"electrode {k} overlaps electrode {int(markers[f0])}: its centre lies on it"
        )
    site = _with_centre(site, c)
    R = shape.circumradius
    r_eq = math.sqrt(shape.area / math.pi)
    h_e = float(mesh_size) if mesh_size else min(r_eq / 3.0, h_s)
    h_max = max(h_s, h_e)
    margin = max(2.5 * h_s, 4.0 * h_e)
    kind, a0, b0 = _shape_params(shape, 1.0)
    extra = np.zeros(0, dtype=np.int64)
    for _ in range(4):  # grow the patch while its plain-skin boundary is too close
        patch = _Patch(pts, faces, markers, site, f0, R + margin, others, 2.0 * h_max)
        a_b = patch.uv[patch.bdy[:, 0]]
        b_b = patch.uv[patch.bdy[:, 1]]
        samples = a_b[:, None] + np.linspace(0, 1, 5)[None, :, None] * (b_b - a_b)[:, None]
        sd = signed_distance(kind, a0 * 1.01, b0 * 1.01, samples.reshape(-1, 2))
        sd = sd.reshape(-1, 5).min(axis=1)
        nb = patch.bdy_nb
        other = (markers[nb] > 0) | patch.ceded[nb] | patch.rejected[nb]
        # Beside another electrode the outlines only must not touch (placement has checked
        # the gap); plain skin must leave room for a graded ring of triangles.
        if np.any(sd[other] <= 0.02 * h_e):
            f = nb[other][np.argmin(sd[other])]
            if markers[f] > 0 or patch.ceded[f]:
                j = int(markers[f]) or "placed before it"
                raise ElectrodeError(
                    f"electrode {k} overlaps or touches electrode {j}: use smaller electrodes "
                    "or move them apart"
                )
            raise ElectrodeError(
                f"electrode {k} at {np.round(c * 1000, 1).tolist()} mm: the surface folds "
                "(turns by more than ~75 degrees) inside the electrode, e.g. at a cut edge of "
                "the scan; move it or use a smaller electrode"
            )
        if not np.any(sd[~other] < max(h_e, 0.5 * h_s)):
            break
        margin *= 1.5
    else:
        raise ElectrodeError(
            f"electrode {k}: the surface around {np.round(c * 1000, 1).tolist()} mm is too "
            "folded or irregular to hold the electrode; smooth the surface or use a smaller "
            "electrode"
        )
    s = 1.0
    target = shape.area
    n_grow = n_scale = n_qgrow = 0
    res = None
    while n_scale < 8:  # scale the outline until the area on the surface is exact
        try:
            res = _remesh(
                patch,
                pts,
                shape,
                s,
                h_e,
                h_max,
                growth,
                margin + h_max,
                site,
                k,
                pending,
                grow_on_bad=n_qgrow < 6,
            )
        except UnsplittableSegments as exc:
            # A plain-skin boundary edge would need splitting (bisecting its outer
            # triangle), or holds a poor triangle: take that outer triangle into the patch
            # and try again.
            grow = np.setdiff1d(patch.bdy_nb[exc.parents], patch.faces_idx)
            if exc.quality:
                n_qgrow = n_qgrow + 1 if grow.size else 6
                if grow.size:
                    extra = np.union1d(extra, grow)
                    patch = _Patch(
                        pts, faces, markers, site, f0, R + margin, others, 2.0 * h_max, extra
                    )
                continue
            n_grow += 1
            if n_grow > 12 or grow.size == 0:
                raise ElectrodeError(
                    f"electrode {k} at {np.round(c * 1000, 1).tolist()} mm: the surface there "
                    "is too curved or folded to hold it (e.g. close to a cut edge of the "
                    "scan); move it, use a smaller electrode, or smooth the surface"
                ) from None
            extra = np.union1d(extra, grow)
            n_before = patch.faces_idx.size
            patch = _Patch(pts, faces, markers, site, f0, R + margin, others, 2.0 * h_max, extra)
            if patch.faces_idx.size <= n_before:  # the new faces were rejected (folded)
                n_grow = 13
            continue
        n_scale += 1
        err = res["area"] / target - 1.0
        if abs(err) <= area_tol:
            break
        s *= math.sqrt(target / res["area"])
    else:
        log.warning(
            "electrode %d: area %.4g m^2 is %.3f%% off after 8 scalings", k, res["area"], 100 * err
        )
    return _commit(pts, faces, markers, patch, res, site)


def _with_centre(site: ElectrodeSite, c: np.ndarray) -> ElectrodeSite:
    from dataclasses import replace

    return replace(site, centre=c)


#: Triangles outside the electrode with a smaller angle (degrees) get refined.
MIN_ANGLE = 28.0
REFINE_ROUNDS = 6
#: Triangles on the patch boundary still below this angle make the patch grow there.
GROW_ANGLE = 20.0
#: Phong tessellation weight for lifting new points (0: onto the flat facets).
PHONG_ALPHA = 0.75


def _raise_for_bad_boundary_triangles(xy, tri, sg, n_bdy_seg, no_grow):
    """Ask for a larger patch where a poor triangle sits on a plain-skin boundary edge."""
    bad = tri[triangle_min_angles(xy, tri) < GROW_ANGLE]
    if bad.size == 0:
        return
    n = xy.shape[0]
    e = np.sort(np.concatenate([bad[:, [0, 1]], bad[:, [1, 2]], bad[:, [2, 0]]]), axis=1)
    seg = np.sort(sg.ends, axis=1)
    on = np.isin(seg[:, 0] * n + seg[:, 1], e[:, 0] * n + e[:, 1])
    par = sg.parent[on & (sg.parent < n_bdy_seg)]
    par = par[~no_grow[par]]
    if par.size:
        raise UnsplittableSegments(np.unique(par), quality=True)


def _in_domain(xy: np.ndarray, tri: np.ndarray, patch: _Patch) -> np.ndarray:
    where, _ = locate(xy[tri].mean(axis=1), patch.tri_xy)
    return tri[where >= 0]


def _remesh(
    patch: _Patch, pts, shape, s, h_e, h_max, growth, d_max, site, k, pending=(), grow_on_bad=True
):
    kind, a, b = _shape_params(shape, s)
    # Spacing scales with the outline, so point counts (and the electrode's triangulation)
    # do not jump while the area is being matched.
    outline = shape_outline(kind, a, b, h_e * s)
    interior = shape_interior(kind, a, b, h_e * s)
    ring, spacing = offset_rings(kind, a, b, h_e, growth, h_max, d_max)
    bdy_verts = np.unique(patch.bdy)
    B = patch.uv[bdy_verts]
    ba, bb = patch.uv[patch.bdy[:, 0]], patch.uv[patch.bdy[:, 1]]
    seg_len = np.linalg.norm(bb - ba, axis=1)
    if ring.shape[0]:
        inside, _ = locate(ring, patch.tri_xy)
        ring, spacing = ring[inside >= 0], spacing[inside >= 0]
    if ring.shape[0]:
        dist, j = _seg_distance(ring, ba, bb)
        ok = (dist >= 0.55 * spacing) & (dist >= 0.4 * seg_len[j])
        ring, spacing = ring[ok], spacing[ok]
    # Centres of electrodes still to come stay vertices (at their exact position), so a
    # patch never moves them off the surface or out of their ring plane.
    prot_xyz = np.zeros((0, 3))
    prot = np.zeros((0, 2))
    if len(pending):
        pend = np.asarray(pending, dtype=np.float64)
        uv = _chart(pend, site.centre, site.tangent, site.bitangent)
        where, _ = locate(uv, patch.tri_xy)
        dseg, _ = _seg_distance(uv, ba, bb)
        ok = (where >= 0) & (dseg > 0.05 * h_e)
        ok &= signed_distance(kind, a, b, uv) > 0.25 * h_e
        prot, prot_xyz = uv[ok], pend[ok]
        if prot.shape[0] and ring.shape[0]:
            dr = np.linalg.norm(ring[:, None] - prot[None], axis=2).min(axis=1)
            ring = ring[dr >= 0.5 * spacing]
    nB, nO, nI = B.shape[0], outline.shape[0], interior.shape[0]
    xy = np.vstack([B, outline, interior, ring, prot])
    free = np.ones(xy.shape[0], dtype=bool)
    free[: nB + nO] = False
    free[nB + nO] = False  # the centre point stays: it becomes the centre vertex
    n_prot = prot.shape[0]
    i_prot = xy.shape[0] - n_prot + np.arange(n_prot)
    free[i_prot] = False
    remap = np.full(patch.uv.shape[0], -1, dtype=np.int64)
    remap[bdy_verts] = np.arange(nB)
    o_ids = nB + np.arange(nO)
    segs = np.vstack([remap[patch.bdy], np.stack([o_ids, np.roll(o_ids, -1)], 1)])
    n_bdy_seg = patch.bdy.shape[0]
    # Only boundary edges next to another electrode may be split (that electrode's
    # triangle is bisected: same area, same marker); others make the patch grow.
    splittable = np.concatenate([patch.bdy_other, np.ones(nO, dtype=bool)])
    try:
        xy, active, tri, sg = conforming_delaunay(
            xy, segs, free, splittable=splittable, min_length=0.2 * h_e
        )
    except UnsplittableSegments:
        raise
    except RuntimeError:
        raise ElectrodeError(
            f"electrode {k}: could not insert its outline into the surface mesh; try a "
            "different --electrode-mesh-size"
        ) from None
    free = np.concatenate([free, np.zeros(xy.shape[0] - free.size, dtype=bool)])
    tri = _in_domain(xy, tri, patch)
    annulus = np.zeros(xy.shape[0], dtype=bool)
    annulus[nB + nO + nI : nB + nO + nI + ring.shape[0]] = True
    for _ in range(REFINE_ROUNDS):  # Delaunay refinement outside the electrode
        cand = refinement_points(xy, tri, sg, MIN_ANGLE)
        if cand.shape[0]:
            where, _ = locate(cand, patch.tri_xy)
            cand = cand[(where >= 0) & ~_inside_convex(outline, cand)]
        if cand.shape[0] == 0:
            break
        m = cand.shape[0]
        xy = np.vstack([xy, cand])
        free = np.concatenate([free, np.ones(m, dtype=bool)])
        annulus = np.concatenate([annulus, np.ones(m, dtype=bool)])
        active = np.concatenate([active, np.ones(m, dtype=bool)])
        try:
            xy, active, tri, sg = conforming_delaunay(
                xy, sg, free, active=active, splittable=splittable, min_length=0.2 * h_e
            )
        except UnsplittableSegments:
            raise
        except RuntimeError:
            raise ElectrodeError(f"electrode {k}: mesh refinement around it failed") from None
        grown = xy.shape[0] - annulus.shape[0]
        free = np.concatenate([free, np.zeros(grown, dtype=bool)])
        annulus = np.concatenate([annulus, np.zeros(grown, dtype=bool)])
        tri = _in_domain(xy, tri, patch)
    # Smooth the annulus points (outside the electrode); the domain and all constraint
    # edges stay as they are, since only free points move and no triangle inverts.
    xy = smooth_points(xy, tri, annulus & active)
    if grow_on_bad:
        _raise_for_bad_boundary_triangles(xy, tri, sg, n_bdy_seg, patch.bdy_other)
    p = xy[tri]
    a2 = 0.5 * (
        (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
        - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    )
    if abs(a2.sum() / patch.area2 - 1.0) > 1e-8 or not np.all(np.isin(np.arange(nB), tri)):
        raise ElectrodeError(
            f"electrode {k}: re-meshing did not cover the surface patch (covered "
            f"{a2.sum() / patch.area2:.6f}); the surface is too irregular here"
        )
    # 3D positions: boundary vertices are the patch's; boundary-edge splits are linear
    # interpolations of their edge; every other point is lifted through the chart.
    xyz = np.zeros((xy.shape[0], 3))
    gid = np.full(xy.shape[0], -1, dtype=np.int64)
    gid[:nB] = patch.verts[bdy_verts]
    xyz[:nB] = pts[gid[:nB]]
    bsplit_pts, bsplit_par, bsplit_t = [], [], []
    sb = sg.parent < n_bdy_seg
    for end, tt in ((0, sg.t0), (1, sg.t1)):
        ids = sg.ends[sb, end]
        m = ids >= nB
        bsplit_pts.append(ids[m])
        bsplit_par.append(sg.parent[sb][m])
        bsplit_t.append(tt[sb][m])
    bp = np.concatenate(bsplit_pts)
    bpar = np.concatenate(bsplit_par)
    bt = np.concatenate(bsplit_t)
    bp, first = np.unique(bp, return_index=True)
    bpar, bt = bpar[first], bt[first]
    if bp.size:
        e = patch.verts[patch.bdy[bpar]]
        xyz[bp] = pts[e[:, 0]] + bt[:, None] * (pts[e[:, 1]] - pts[e[:, 0]])
    lift = np.ones(xy.shape[0], dtype=bool)
    lift[:nB] = False
    lift[bp] = False
    lift[i_prot] = False
    xyz[i_prot] = prot_xyz
    lift &= active
    li = np.flatnonzero(lift)
    tl, bary = locate(xy[li], patch.tri_xy)
    if np.any(tl < 0):
        raise ElectrodeError(f"electrode {k}: a new mesh point fell outside the patch")
    corner = pts[patch.verts[patch.loc[tl]]]
    lin = np.einsum("qk,qkd->qd", bary, corner)
    if PHONG_ALPHA:
        # Phong tessellation: the point on the smooth patch through the triangle's
        # vertices with their normals, not on the flat facet.
        nv = patch.vnormals[patch.loc[tl]]
        h = np.einsum("qkd,qkd->qk", lin[:, None, :] - corner, nv)
        lin = lin - PHONG_ALPHA * np.einsum("qk,qk,qkd->qd", bary, h, nv)
    xyz[li] = lin
    if site.plane_z is not None:  # a ring electrode's centre stays in its ring plane
        xyz[nB + nO, 2] = site.plane_z
    mark = _inside_convex(outline, xy[tri].mean(axis=1))
    p3 = xyz[tri]
    area3 = 0.5 * np.linalg.norm(np.cross(p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0]), axis=1)
    # Outline fidelity against the requested (unscaled) shape.
    ke, a0, b0 = _shape_params(shape, 1.0)
    mids = 0.5 * (outline + np.roll(outline, -1, axis=0))
    oerr = float(np.abs(signed_distance(ke, a0, b0, np.vstack([outline, mids]))).max())
    return {
        "xy": xy,
        "xyz": xyz,
        "gid": gid,
        "tri": tri,
        "mark": mark,
        "area": float(area3[mark].sum()),
        "n_faces": int(mark.sum()),
        "bsplit": (bp, bpar, bt),
        "outline_error": oerr,
        "centre": xyz[nB + nO].copy(),
        "scale": s,
        "used": np.isin(np.arange(xy.shape[0]), tri),
    }


def _commit(pts, faces, markers, patch: _Patch, res, site: ElectrodeSite):
    k = site.number
    xyz, gid, tri = res["xyz"], res["gid"].copy(), res["tri"]
    new = np.flatnonzero((gid < 0) & res["used"])
    gid[new] = pts.shape[0] + np.arange(new.size)
    pts = np.vstack([pts, xyz[new]])
    new_faces = [gid[tri]]
    new_marks = [np.where(res["mark"], k, 0)]
    in_patch = np.zeros(faces.shape[0], dtype=bool)
    in_patch[patch.faces_idx] = True
    drop = in_patch.copy()
    bp, bpar, bt = res["bsplit"]
    if bp.size:
        # Bisect the outside neighbours of split boundary edges (geometry unchanged).
        ea = patch.verts[patch.bdy[:, 0]]
        eb = patch.verts[patch.bdy[:, 1]]
        upar = np.unique(bpar)
        nb, slot = _outside_neighbours(faces, in_patch, ea[upar], eb[upar])
        for f in np.unique(nb):  # loop over the few affected neighbour triangles
            corners = faces[f]
            on_edge = []
            for sl in range(3):
                sel = np.flatnonzero(nb == f)
                sel = sel[slot[sel] == sl]
                ids = np.zeros(0, dtype=np.int64)
                if sel.size:
                    m = bpar == upar[sel[0]]
                    # Patch edge runs a -> b = corner[sl+1] -> corner[sl]; reverse t.
                    order = np.argsort(1.0 - bt[m])
                    ids = gid[bp[m]][order]
                on_edge.append(ids)
            n_split_edges = sum(e.size > 0 for e in on_edge)
            poly = []
            for sl in range(3):
                poly.append([corners[sl]])
                poly.append(on_edge[sl])
            poly = np.concatenate(poly).astype(np.int64)
            if n_split_edges == 1:
                sl = next(i for i in range(3) if on_edge[i].size)
                apex = corners[(sl + 2) % 3]
                start = int(np.flatnonzero(poly == apex)[0])
                poly = np.roll(poly, -start)
                sub = np.stack([np.full(poly.size - 2, apex), poly[1:-1], poly[2:]], 1)
            else:
                cid = pts.shape[0]
                pts = np.vstack([pts, pts[corners].mean(axis=0)[None]])
                sub = np.stack([np.full(poly.size, cid), poly, np.roll(poly, -1)], 1)
            new_faces.append(sub)
            new_marks.append(np.full(sub.shape[0], markers[f]))
            drop[f] = True
    faces = np.vstack([faces[~drop], *new_faces])
    markers = np.concatenate([markers[~drop], *new_marks])
    info = ElectrodeInfo(
        number=k,
        ring=site.ring,
        centre=res["centre"],
        normal=site.normal,
        tangent=site.tangent,
        shape=site.shape,
        z_contact=site.z_contact,
        area=res["area"],
        n_faces=res["n_faces"],
        outline_error=res["outline_error"],
        arc_fraction=site.arc_fraction,
        start_angle_deg=site.start_angle_deg,
        direction=site.direction,
        plane_z=site.plane_z,
    )
    return pts, faces, markers, info


def imprint_electrodes(
    surface: TriSurface,
    sites: Sequence[ElectrodeSite],
    mesh_size: float | None = None,
    growth: float = 1.3,
    area_tol: float = 1e-4,
) -> tuple[TriSurface, list[ElectrodeInfo]]:
    """Electrodes as whole, marked triangles of the surface.

    Parameters
    ----------
    surface : TriSurface
        Closed, outward-oriented surface (metres); its markers must be 0 where electrodes
        go.
    sites : sequence of ElectrodeSite
        From :func:`~meshgen.electrodes.placement.place_electrodes` (or
        :func:`~meshgen.electrodes.placement.project_sites` for a second surface).
    mesh_size : float, optional
        Edge length of the electrode triangles, metres. Default: the smaller of a third
        of the electrode's equivalent radius and the local surface edge length.
    growth : float
        Size ratio between successive point rings around the electrode.
    area_tol : float
        Relative tolerance of each electrode's area against the requested shape's area.

    Returns
    -------
    surface : TriSurface
        New surface; electrode ``k``'s triangles carry marker ``k``.
    infos : list of ElectrodeInfo
        In the order of ``sites``.

    Raises
    ------
    ElectrodeError
        Overlapping electrodes, or a surface too irregular around an electrode.
    """
    pts = surface.points.copy()
    faces = surface.faces.copy()
    markers = surface.markers.copy()
    infos = []
    # Surface edge length around each site, from the input surface (imprinted neighbours
    # are finer and would shrink the patch).
    h_s = [local_edge_length(pts, faces, st.centre, st.shape.circumradius) for st in sites]
    done: list[tuple[np.ndarray, float]] = []
    for j, (site, h) in enumerate(zip(sites, h_s, strict=True)):  # one at a time
        pending = [st.centre for st in sites[j + 1 :]]
        pts, faces, markers, info = _imprint_one(
            pts, faces, markers, site, h, mesh_size, growth, area_tol, done, pending
        )
        infos.append(info)
        done.append((info.centre, site.shape.circumradius))
        log.debug(
            "electrode %d: %d faces, area %.2f mm^2 (requested %.2f)",
            info.number,
            info.n_faces,
            info.area * 1e6,
            info.shape.area * 1e6,
        )
    used = np.unique(faces)
    remap = np.full(pts.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    out = TriSurface(pts[used], remap[faces], markers, name=surface.name)
    areas = np.array([i.area for i in infos])
    if areas.size:
        log.info(
            "imprinted %d electrodes: %d -> %d faces; area CV %.2e",
            len(infos),
            surface.faces.shape[0],
            out.faces.shape[0],
            float(areas.std() / areas.mean()) if areas.size > 1 else 0.0,
        )
    return out, infos
