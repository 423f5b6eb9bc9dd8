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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from meshgen.electrodes.cdt import UnsplittableSegments
from meshgen.electrodes.coarsen import GRADING, coarsen_around_electrodes
from meshgen.electrodes.geometry import closest_point_on_surface
from meshgen.electrodes.layout import ElectrodeShape
from meshgen.electrodes.patch import (
    Patch,
    local_edge_length,
    outside_neighbours,
    shape_params,
)
from meshgen.electrodes.placement import ElectrodeSite
from meshgen.electrodes.remesh import RemeshSizes, remesh_patch
from meshgen.electrodes.tri2d import signed_distance
from meshgen.errors import ElectrodeError
from meshgen.types import TriSurface

__all__ = ["ElectrodeInfo", "imprint_electrodes", "local_edge_length"]

log = logging.getLogger(__name__)

#: Default electrode triangle size over the electrode's equivalent radius (a circle's
#: outline becomes a 13-gon).
MESH_RATIO = 0.5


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


def _imprint_one(
    pts, faces, markers, site: ElectrodeSite, h_s, mesh_size, ratio, growth, area_tol, others,
    pending,
):  # fmt: skip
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
    h_e = _electrode_size(shape, h_s, mesh_size, ratio)
    h_max = max(h_s, h_e)
    margin = max(2.5 * h_s, 4.0 * h_e)
    kind, a0, b0 = shape_params(shape, 1.0)
    extra = np.zeros(0, dtype=np.int64)
    for _ in range(4):  # grow the patch while its plain-skin boundary is too close
        patch = Patch(pts, faces, markers, site, f0, R + margin, others, 2.0 * h_max)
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
            res = remesh_patch(
                patch,
                pts,
                site,
                s,
                RemeshSizes(h_e, h_max, growth, annulus_width=margin + h_max),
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
                    patch = Patch(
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
            patch = Patch(pts, faces, markers, site, f0, R + margin, others, 2.0 * h_max, extra)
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


def _electrode_size(
    shape: ElectrodeShape, h_s: float, mesh_size: float | None, ratio: float
) -> float:
    """Electrode triangle size: ``mesh_size``, or ``ratio`` times the equivalent radius (at
    most the skin's edge length ``h_s``)."""
    if mesh_size:
        return float(mesh_size)
    return min(ratio * math.sqrt(shape.area / math.pi), h_s)


def _with_centre(site: ElectrodeSite, c: np.ndarray) -> ElectrodeSite:
    from dataclasses import replace

    return replace(site, centre=c)


def _commit(pts, faces, markers, patch: Patch, res, site: ElectrodeSite):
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
        nb, slot = outside_neighbours(faces, in_patch, ea[upar], eb[upar])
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
    grading: float | None = GRADING,
    mesh_ratio: float = MESH_RATIO,
    on_imprinted: Callable[[list[ElectrodeInfo]], None] | None = None,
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
        Edge length of the electrode triangles, metres. Default: the smaller of
        ``mesh_ratio`` times the electrode's equivalent radius and the local surface edge
        length.
    growth : float
        Size ratio between successive point rings around the electrode.
    area_tol : float
        Relative tolerance of each electrode's area against the requested shape's area.
    grading : float or None
        Afterwards, coarsen the new skin triangles to the size ``h_e + grading * d`` at
        distance ``d`` from the nearest outline, up to the skin's own edge length
        (:func:`~meshgen.electrodes.coarsen.coarsen_around_electrodes`; electrode
        triangles are not touched). ``None`` keeps the imprinted triangles as they are.
    mesh_ratio : float
        Default electrode triangle size over the equivalent radius: 0.5 makes a circle's
        outline a 13-gon, 1/3 a 19-gon.
    on_imprinted : callable, optional
        Called with the infos (final: the coarsening does not change them) once every
        electrode is imprinted, before the coarsening, e.g. to start imprinting another
        surface with them in parallel.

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
            pts, faces, markers, site, h, mesh_size, mesh_ratio, growth, area_tol, done, pending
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
    if on_imprinted is not None:
        on_imprinted(list(infos))
    used = np.unique(faces)
    remap = np.full(pts.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    out = TriSurface(pts[used], remap[faces], markers, name=surface.name)
    if grading is not None and infos:
        n_imprinted = out.faces.shape[0]
        out = coarsen_around_electrodes(
            out,
            used >= surface.points.shape[0],
            [i.centre for i in infos],
            [st.shape.circumradius for st in sites],
            [
                _electrode_size(st.shape, h, mesh_size, mesh_ratio)
                for st, h in zip(sites, h_s, strict=True)
            ],
            h_s,
            grading=grading,
        )
        log.debug("coarsened: %d -> %d faces", n_imprinted, out.faces.shape[0])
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
