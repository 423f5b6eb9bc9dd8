"""Re-triangulate an electrode's patch in its chart and lift the result onto the skin.

Points: the patch boundary (kept), the outline polygon, the electrode interior and a
graded annulus (plus the centres of electrodes still to come, kept as vertices). After
the conforming Delaunay triangulation, poor triangles outside the electrode are refined
and the annulus smoothed; poor triangles left on the patch boundary ask for a larger
patch. New points are lifted by Phong tessellation of the patch (vertex normals), i.e.
onto a smooth surface through the patch vertices rather than onto its flat facets.
"""

from __future__ import annotations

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
from meshgen.electrodes.tri2d import (
    locate,
    offset_rings,
    shape_interior,
    shape_outline,
    signed_distance,
    triangle_min_angles,
)
from meshgen.errors import ElectrodeError

__all__ = ["remesh_patch"]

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


def _in_domain(xy: np.ndarray, tri: np.ndarray, patch: Patch) -> np.ndarray:
    where, _ = locate(xy[tri].mean(axis=1), patch.tri_xy)
    return tri[where >= 0]


def remesh_patch(
    patch: Patch, pts, shape, s, h_e, h_max, growth, d_max, site, k, pending=(), grow_on_bad=True
):
    kind, a, b = shape_params(shape, s)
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
        where, _ = locate(uv, patch.tri_xy)
        dseg, _ = segment_distance(uv, ba, bb)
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
            cand = cand[(where >= 0) & ~inside_convex(outline, cand)]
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
    mark = inside_convex(outline, xy[tri].mean(axis=1))
    p3 = xyz[tri]
    area3 = 0.5 * np.linalg.norm(np.cross(p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0]), axis=1)
    # Outline fidelity against the requested (unscaled) shape.
    ke, a0, b0 = shape_params(shape, 1.0)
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
