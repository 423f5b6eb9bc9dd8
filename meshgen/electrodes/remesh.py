"""Re-triangulate an electrode's patch in its chart and lift the result onto the skin.

Points: the patch boundary (kept), the outline polygon, the electrode interior and a
graded annulus (plus the centres of electrodes still to come, kept as vertices). After
the conforming Delaunay triangulation, poor triangles outside the electrode are refined
and the annulus smoothed; poor triangles left on the patch boundary ask for a larger
patch. New points are lifted by Phong tessellation of the patch (vertex normals), i.e.
onto a smooth surface through the patch vertices rather than onto its flat facets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from meshgen.electrodes.cdt import (
    UnsplittableSegments,
    conforming_delaunay,
    refinement_points,
    smooth_points,
)
from meshgen.electrodes.patch import (
    Patch,
    chart,
    inside_convex,
    segment_distance,
    shape_params,
)
from meshgen.electrodes.placement import ElectrodeSite
from meshgen.electrodes.tri2d import (
    offset_rings,
    shape_interior,
    shape_outline,
    signed_distance,
    triangle_min_angles,
)
from meshgen.errors import ElectrodeError

__all__ = ["RemeshSizes", "remesh_patch"]

#: Triangles outside the electrode with a smaller angle (degrees) get refined.
MIN_ANGLE = 28.0
REFINE_ROUNDS = 6
#: Triangles on the patch boundary still below this angle make the patch grow there.
GROW_ANGLE = 20.0
#: Phong tessellation weight for lifting new points (0: onto the flat facets).
PHONG_ALPHA = 0.75


def _raise_for_bad_boundary_triangles(
    xy: np.ndarray, tri: np.ndarray, sg: Any, n_bdy_seg: int, no_grow: np.ndarray
) -> None:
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


def _in_domain(xy: np.ndarray, tri: np.ndarray, patch: Patch) -> np.ndarray:
    """The triangles whose centroid lies in the patch (drops the convex hull's extras)."""
    where, _ = patch.grid.locate(xy[tri].mean(axis=1))
    return tri[where >= 0]


@dataclass(frozen=True)
class RemeshSizes:
    """Triangle sizes of a patch's re-triangulation.

    Attributes
    ----------
    edge : float
        Electrode triangle size (m): spacing of the outline and interior points.
    max_edge : float
        Largest triangle of the graded annulus (m).
    growth : float
        Size ratio of successive annulus rings.
    annulus_width : float
        How far (m) beyond the outline the annulus reaches.
    """

    edge: float
    max_edge: float
    growth: float
    annulus_width: float


@dataclass(frozen=True)
class _ChartPoints:
    """The points of a re-triangulation in the chart, stacked in this order: patch
    boundary vertices, outline polygon, electrode interior (its centre first), graded
    annulus, protected centres of electrodes still to come.

    Attributes
    ----------
    xy : ndarray of shape (n, 2)
    outline : ndarray of shape (n_outline, 2)
    bdy_verts : ndarray of int64
        Patch-local vertices on the patch boundary (the first ``n_bdy`` points).
    n_interior, n_ring : int
    prot_xyz : ndarray of shape (n_prot, 3)
        3D positions of the protected centres (the last ``n_prot`` points).
    """

    xy: np.ndarray
    outline: np.ndarray
    bdy_verts: np.ndarray
    n_interior: int
    n_ring: int
    prot_xyz: np.ndarray

    @property
    def n_bdy(self) -> int:
        """Patch boundary vertices."""
        return int(self.bdy_verts.shape[0])

    @property
    def centre(self) -> int:
        """Index of the electrode's centre point (the first interior point)."""
        return self.n_bdy + int(self.outline.shape[0])

    @property
    def i_prot(self) -> np.ndarray:
        """Indices of the protected centres."""
        n_prot = self.prot_xyz.shape[0]
        return self.xy.shape[0] - n_prot + np.arange(n_prot)


@dataclass
class _ChartMesh:
    """A conforming Delaunay triangulation in the chart, grown by refinement.

    Attributes
    ----------
    xy : ndarray of shape (n, 2)
    active : ndarray of bool
        Points used by the triangulation (``conforming_delaunay`` may drop some).
    tri : ndarray of shape (m, 3)
        Triangles inside the patch domain.
    sg : object
        Constraint segments after splitting (``ends``, ``parent``, ``t0``, ``t1``).
    free : ndarray of bool
        Points that smoothing may move.
    annulus : ndarray of bool
        Points of the graded annulus and of the refinement (outside the electrode).
    """

    xy: np.ndarray
    active: np.ndarray
    tri: np.ndarray
    sg: Any
    free: np.ndarray
    annulus: np.ndarray


def remesh_patch(
    patch: Patch,
    points: np.ndarray,
    site: ElectrodeSite,
    scale: float,
    sizes: RemeshSizes,
    pending: Sequence[np.ndarray] | np.ndarray = (),
    *,
    grow_on_bad: bool = True,
) -> dict[str, Any]:
    """Re-triangulate a patch around an electrode outline and lift it onto the skin.

    Parameters
    ----------
    patch : Patch
        The surface patch around the electrode, with its chart.
    points : ndarray of shape (n, 3)
        Surface vertices (m); ``patch.verts`` index them.
    site : ElectrodeSite
        The electrode: shape, number (for messages), chart axes, ring plane.
    scale : float
        Outline scale factor (the imprint scales it until the area is exact).
    sizes : RemeshSizes
        Triangle sizes.
    pending : sequence of ndarray of shape (3,)
        Centres of electrodes still to come; those in the patch stay vertices, exactly
        where they are.
    grow_on_bad : bool
        Raise :class:`UnsplittableSegments` (quality) where a poor triangle sits on a
        plain-skin boundary edge, so that the patch grows there.

    Returns
    -------
    dict
        ``xy``, ``xyz`` (points in the chart and in 3D), ``gid`` (surface vertex of each
        point, -1 for new ones), ``tri``, ``mark`` (electrode triangles), ``area`` and
        ``n_faces`` of the electrode, ``bsplit`` (points on split boundary edges: ids,
        parent edge, parameter), ``outline_error`` (m), ``centre`` (3D), ``scale`` and
        ``used`` (points in a triangle).

    Raises
    ------
    UnsplittableSegments
        A plain-skin boundary edge would need splitting or holds a poor triangle.
    ElectrodeError
        The outline could not be inserted, refinement failed, or the result does not
        cover the patch.
    """
    chart_pts = _chart_points(patch, site, scale, sizes, pending)
    mesh = _triangulate(patch, chart_pts, sizes.edge, site.number)
    # Smooth the annulus points (outside the electrode); the domain and all constraint
    # edges stay as they are, since only free points move and no triangle inverts.
    mesh.xy = smooth_points(mesh.xy, mesh.tri, mesh.annulus & mesh.active)
    if grow_on_bad:
        _raise_for_bad_boundary_triangles(
            mesh.xy, mesh.tri, mesh.sg, patch.bdy.shape[0], patch.bdy_other
        )
    _check_cover(mesh, patch, chart_pts.n_bdy, site.number)
    xyz, gid, bsplit = _lift(mesh, patch, points, chart_pts, site)
    xy, tri, outline = mesh.xy, mesh.tri, chart_pts.outline
    mark = inside_convex(outline, xy[tri].mean(axis=1))
    p3 = xyz[tri]
    area3 = 0.5 * np.linalg.norm(np.cross(p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0]), axis=1)
    return {
        "xy": xy,
        "xyz": xyz,
        "gid": gid,
        "tri": tri,
        "mark": mark,
        "area": float(area3[mark].sum()),
        "n_faces": int(mark.sum()),
        "bsplit": bsplit,
        "outline_error": _outline_error(site, outline),
        "centre": xyz[chart_pts.centre].copy(),
        "scale": scale,
        "used": np.isin(np.arange(xy.shape[0]), tri),
    }


def _chart_points(
    patch: Patch,
    site: ElectrodeSite,
    scale: float,
    sizes: RemeshSizes,
    pending: Sequence[np.ndarray] | np.ndarray,
) -> _ChartPoints:
    """Boundary, outline, interior, annulus and protected points in the patch's chart.

    Annulus points too close to the patch boundary or to a protected centre are dropped.

    Parameters
    ----------
    patch : Patch
    site : ElectrodeSite
    scale : float
        Outline scale factor.
    sizes : RemeshSizes
    pending : sequence of ndarray of shape (3,)
        Centres of electrodes still to come.

    Returns
    -------
    _ChartPoints
    """
    h_e = sizes.edge
    kind, a, b = shape_params(site.shape, scale)
    # Spacing scales with the outline, so point counts (and the electrode's triangulation)
    # do not jump while the area is being matched.
    outline = shape_outline(kind, a, b, h_e * scale)
    interior = shape_interior(kind, a, b, h_e * scale)
    ring, spacing = offset_rings(kind, a, b, h_e, sizes.growth, sizes.max_edge, sizes.annulus_width)
    bdy_verts = np.unique(patch.bdy)
    ba, bb = patch.uv[patch.bdy[:, 0]], patch.uv[patch.bdy[:, 1]]
    seg_len = np.linalg.norm(bb - ba, axis=1)
    if ring.shape[0]:
        inside, _ = patch.grid.locate(ring)
        ring, spacing = ring[inside >= 0], spacing[inside >= 0]
    if ring.shape[0]:
        dist, j = segment_distance(ring, ba, bb)
        ok = (dist >= 0.55 * spacing) & (dist >= 0.4 * seg_len[j])
        ring, spacing = ring[ok], spacing[ok]
    # Centres of electrodes still to come stay vertices (at their exact position), so a
    # patch never moves them off the surface or out of their ring plane.
    prot_xyz = np.zeros((0, 3))
    prot = np.zeros((0, 2))
    if len(pending):
        pend = np.asarray(pending, dtype=np.float64)
        uv = chart(pend, site.centre, site.tangent, site.bitangent)
        where, _ = patch.grid.locate(uv)
        dseg, _ = segment_distance(uv, ba, bb)
        ok = (where >= 0) & (dseg > 0.05 * h_e)
        ok &= signed_distance(kind, a, b, uv) > 0.25 * h_e
        prot, prot_xyz = uv[ok], pend[ok]
        if prot.shape[0] and ring.shape[0]:
            dr = np.linalg.norm(ring[:, None] - prot[None], axis=2).min(axis=1)
            ring = ring[dr >= 0.5 * spacing]
    xy = np.vstack([patch.uv[bdy_verts], outline, interior, ring, prot])
    return _ChartPoints(xy, outline, bdy_verts, interior.shape[0], ring.shape[0], prot_xyz)


def _triangulate(patch: Patch, pts: _ChartPoints, h_e: float, number: int) -> _ChartMesh:
    """Conforming Delaunay triangulation of the chart points, refined outside the electrode.

    Parameters
    ----------
    patch : Patch
    pts : _ChartPoints
    h_e : float
        Electrode triangle size (m): the shortest split a constraint may get is a fifth.
    number : int
        Electrode number, for messages.

    Returns
    -------
    _ChartMesh

    Raises
    ------
    UnsplittableSegments
        A plain-skin boundary edge would need splitting.
    ElectrodeError
        The outline cannot be inserted or the refinement fails.
    """
    xy = pts.xy
    n_b, n_o = pts.n_bdy, pts.outline.shape[0]
    free = np.ones(xy.shape[0], dtype=bool)
    free[: n_b + n_o] = False
    free[pts.centre] = False  # the centre point stays: it becomes the centre vertex
    free[pts.i_prot] = False
    remap = np.full(patch.uv.shape[0], -1, dtype=np.int64)
    remap[pts.bdy_verts] = np.arange(n_b)
    o_ids = n_b + np.arange(n_o)
    segs = np.vstack([remap[patch.bdy], np.stack([o_ids, np.roll(o_ids, -1)], 1)])
    # Only boundary edges next to another electrode may be split (that electrode's
    # triangle is bisected: same area, same marker); others make the patch grow.
    splittable = np.concatenate([patch.bdy_other, np.ones(n_o, dtype=bool)])
    try:
        xy, active, tri, sg = conforming_delaunay(
            xy, segs, free, splittable=splittable, min_length=0.2 * h_e
        )
    except UnsplittableSegments:
        raise
    except RuntimeError:
        raise ElectrodeError(
            f"electrode {number}: could not insert its outline into the surface mesh; try a "
            "different --electrode-mesh-size"
        ) from None
    free = np.concatenate([free, np.zeros(xy.shape[0] - free.size, dtype=bool)])
    annulus = np.zeros(xy.shape[0], dtype=bool)
    start = pts.centre + pts.n_interior
    annulus[start : start + pts.n_ring] = True
    mesh = _ChartMesh(xy, active, _in_domain(xy, tri, patch), sg, free, annulus)
    _refine_outside(mesh, patch, pts.outline, splittable, h_e, number)
    return mesh


def _refine_outside(
    mesh: _ChartMesh,
    patch: Patch,
    outline: np.ndarray,
    splittable: np.ndarray,
    h_e: float,
    number: int,
) -> None:
    """Delaunay refinement of the poor triangles outside the electrode, in place.

    Parameters
    ----------
    mesh : _ChartMesh
        Updated in place.
    patch : Patch
    outline : ndarray of shape (n_outline, 2)
        The electrode's outline: no point is inserted inside it.
    splittable : ndarray of bool
        Per original constraint segment: whether it may be split.
    h_e : float
        Electrode triangle size (m).
    number : int
        Electrode number, for messages.
    """
    for _ in range(REFINE_ROUNDS):
        cand = refinement_points(mesh.xy, mesh.tri, mesh.sg, MIN_ANGLE)
        if cand.shape[0]:
            where, _ = patch.grid.locate(cand)
            cand = cand[(where >= 0) & ~inside_convex(outline, cand)]
        if cand.shape[0] == 0:
            break
        m = cand.shape[0]
        xy = np.vstack([mesh.xy, cand])
        free = np.concatenate([mesh.free, np.ones(m, dtype=bool)])
        annulus = np.concatenate([mesh.annulus, np.ones(m, dtype=bool)])
        active = np.concatenate([mesh.active, np.ones(m, dtype=bool)])
        try:
            xy, active, tri, sg = conforming_delaunay(
                xy, mesh.sg, free, active=active, splittable=splittable, min_length=0.2 * h_e
            )
        except UnsplittableSegments:
            raise
        except RuntimeError:
            raise ElectrodeError(f"electrode {number}: mesh refinement around it failed") from None
        # points made by segment splits are constrained, not annulus
        grown = xy.shape[0] - annulus.shape[0]
        mesh.free = np.concatenate([free, np.zeros(grown, dtype=bool)])
        mesh.annulus = np.concatenate([annulus, np.zeros(grown, dtype=bool)])
        mesh.xy, mesh.active, mesh.sg = xy, active, sg
        mesh.tri = _in_domain(xy, tri, patch)


def _check_cover(mesh: _ChartMesh, patch: Patch, n_bdy: int, number: int) -> None:
    """Raise unless the triangles cover the patch exactly and use every boundary vertex.

    Parameters
    ----------
    mesh : _ChartMesh
    patch : Patch
    n_bdy : int
        Patch boundary vertices (the first points).
    number : int
        Electrode number, for messages.

    Raises
    ------
    ElectrodeError
        The chart area differs from the patch's by more than 1e-8 (relative), or a
        boundary vertex is unused.
    """
    p = mesh.xy[mesh.tri]
    a2 = 0.5 * (
        (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
        - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    )
    if abs(a2.sum() / patch.area2 - 1.0) > 1e-8 or not np.all(np.isin(np.arange(n_bdy), mesh.tri)):
        raise ElectrodeError(
            f"electrode {number}: re-meshing did not cover the surface patch (covered "
            f"{a2.sum() / patch.area2:.6f}); the surface is too irregular here"
        )


def _boundary_splits(sg: Any, n_bdy: int, n_bdy_seg: int) -> tuple[np.ndarray, ...]:
    """New points on split patch-boundary edges: ids, parent edge and edge parameter.

    Parameters
    ----------
    sg : object
        Constraint segments (``ends``, ``parent``, ``t0``, ``t1``).
    n_bdy : int
        Patch boundary vertices (the first points; not new).
    n_bdy_seg : int
        Patch boundary edges (the first parent segments).

    Returns
    -------
    ids, parent, t : ndarray
        Each new point once.
    """
    pts, par, ts = [], [], []
    sb = sg.parent < n_bdy_seg
    for end, tt in ((0, sg.t0), (1, sg.t1)):
        ids = sg.ends[sb, end]
        m = ids >= n_bdy
        pts.append(ids[m])
        par.append(sg.parent[sb][m])
        ts.append(tt[sb][m])
    bp = np.concatenate(pts)
    bpar = np.concatenate(par)
    bt = np.concatenate(ts)
    bp, first = np.unique(bp, return_index=True)
    return bp, bpar[first], bt[first]


def _lift(
    mesh: _ChartMesh, patch: Patch, points: np.ndarray, pts: _ChartPoints, site: ElectrodeSite
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """3D positions of the chart points.

    Boundary vertices are the patch's; boundary-edge splits are linear interpolations of
    their edge; protected centres keep their position; every other point is lifted
    through the chart onto the smooth (Phong) patch.

    Parameters
    ----------
    mesh : _ChartMesh
    patch : Patch
    points : ndarray of shape (n, 3)
        Surface vertices.
    pts : _ChartPoints
    site : ElectrodeSite

    Returns
    -------
    xyz : ndarray of shape (n_points, 3)
    gid : ndarray of int64
        Surface vertex of each point, -1 for new points.
    bsplit : tuple of ndarray
        As :func:`_boundary_splits` returns.

    Raises
    ------
    ElectrodeError
        A new point lies outside the patch.
    """
    xy, n_b, i_prot = mesh.xy, pts.n_bdy, pts.i_prot
    xyz = np.zeros((xy.shape[0], 3))
    gid = np.full(xy.shape[0], -1, dtype=np.int64)
    gid[:n_b] = patch.verts[pts.bdy_verts]
    xyz[:n_b] = points[gid[:n_b]]
    bp, bpar, bt = _boundary_splits(mesh.sg, n_b, patch.bdy.shape[0])
    if bp.size:
        e = patch.verts[patch.bdy[bpar]]
        xyz[bp] = points[e[:, 0]] + bt[:, None] * (points[e[:, 1]] - points[e[:, 0]])
    lift = np.ones(xy.shape[0], dtype=bool)
    lift[:n_b] = False
    lift[bp] = False
    lift[i_prot] = False
    xyz[i_prot] = pts.prot_xyz
    lift &= mesh.active
    li = np.flatnonzero(lift)
    tl, bary = patch.grid.locate(xy[li])
    if np.any(tl < 0):
        raise ElectrodeError(f"electrode {site.number}: a new mesh point fell outside the patch")
    corner = points[patch.verts[patch.loc[tl]]]
    lin = np.einsum("qk,qkd->qd", bary, corner)
    if PHONG_ALPHA:
        # Phong tessellation: the point on the smooth patch through the triangle's
        # vertices with their normals, not on the flat facet.
        nv = patch.vnormals[patch.loc[tl]]
        h = np.einsum("qkd,qkd->qk", lin[:, None, :] - corner, nv)
        lin = lin - PHONG_ALPHA * np.einsum("qk,qk,qkd->qd", bary, h, nv)
    xyz[li] = lin
    if site.plane_z is not None:  # a ring electrode's centre stays in its ring plane
        xyz[pts.centre, 2] = site.plane_z
    return xyz, gid, (bp, bpar, bt)


def _outline_error(site: ElectrodeSite, outline: np.ndarray) -> float:
    """Largest distance (m) of the outline's vertices and edge midpoints from the
    requested (unscaled) shape."""
    ke, a0, b0 = shape_params(site.shape, 1.0)
    mids = 0.5 * (outline + np.roll(outline, -1, axis=0))
    return float(np.abs(signed_distance(ke, a0, b0, np.vstack([outline, mids]))).max())
