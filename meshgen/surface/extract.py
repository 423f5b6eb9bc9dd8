"""Thorax and lung surfaces from a label volume.

Pipeline per surface (see :mod:`meshgen.surface.field` and :mod:`meshgen.surface.remesh`):

1. the organ mask (largest component, cavities filled) is block-averaged to a working grid
   of about ``work_spacing`` mm and Gaussian-smoothed (``sigma`` mm): no voxel staircase;
2. its smooth level set, intersected with "``clearance`` mm inside the skin" and "outside
   the other lung" for the lungs, is the reference surface: lungs are nested with a gap
   before any triangle exists;
3. marching cubes on a grid of 0.4 (lungs) or 0.5 (skin) times the target edge gives a
   first triangulation, isotropically remeshed to the target edge length (shorter where
   the organ or the gap next to it is thin) with every vertex projected back onto the
   reference surface, smoothing moves that would fold the surface undone, and a final
   common offset along the normals restores the enclosed volume (chords cut inside);
4. the result is checked: closed 2-manifold, outward orientation, no self-intersections,
   no intersections between surfaces, the clearance met.

The inverse-mesh thorax is a second remeshing of the *same* reference surface at a coarser
edge length, so forward and inverse meshes cover the same body without sharing a mesh.
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from meshgen import labels as L
from meshgen.childproc import ForkedCall
from meshgen.errors import SurfaceError
from meshgen.regions import BLOOD, BLOOD_NAME, label_counts
from meshgen.segment.topology import mask_topology
from meshgen.sizes import RESTORES_VOLUME, MeshSizes, get_sizes
from meshgen.surface.carve import carve_balls
from meshgen.surface.check import closest_distance, intersecting_pairs, winding_number
from meshgen.surface.field import ImplicitSurface, SmoothedMask, smoothed_mask
from meshgen.surface.genus import GENUS_ZERO_REGIONS, check_genus, cut_handles
from meshgen.surface.levels import keep_piece_volumes
from meshgen.surface.remesh import remesh
from meshgen.surface.sizing import feature_sizing, local_sizing, match_volume, signed_volume
from meshgen.surface.topology import (
    component_genus,
    component_volumes,
    face_components,
    manifold_problems,
    remove_unused_points,
    vertex_normals,
)
from meshgen.types import MM, TriSurface, Volume, affine_rows, transform_points

__all__ = [
    "ThoraxMaskJob",
    "ThoraxSurfaces",
    "check_surfaces",
    "extract_surfaces",
    "start_thorax_mask",
    "surface_from_implicit",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ThoraxSurfaces:
    """The closed surfaces a thorax model is built from (metres, outward normals).

    Attributes
    ----------
    thorax : TriSurface
        Skin surface at the forward-mesh resolution; markers all 0 (skin).
    organs : tuple of TriSurface
        Inner surfaces, one per region (by default right lung, left lung).
    organ_regions : tuple of int
        Region id (label value) of each organ surface.
    inverse_thorax : TriSurface
        The same skin remeshed at the inverse-mesh resolution.
    segmented_volumes : dict
        Volume (mL) of each label in the input (``"thorax"``: every label >= 1, and the
        organ names), before smoothing and cleaning: what the meshes are compared with.
    implicit : dict
        The reference :class:`~meshgen.surface.field.ImplicitSurface` of each surface
        (mm), e.g. to project electrode outlines onto the smooth skin.
    sizes : MeshSizes or None
        The sizes the surfaces were made with (electrode imprinting reads its triangle
        size from them).
    topology : dict
        Per organ surface, ``genus`` (of each piece) and ``repairs`` (tunnels of its mask
        plugged, :func:`meshgen.surface.genus.check_genus`).
    """

    thorax: TriSurface
    organs: tuple[TriSurface, ...]
    organ_regions: tuple[int, ...]
    inverse_thorax: TriSurface
    segmented_volumes: dict[str, float] = field(default_factory=dict)
    implicit: dict[str, ImplicitSurface] = field(default_factory=dict)
    sizes: MeshSizes | None = None
    topology: dict[str, dict] = field(default_factory=dict)

    @property
    def lungs(self) -> tuple[TriSurface, ...]:
        """The organ surfaces that are lungs."""
        return tuple(
            s
            for s, r in zip(self.organs, self.organ_regions, strict=True)
            if r in (L.RIGHT_LUNG, L.LEFT_LUNG)
        )


def surface_from_implicit(
    implicit: ImplicitSurface,
    edge: float,
    name: str,
    *,
    keep: str = "largest",
    refine_levels: int = 2,
    min_edge: float | None = None,
    grid_ratio: float = 2.5,
    preserve_volume: bool = True,
    retries: int = 2,
    genus_zero: bool = False,
    min_piece_ml: float = 0.0,
    max_folded_ml: float | None = None,
    piece_volumes: bool = False,
) -> TriSurface:
    """Triangulate ``implicit`` (mm) with target edge ``edge`` (mm); the result is in metres.

    Parameters
    ----------
    implicit : ImplicitSurface
    edge : float
        Target edge length in mm.
    name : str
        Name of the surface (used in messages).
    keep : {"largest", "all"}
        Keep the largest connected piece, or every piece of more than 4 triangles.
    refine_levels : int
        How many times to refine locally where the surface self-intersects.
    retries : int
        If it still self-intersects (or, with ``genus_zero``, has a handle), how many
        times to start over with the edge length times 0.75 (a warning says so).
    min_edge : float, optional
        Shortest edge (mm) the thickness adaptation may use; default a quarter of ``edge``.
    grid_ratio : float
        Target edge over the marching-cubes grid step (larger follows thin parts better).
    preserve_volume : bool
        Offset the vertices along the normals (by a fraction of a mm) so that the
        triangulation encloses the volume of the smooth surface.
    genus_zero : bool
        Sample the level set for marching cubes finer (up to 4 times) until it has no
        handle: a grid coarser than a thin sheet of the organ breaks windows into it.
    min_piece_ml : float
        With ``keep="all"``: pieces enclosing less than this (mL) after each remeshing are
        dropped. The remeshing folds a speck (a bone fragment a few edges across) flat
        onto itself, a self-intersection that no local refinement undoes.
    max_folded_ml : float, optional
        With ``keep="all"``: when the surface still self-intersects after the retries,
        drop the pieces that do (with a warning naming where) if each encloses at most
        this (mL), and refuse otherwise. ``None``: return the surface as it is (the
        surface check names the intersection).
    piece_volumes : bool
        With ``preserve_volume``: every piece gets its own offset, up to a quarter of
        ``min_edge``, to the volume of the level set around it, and a piece the offset
        would fold takes half of it or none (the others keep theirs); otherwise one common
        offset of at most a quarter of ``min_edge``, dropped if it folds the surface. (Half
        of ``min_edge`` brought the 3 mm LIDC bone to 99 % of its level set but left 0.16 %
        of the tets above aspect 10 in the narrow gaps to skin and lungs; a quarter: 97 %,
        0.06 %.)

    Raises
    ------
    SurfaceError
        When the level set is empty or the triangulation is not a closed manifold, or
        (``max_folded_ml``) a piece larger than that still self-intersects.
    """
    target = edge
    for attempt in range(retries + 1):
        points, faces, n_pairs = _triangulate(
            implicit, edge, name, keep, refine_levels,
            0.25 * edge if min_edge is None else float(min_edge), grid_ratio, genus_zero,
            min_piece_ml if keep == "all" else 0.0,
        )  # fmt: skip
        # a remeshing at a coarse edge can also fold a thin sheet into a handle
        handle = genus_zero and bool(np.any(component_genus(faces) > 0))
        if (n_pairs == 0 and not handle) or attempt == retries:
            break
        edge *= 0.75
        log.warning(
            "%s surface still %s at %.1f mm edges (target %.1f): "
            "retrying the whole surface at %.1f mm",
            name,
            "has a handle" if handle else "self-intersects",
            edge / 0.75,
            target,
            edge,
        )
    if n_pairs and keep == "all" and max_folded_ml is not None:
        spots = _big_fold_spots(points, faces, max_folded_ml)
        if spots.size:
            # one local repair, then drop what still folds (or refuse): bounded cost
            carved = carve_balls(implicit, spots, 1.5 * edge)
            log.warning(
                "%s surface folds through itself at %d places of pieces above %.1f mL (first "
                "near RAS (%.1f, %.1f, %.1f) mm); its parts within %.1f mm of them (%.2f mL) "
                "are left as soft tissue and the surface is triangulated again",
                name, spots.shape[0], max_folded_ml, *spots[0], 1.5 * edge,
                (implicit.volume() - carved.volume()) / 1000.0,
            )  # fmt: skip
            implicit = carved
            points, faces, n_pairs = _triangulate(
                implicit, edge, name, keep, refine_levels,
                0.25 * edge if min_edge is None else float(min_edge), grid_ratio, genus_zero,
                min_piece_ml,
            )  # fmt: skip
        if n_pairs:
            points, faces = _drop_folded_pieces(points, faces, name, max_folded_ml)
        n_pairs = 0
    if signed_volume(points, faces) < 0:  # pragma: no cover - remeshing keeps orientation
        faces = faces[:, ::-1]
    if preserve_volume and piece_volumes:
        min_e = 0.25 * edge if min_edge is None else float(min_edge)
        points = _match_piece_volumes(points, faces, implicit, 0.25 * min_e, name)
    elif preserve_volume:
        min_e = 0.25 * edge if min_edge is None else float(min_edge)
        shifted = match_volume(points, faces, implicit.volume(), max_shift=0.25 * min_e)
        # The offset must not push the surface through itself in a narrow place.
        if n_pairs or intersecting_pairs(shifted, faces).shape[0] == 0:
            points = shifted
    return TriSurface(points=points * MM, faces=faces, name=name)


def _match_piece_volumes(points, faces, implicit, max_shift, name):
    """``points`` moved along the normals, one offset per piece (at most ``max_shift`` mm),
    so that each piece encloses the volume of the level set around it.

    A piece's share of the level set is the primary grid's inside voxels whose nearest
    vertex is on it. Chords cut inside a convex surface by about h^2 / 8R, so a thin rib
    loses a larger share than a vertebra and one common offset fits neither. A piece the
    offset folds through itself (or into another) takes half of it, then none.
    """
    comp = face_components(faces)
    n = int(comp.max()) + 1
    vcomp = np.zeros(points.shape[0], dtype=np.int64)
    vcomp[faces] = comp[:, None]
    m = implicit.primary
    idx = np.argwhere(m.values > 0.5).astype(np.float64)
    x = transform_points(idx, m.affine[:3, :3], m.affine[:3, 3])
    x = x[implicit.value(x) > 0]
    voxel = abs(float(np.linalg.det(m.affine[:3, :3])))
    _, near = cKDTree(points).query(x)
    target = np.bincount(vcomp[near], minlength=n) * voxel
    p = points[faces]
    area = np.bincount(
        comp, weights=0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1),
        minlength=n,
    )  # fmt: skip
    normals = vertex_normals(points, faces)
    vol = component_volumes(points, faces, comp)
    shift = np.clip((target - vol) / np.maximum(area, 1e-12), -max_shift, max_shift)
    # normals are not exact offsets: one secant step per piece on its own volume
    vol2 = component_volumes(points + shift[vcomp][:, None] * normals, faces, comp)
    ok = vol2 != vol
    shift[ok] *= (target[ok] - vol[ok]) / (vol2[ok] - vol[ok])
    shift = np.clip(shift, -max_shift, max_shift)
    scale = np.ones(n)
    for _ in range(3):
        out = points + (scale * shift)[vcomp][:, None] * normals
        pairs = intersecting_pairs(out, faces)
        if pairs.size == 0:
            break
        bad = np.unique(comp[pairs.ravel()])
        scale[bad] = np.where(scale[bad] > 0.5, 0.5, 0.0)
    else:
        out = points + (scale * shift)[vcomp][:, None] * normals
        if intersecting_pairs(out, faces).size:  # pragma: no cover - every piece back home
            out = points
    log.info(
        "%s surface: %d pieces offset to their volumes (median %.2f mm, %d at the %.2f mm "
        "cap, %d halved and %d not offset where it would fold): %.1f -> %.1f mL of %.1f",
        name, n, float(np.median(shift)), int((np.abs(shift) >= max_shift).sum()), max_shift,
        int((scale == 0.5).sum()), int((scale == 0).sum()), vol.sum() / 1000.0,
        component_volumes(out, faces, comp).sum() / 1000.0, target.sum() / 1000.0,
    )  # fmt: skip
    return out


def _drop_small_remeshed(points, faces, name, min_piece_ml):
    """``(points, faces)`` without the pieces enclosing less than ``min_piece_ml`` (mL)."""
    if min_piece_ml <= 0 or faces.shape[0] == 0:
        return points, faces
    comp = face_components(faces)
    vol = np.abs(component_volumes(points, faces, comp)) / 1000.0
    small = vol < min_piece_ml
    if not small.any():
        return points, faces
    log.info(
        "%s surface: dropped %d of %d pieces below %.2g mL after remeshing (%.2f mL)",
        name, int(small.sum()), small.size, min_piece_ml, float(vol[small].sum()),
    )  # fmt: skip
    return remove_unused_points(points, faces[~small[comp]])


def _big_fold_spots(points, faces, max_ml):
    """Centres (mm) of the self-intersecting pairs in pieces enclosing more than ``max_ml``."""
    pairs = intersecting_pairs(points, faces)
    comp = face_components(faces)
    vol = np.abs(component_volumes(points, faces, comp)) / 1000.0
    first = pairs[:, 0]
    big = vol[comp[first]] > max_ml
    return points[faces[first[big]]].mean(axis=1)


def _drop_folded_pieces(points, faces, name, max_ml):
    """Drop the self-intersecting pieces (each at most ``max_ml``), or refuse naming one."""
    pairs = intersecting_pairs(points, faces)
    comp = face_components(faces)
    vol = np.abs(component_volumes(points, faces, comp)) / 1000.0
    bad = np.unique(comp[pairs.ravel()])
    centres = np.array([points[faces[comp == c]].mean(axis=(0, 1)) for c in bad])
    big = vol[bad] > max_ml
    if big.any():
        i = int(np.flatnonzero(big)[np.argmax(vol[bad][big])])
        where = points[faces[pairs[np.isin(comp[pairs[:, 0]], bad[i]), 0]]].mean(axis=(0, 1))
        raise SurfaceError(
            f"the {name} surface still self-intersects after local refinement: its piece of "
            f"{vol[bad[i]]:.1f} mL (centre RAS ({centres[i][0]:.1f}, {centres[i][1]:.1f}, "
            f"{centres[i][2]:.1f}) mm) folds through itself near RAS ({where[0]:.1f}, "
            f"{where[1]:.1f}, {where[2]:.1f}) mm, where it is thinner than the edge length "
            f"allows; pieces up to {max_ml:.1f} mL are dropped. Use a smaller edge length or "
            "leave the region out"
        )
    for c, x in zip(bad, centres, strict=True):
        log.warning(
            "%s surface: dropped a self-intersecting piece of %.2f mL at RAS (%.1f, %.1f, "
            "%.1f) mm (thinner than the edge length allows)",
            name, vol[c], *x,
        )  # fmt: skip
    return remove_unused_points(points, faces[~np.isin(comp, bad)])


def _triangulate(
    implicit, edge, name, keep, refine_levels, min_edge, grid_ratio, genus_zero, min_piece_ml
):
    """Marching cubes, remeshing, local refinement; ``(points, faces, n_bad_pairs)``."""
    h0 = edge / grid_ratio
    values, origin = implicit.sample_grid(h0, margin=3.0 * h0)
    for _ in range(2 if genus_zero else 0):
        if mask_topology(values > 0).handles <= 0:
            break
        h0 *= 0.5
        log.info("%s: level set sampled with a handle; marching cubes at %.2f mm", name, h0)
        values, origin = implicit.sample_grid(h0, margin=3.0 * h0)
    if not (values > 0).any():
        raise SurfaceError(
            f"the {name} surface is empty: nothing of the mask is left after "
            "smoothing and the clearance; check the labels or lower clearance"
        )
    verts, faces, _, _ = marching_cubes(values, 0.0, spacing=(h0, h0, h0), allow_degenerate=False)
    verts = verts.astype(np.float64) + origin
    faces = faces.astype(np.int64)
    comp = face_components(faces)
    sizes = np.bincount(comp)
    if keep == "largest":
        faces = faces[comp == int(np.argmax(sizes))]
    else:
        faces = faces[sizes[comp] > 4]
    verts, faces = remove_unused_points(verts, faces)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1]
    problems = manifold_problems(faces, verts.shape[0])
    if problems:
        raise SurfaceError(
            f"marching cubes gave a non-manifold {name} surface: {'; '.join(problems)}"
        )
    # A first pass at the target edge, then a second one with the edge shortened where the
    # organ (or the gap next to it) is thinner than the edge: thin lung margins would fold.
    points, faces = remesh(verts, faces, edge, implicit.project, iterations=4)
    sizing = feature_sizing(implicit, points, faces, edge, min_edge)
    if sizing.values.min() < edge:  # type: ignore[attr-defined]
        # Check smoothing moves for self-intersections where the sizes were shortened.
        def narrow(x: np.ndarray) -> np.ndarray:
            return sizing(x) < 0.999 * edge

        points, faces = remesh(points, faces, sizing, implicit.project, iterations=6, guard=narrow)
    else:
        points, faces = remesh(points, faces, edge, implicit.project, iterations=4)
    points, faces = _drop_small_remeshed(points, faces, name, min_piece_ml)
    # Where the remeshed surface folds through itself the feature is thinner than the edge
    # length: refine locally (halving the edge within two edge lengths) and remesh again.
    spots: list[np.ndarray] = []
    for level in range(refine_levels):
        pairs = intersecting_pairs(points, faces)
        if pairs.size == 0:
            break
        spots.append(points[faces[np.unique(pairs)]].mean(axis=1))
        log.info(
            "%s surface: %d self-intersecting triangle pairs at %.1f mm edges; refining "
            "locally (level %d)",
            name,
            pairs.shape[0],
            edge,
            level + 1,
        )
        local = local_sizing(sizing, spots, edge, min_edge)

        def near_spots(x: np.ndarray, local=local) -> np.ndarray:
            return local(x) < 0.999 * edge

        points, faces = remesh(
            points, faces, local, implicit.project, iterations=6, guard=near_spots
        )
        points, faces = _drop_small_remeshed(points, faces, name, min_piece_ml)
    n_pairs = intersecting_pairs(points, faces).shape[0] if spots else 0
    return points, faces, n_pairs


def check_surfaces(
    thorax: TriSurface,
    organs: Sequence[TriSurface],
    *,
    clearance: float = 0.0,
    fork: bool = False,
    unchanged_from: tuple[TriSurface, Sequence[TriSurface]] | None = None,
) -> None:
    """Raise :class:`SurfaceError` unless the surfaces can be tetrahedralised together.

    Each must be a closed, consistently and outwardly oriented 2-manifold without
    self-intersections; no two may intersect; every organ must lie inside the thorax and
    outside the other organs, and (when ``clearance`` > 0, in mm) at least
    ``clearance / 2`` mm from the skin and from each other (half, because the remeshed
    chords may cut the smooth gap a little).

    With ``fork`` (and organs, and at least :data:`_FORK_CHECK_FACES` faces in all) the
    intersections are tested in a forked child while this process tests the rest: for
    where the other core idles (a fork costs 0.05-0.1 s of CPU). The errors and their
    order are the same.

    ``unchanged_from`` are ``(thorax, organs)`` that this function accepted before and
    these were made from by a local change (the electrode imprint): a pair of triangles
    that are both in them (the same corners, in the same order, bit for bit) was tested
    there and is not tested again; all else is. Without unique vertex coordinates in both
    (the exact test's shared-corner rule then maps one to one) every pair is tested.
    """
    surfaces = [thorax, *organs]
    for s in surfaces:
        problems = manifold_problems(s.faces, s.points.shape[0])
        if problems:
            raise SurfaceError(
                f"the {s.name or 'unnamed'} surface is not a closed manifold: {'; '.join(problems)}"
            )
        if s.enclosed_volume <= 0:
            raise SurfaceError(
                f"the {s.name} surface is oriented inwards (enclosed volume "
                f"{s.enclosed_volume:.3g} m^3); flip its faces"
            )
    offsets = np.cumsum([0] + [s.points.shape[0] for s in surfaces])
    owner = np.repeat(np.arange(len(surfaces)), [s.faces.shape[0] for s in surfaces])
    pts = np.concatenate([s.points for s in surfaces])
    tri = np.concatenate([s.faces + o for s, o in zip(surfaces, offsets, strict=False)])
    among = None if unchanged_from is None else _changed_faces(pts, tri, unchanged_from)
    if among is not None and not among.any():  # every pair was tested before
        _check_placement(thorax, organs, clearance)
        return
    if not (fork and organs) or tri.shape[0] < _FORK_CHECK_FACES:
        pairs = intersecting_pairs(pts, tri, among=among)
        _refuse_intersections(pairs, surfaces, owner, pts, tri)
        _check_placement(thorax, organs, clearance)
        return
    # The intersection test (half of the check) runs in a forked child while this process
    # makes the inside and clearance tests; its error comes first, as when made one after
    # the other.
    with ForkedCall(intersecting_pairs, pts, tri, among=among) as pairs_job:
        later: SurfaceError | None = None
        try:
            _check_placement(thorax, organs, clearance)
        except SurfaceError as exc:
            later = exc
        _refuse_intersections(pairs_job.result(), surfaces, owner, pts, tri)
    if later is not None:
        raise later


#: Faces from which :func:`check_surfaces` tests intersections in a forked child (the
#: LIDC skin and lungs: 11-12 k; a fork costs about as much as testing 1-2 k).
_FORK_CHECK_FACES = 6000


def _changed_faces(
    pts: np.ndarray, tri: np.ndarray, before: tuple[TriSurface, Sequence[TriSurface]]
) -> np.ndarray | None:
    """Which of the faces ``tri`` (of the concatenated surfaces) are not faces of ``before``
    (the same corner coordinates in the same order); ``None`` when that cannot decide the
    intersection test (repeated vertex coordinates)."""
    old = [before[0], *before[1]]
    old_pts = np.concatenate([s.points for s in old])
    offsets = np.cumsum([0] + [s.points.shape[0] for s in old])
    old_tri = np.concatenate([s.faces + o for s, o in zip(old, offsets, strict=False)])
    n0 = old_pts.shape[0]
    if n0 == 0 or n0**3 >= 2**63:
        return None
    index = {p.tobytes(): i for i, p in enumerate(np.ascontiguousarray(old_pts, dtype=np.float64))}
    new = [p.tobytes() for p in np.ascontiguousarray(pts, dtype=np.float64)]
    if len(index) < n0 or len(set(new)) < len(new):
        return None
    to_old = np.array([index.get(p, -1) for p in new], dtype=np.int64)
    corners = to_old[tri]
    mapped = (corners >= 0).all(axis=1)
    # each face as its corners in order (not sorted: the test's arithmetic follows them)
    key = (corners[:, 0] * n0 + corners[:, 1]) * n0 + corners[:, 2]
    old_key = (old_tri[:, 0] * n0 + old_tri[:, 1]) * n0 + old_tri[:, 2]
    return ~(mapped & np.isin(key, old_key))


def _refuse_intersections(pairs, surfaces, owner, pts, tri) -> None:
    """Raise :class:`SurfaceError` naming the first intersecting pair of triangles."""
    if pairs.size:
        a, b = owner[pairs[:, 0]], owner[pairs[:, 1]]
        where = pts[tri[pairs[0, 0]]].mean(axis=0) / MM
        na, nb = surfaces[a[0]].name, surfaces[b[0]].name
        what = f"the {na} surface self-intersects" if a[0] == b[0] else f"{na} intersects {nb}"
        raise SurfaceError(
            f"{what} ({pairs.shape[0]} triangle pairs in all; first near RAS "
            f"({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm): TetGen would reject it. "
            "Features there are thinner than the edge length: use a smaller edge length or "
            "a larger clearance"
        )


def _check_placement(thorax: TriSurface, organs: Sequence[TriSurface], clearance: float) -> None:
    """Raise :class:`SurfaceError` unless every organ lies inside the thorax, outside the
    other organs and (``clearance`` > 0) at least ``clearance / 2`` mm from the skin and
    from each other (the second half of :func:`check_surfaces`)."""
    for i, s in enumerate(organs):
        probe = s.points[:: max(1, s.points.shape[0] // 32)]
        inside = winding_number(probe, thorax.points, thorax.faces)
        if np.any(inside < 0.5):
            raise SurfaceError(f"the {s.name} surface is not inside the thorax surface")
        if clearance > 0:
            gap = closest_distance(s.points, thorax.points, thorax.faces) / MM
            if gap.min() < 0.5 * clearance:
                j = int(np.argmin(gap))
                x = s.points[j] / MM
                raise SurfaceError(
                    f"the {s.name} surface comes within {gap.min():.2f} mm of the skin near "
                    f"RAS ({x[0]:.1f}, {x[1]:.1f}, {x[2]:.1f}) mm (clearance {clearance} mm)"
                )
        for o in organs[i + 1 :]:
            if clearance > 0:
                gap = closest_distance(s.points, o.points, o.faces) / MM
                if gap.min() < 0.5 * clearance:
                    raise SurfaceError(
                        f"the {s.name} and {o.name} surfaces come within {gap.min():.2f} mm "
                        f"(clearance {clearance} mm)"
                    )
            if winding_number(s.points[:1], o.points, o.faces)[0] > 0.5:
                raise SurfaceError(f"the {s.name} surface lies inside the {o.name} surface")


def _mask_kw(labels: Volume, sizes: MeshSizes) -> dict:
    """The smoothing arguments every mask of :func:`extract_surfaces` is made with (they
    depend on the body ``labels >= 1``, the grid and the sizes only)."""
    data = np.asarray(labels.data)
    pad = int(np.ceil(max(sizes.sigma, labels.spacing.max()) * 4 / labels.spacing.min())) + 2
    crop = _organ_crop(data, pad)
    # Coarse voxels need at least 0.6 voxel of smoothing, or their steps stay as bumps.
    sigma = max(sizes.sigma, 0.6 * float(labels.spacing.max()))
    return dict(sigma=sigma, work_spacing=sizes.work_spacing, crop=crop)


def _niced(niceness: int, caller: int, fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, at a lower CPU priority (``os.nice``) when run in a forked
    child of process ``caller`` (where no fork, the caller runs it and keeps its own)."""
    if niceness and os.getpid() != caller:
        os.nice(niceness)
    return fn(*args, **kwargs)


def _thorax_mask(labels: Volume, sizes: MeshSizes, kw: dict | None = None) -> SmoothedMask:
    """The thorax's :func:`smoothed_mask` (labels >= 1); ``kw`` from :func:`_mask_kw`
    (computed here when ``None``)."""
    return smoothed_mask(
        labels,
        None,
        close_radius=sizes.close_radius,
        open_radius=max(sizes.open_radius, 0.2 * sizes.thorax_edge),
        **(_mask_kw(labels, sizes) if kw is None else kw),
    )


def _body_key(labels: Volume) -> tuple:
    """What the thorax mask depends on in ``labels``: grid, affine and the body's voxels."""
    body = np.asarray(labels.data) >= 1
    digest = hashlib.blake2b(np.packbits(body).tobytes(), digest_size=16).hexdigest()
    return body.shape, np.asarray(labels.affine, dtype=np.float64).tobytes(), digest


@dataclass(eq=False)
class ThoraxMaskJob:
    """The thorax's smoothed mask being made in a forked child before the labels are final
    (:func:`start_thorax_mask`), for :func:`extract_surfaces` (``thorax_mask=``).

    Attributes
    ----------
    key : tuple
        Grid shape, affine and a digest of the body (``labels >= 1``) it was started from.
    sizes : MeshSizes
        The sizes it was started with.
    job : ForkedCall or None
        The pending call; ``None`` once taken.
    """

    key: tuple
    sizes: MeshSizes
    job: ForkedCall | None

    def take(self, labels: Volume, sizes: MeshSizes) -> ForkedCall | None:
        """The pending call if it was started from the body, grid and sizes of
        ``labels`` / ``sizes`` (the mask :func:`extract_surfaces` would make itself),
        else ``None`` (the child is then ended); a job is taken once."""
        job, self.job = self.job, None
        if job is None:
            return None
        if self.sizes == sizes and self.key == _body_key(labels):
            return job
        log.info("thorax mask: started from another body, grid or sizes; made again")
        job.close()
        return None


def start_thorax_mask(
    labels: Volume, sizes: str | MeshSizes = "default", *, niceness: int = 10
) -> ThoraxMaskJob:
    """Start the thorax's smoothed mask as :func:`extract_surfaces` makes it, from the body
    alone, e.g. in a segmentation as soon as the body is final.

    Parameters
    ----------
    labels : Volume
        Labels, or the body mask (bool); every voxel >= 1 is thorax.
    sizes : str or MeshSizes
        The sizes :func:`extract_surfaces` will be called with.
    niceness : int
        ``os.nice`` increment of the child (0: the caller's priority). Niced, it fills the
        core the segmentation and its bone child leave idle without slowing them; on a
        machine busy with other work it is starved instead and can finish last. LIDC
        build at load 1.4-2.3: 29.0 / 27.2 s at 10 against 32.6 / 27.7 s at 0; at load
        6 the masks were ready after 22.9 s at 10, 17.1 s at 0
        (``benchmarks/bench_early_thorax.py`` times both).

    Returns
    -------
    ThoraxMaskJob
        For ``extract_surfaces(..., thorax_mask=)``, which checks that its labels have the
        same body, grid and sizes and otherwise makes the mask again.

    Raises
    ------
    SurfaceError
        ``labels`` is not 3D or has no body voxel.
    """
    sizes = get_sizes(sizes)
    data = np.asarray(labels.data)
    if data.ndim != 3 or not data.any():
        raise SurfaceError(f"no 3D body to start the thorax mask from (shape {data.shape})")
    # the crop is found in the child too: the caller only takes the body's digest
    job = ForkedCall(_niced, niceness, os.getpid(), _thorax_mask, labels, sizes)
    return ThoraxMaskJob(_body_key(labels), sizes, job)


def _organ_crop(data: np.ndarray, pad: int) -> tuple[np.ndarray, np.ndarray]:
    """Index box ``(lo, hi)`` of the non-zero labels, grown by ``pad`` voxels."""
    body = data >= 1
    lo, hi = np.zeros(3, dtype=int), np.zeros(3, dtype=int)
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        idx = np.flatnonzero(body.any(axis=other))
        lo[axis] = max(idx[0] - pad, 0)
        hi[axis] = min(idx[-1] + 1 + pad, data.shape[axis])
    return lo, hi


def _lining_order(organs: Sequence[int], sizes: MeshSizes) -> list[int]:
    """Non-lung organs in the order their implicit surfaces are made: an organ that grows
    back its volume (:data:`~meshgen.sizes.RESTORES_VOLUME`) before every organ lined
    against it, so that their gap is counted from where it grew to."""
    growing = [o for o in organs if o in RESTORES_VOLUME]
    order: list[int] = []
    while growing:
        ready = [
            o
            for o in growing
            if not any(sizes.pair_gap(o, p) > 0 for p in growing if p != o and p not in order)
        ]
        if not ready:  # lined against each other both ways: neither may grow
            break
        order.append(ready[0])
        growing.remove(ready[0])
    return order + [o for o in organs if o not in order]


def _grow_to_volume(
    implicit: ImplicitSurface, target: float, max_grow: float
) -> tuple[ImplicitSurface, float]:
    """``implicit`` with its primary mask grown outwards (mm, at most ``max_grow``) until
    it encloses ``target`` mm^3, and that distance.

    The other terms (the gaps to skin, lungs and other organs) stay as they are, so the
    surface grows into soft tissue only: it gets back what the smoothing and the gaps
    took (LIDC, default sizes: the vessels lost 26 % of their labels, the heart 2-4 %)
    without coming nearer to anything.
    """
    mask, sign, offset = implicit.terms[0]

    def grown(d: float) -> ImplicitSurface:
        return ImplicitSurface([(mask, sign, offset - d), *implicit.terms[1:]], implicit.name)

    top = grown(max_grow)
    # The volume is a count of the primary grid's voxels where f > 0: those the other
    # terms keep and whose primary distance d0 exceeds offset - d. So the growth is read
    # off the sorted d0 of the kept voxels (one evaluation instead of a bisection's ten).
    idx = np.argwhere(mask.values > top.primary_level)
    d0 = mask.from_fractions(mask.values[tuple(idx.T)])
    pts = affine_rows(idx, mask.affine[:3, :3], mask.affine[:3, 3]).T
    kept = d0 > offset - max_grow
    for m, s, o in implicit.terms[1:]:
        alive = np.flatnonzero(kept)
        kept[alive] = s * m.distance(pts[alive]) - o > 0
    voxel = abs(float(np.linalg.det(mask.affine[:3, :3])))
    need = int(np.ceil(target / voxel - 1e-9))
    if np.count_nonzero(kept & (d0 > offset)) >= need:
        return implicit, 0.0
    if np.count_nonzero(kept) < need:
        log.info(
            "%s: grown by the most allowed, %.2f mm, it encloses %.1f of %.1f mL",
            implicit.name, max_grow, np.count_nonzero(kept) * voxel / 1000.0, target / 1000.0,
        )  # fmt: skip
        return top, max_grow
    # the need-th largest d0 is then just inside
    nth = float(-np.partition(-d0[kept], need - 1)[need - 1])
    d = float(np.clip(offset - nth + 1e-6, 0.0, max_grow))
    log.info("%s: grown by %.2f mm to the volume of its labels", implicit.name, d)
    return grown(d), d


def _organ_mask(
    labels: Volume, o: int, sizes: MeshSizes, kw: dict, *, lung: bool, blood: bool
) -> SmoothedMask:
    """The smoothed mask of organ label ``o`` (``kw``: sigma, work spacing, crop), as
    :func:`extract_surfaces` makes it for a lung (``lung``) or another organ, ``blood``
    when heart and vessels are both meshed (one blood surface)."""
    # Lungs are also closed: a crevice narrower than the edge length (near the hilum)
    # becomes a pit of nearly folded triangles whose nodes the mesh improvement never
    # moves, and flat tets stay in it. Other organs (heart, thin ribs) are opened by a
    # quarter of their own edge only. Bone is smoothed less: thin ribs lose their volume
    # to a wide Gaussian (sizes.bone_sigma).
    o_kw = kw
    if o == L.BONE:
        o_kw = {**kw, "sigma": max(sizes.bone_sigma, 0.6 * float(labels.spacing.max()))}
    mask = smoothed_mask(
        labels,
        [o],
        keep_largest=lung,
        open_radius=(
            max(sizes.open_radius, 0.25 * sizes.lung_edge)
            if lung
            else 0.0
            if blood and o in BLOOD
            else 0.25 * sizes.edge_of(o)
        ),
        close_radius=sizes.lung_close_radius if lung else 0.0,
        # (as the split's masks, the heart's tunnels are not plugged: 2.5 s of the full
        # LIDC CT's smoothing)
        genus_zero=o in GENUS_ZERO_REGIONS and not (blood and o in BLOOD),
        name=L.NAMES.get(o, f"label_{o}"),
        **o_kw,
    )
    if o == L.BONE and sizes.bone_level_shift > 0:
        # the opening and the Gaussian took 29 % of the LIDC bone (thin ribs): each
        # piece's level is moved back to its label volume (meshgen.surface.levels)
        mask, _ = keep_piece_volumes(
            mask, labels, (o,), max_shift=sizes.bone_level_shift * mask.sigma, name=L.NAMES[o]
        )
    return mask


def extract_surfaces(
    labels: Volume,
    sizes: str | MeshSizes = "default",
    *,
    organs: Sequence[int] = (L.RIGHT_LUNG, L.LEFT_LUNG),
    thorax_mask: ThoraxMaskJob | None = None,
) -> ThoraxSurfaces:
    """Surfaces of the thorax (labels >= 1) and of each organ region, ready for TetGen.

    Parameters
    ----------
    labels : Volume
        Label volume (:mod:`meshgen.labels` values), voxel-to-RAS-mm affine.
    sizes : str or MeshSizes
        A preset name (``"coarse"``, ``"default"``, ``"ultra-fine"``) or explicit sizes.
    organs : sequence of int
        Labels meshed as inner regions. Lungs by default; airways (label 5) are never part
        of a lung. Other labels (e.g. bone) get their own surface with every piece kept.
    thorax_mask : ThoraxMaskJob, optional
        The thorax mask started earlier (:func:`start_thorax_mask`, e.g. during the
        segmentation once the body was final); used only when it was started from the same
        body (``labels >= 1``), grid and sizes, otherwise discarded and made here.

    Returns
    -------
    ThoraxSurfaces

    Raises
    ------
    SurfaceError
        When a label is missing (e.g. no lungs), a surface cannot be made closed and
        intersection-free at the requested edge length, or an organ touches the skin.
    """
    sizes = get_sizes(sizes)
    t0 = time.perf_counter()
    data = np.asarray(labels.data)
    if data.ndim != 3:
        raise SurfaceError(f"label volume must be 3D, got shape {data.shape}")
    # counted once for the checks, the volume targets and the segmented volumes: the few
    # labels meshed and the body (np.bincount of the whole volume took 0.3-0.5 s on LIDC)
    present = label_counts(data, organs)
    n_body = int(np.count_nonzero(data))
    if n_body == 0:
        raise SurfaceError("the label volume has no body voxels (all labels are 0)")
    missing = [f"{L.NAMES.get(o, o)} (label {o})" for o in organs if present[o] == 0]
    if missing:
        raise SurfaceError(
            f"the label volume has no voxels of {', '.join(missing)}: a thorax model needs "
            "both lungs; check the segmentation (labels: 2 right lung, 3 left lung)"
        )
    kw = _mask_kw(labels, sizes)
    # The thorax mask is smoothed in a forked child while this process smooths the organs
    # (meshgen.childproc: the same mask as made here; in this process where no fork), or
    # was started before (thorax_mask) from the same body.
    body_job = thorax_mask.take(labels, sizes) if thorax_mask is not None else None
    if body_job is None:
        body_job = ForkedCall(_thorax_mask, labels, sizes, kw)
    masks: dict[int, SmoothedMask] = {}
    lungs = [o for o in organs if o in (L.RIGHT_LUNG, L.LEFT_LUNG)]
    # Heart and vessels both chosen: one blood surface of their union (no gap between
    # them), split into the two regions by their own masks once meshed
    # (meshgen.tetra.split); it has the heart's region id, edge, gaps and growth. Their
    # own masks are neither opened nor plugged: they only say which organ each tet of the
    # blood is.
    blood = all(o in organs for o in BLOOD)
    # every organ's mask but the last in a forked child too (the lungs: one each, beside
    # the thorax's), the last here; collected in order, so the first organ to fail is the
    # one whose error is raised, as when made one after the other
    order = list(organs)
    mask_jobs = [
        ForkedCall(_organ_mask, labels, o, sizes, kw, lung=o in lungs, blood=blood)
        for o in order[:-1]
    ]
    last_error: Exception | None = None
    try:
        last = [_organ_mask(labels, o, sizes, kw, lung=o in lungs, blood=blood) for o in order[-1:]]
    except Exception as exc:  # raised after the organs before it: theirs come first
        last, last_error = [], exc
    for o, job in zip(order[:-1], mask_jobs, strict=True):
        masks[o] = job.result()
    if last_error is not None:
        raise last_error
    masks.update(zip(order[-1:], last, strict=True))
    surface_organs = [o for o in organs if not (blood and o in BLOOD[1:])]
    lining = dict(masks)
    if blood:
        lining[BLOOD[0]] = smoothed_mask(
            labels, list(BLOOD), keep_largest=False, open_radius=0.25 * sizes.edge_of(BLOOD[0]),
            genus_zero=BLOOD[0] in GENUS_ZERO_REGIONS, name=BLOOD_NAME, **kw,
        )  # fmt: skip

    def name_of(o: int) -> str:
        return BLOOD_NAME if blood and o == BLOOD[0] else L.NAMES.get(o, f"label_{o}")

    body = body_job.result()
    log.info("masks smoothed in %.2f s", time.perf_counter() - t0)

    implicit = {"thorax": ImplicitSurface([(body, 1.0, 0.0)], name="thorax")}
    # The forward and inverse skins are made in forked children while this process makes
    # the organs, from here on: the organs' implicit surfaces and handle cuts too (the same
    # surfaces as made here; should an organ fail too, its error is the one raised).
    skins = [
        ForkedCall(surface_from_implicit, implicit["thorax"], edge, "thorax", grid_ratio=2.0)
        for edge in (sizes.thorax_edge, sizes.inverse_edge)
    ]
    if blood:
        # the masks the blood region's tets are split by
        for o in BLOOD:
            implicit[L.NAMES[o]] = ImplicitSurface([(masks[o], 1.0, 0.0)], name=L.NAMES[o])
    c, g = sizes.clearance, sizes.organ_gap
    for o in lungs:
        # lungs keep their shape whatever other organs are meshed
        terms = [(masks[o], 1.0, 0.0), (body, 1.0, c)]
        terms += [(masks[p], -1.0, 0.5 * c) for p in lungs if p != o]
        implicit[L.NAMES.get(o, f"label_{o}")] = ImplicitSurface(terms, name=L.NAMES.get(o, ""))
    grown: dict[int, float] = {}
    for o in _lining_order([o for o in surface_organs if o not in lungs], sizes):
        # heart, vessels, bone step back from the lungs by the whole gap (tied to their
        # edge: sizes.gap_of), from each other by sizes.pair_gap (half of the larger gap
        # each; heart and vessels together are one blood surface) beyond
        # how far the other one grew, and from the skin by at least a quarter of its edge
        # (the skin's chords cut inside the smooth surface by up to that much at the rim
        # where the image crops the body)
        skin_gap = max(g, 0.25 * sizes.thorax_edge)
        terms = [(lining[o], 1.0, 0.0), (body, 1.0, skin_gap)]
        terms += [(masks[p], -1.0, sizes.gap_of(o)) for p in lungs]
        terms += [
            (lining[p], -1.0, sizes.pair_gap(o, p) + grown.get(p, 0.0))
            for p in surface_organs
            if p != o and p not in lungs and sizes.pair_gap(o, p) > 0
        ]
        name = name_of(o)
        implicit[name] = ImplicitSurface(terms, name=name)
        if o in RESTORES_VOLUME and o not in grown:
            members = BLOOD if name == BLOOD_NAME else (o,)
            target = float(sum(present[m] for m in members)) * labels.voxel_volume_ml * 1000.0
            implicit[name], grown[o] = _grow_to_volume(implicit[name], target, sizes.gap_of(o))
    t1 = time.perf_counter()
    cuts: dict[str, list[dict]] = {}
    # Each organ is remeshed in a forked child too, started as soon as its handles are cut
    # (in this process: its implicit surface keeps the inside voxels it found), so the two
    # cores share every surface (the lungs, one after the other here, were the critical
    # path: 9 of the 14 s on the full LIDC CT).
    organ_jobs = []
    for o in surface_organs:
        name = name_of(o)
        if o in GENUS_ZERO_REGIONS:
            implicit[name], cuts[name] = cut_handles(implicit[name])
        elif len(implicit[name].terms) > 1:
            # found here, once: the child's volume match and the mesh report read them
            implicit[name].inside_voxels()
        lung = o in lungs
        edge = sizes.edge_of(o)
        # Bone is thin everywhere: a surface that still folds after one local refinement
        # is not retried whole at finer edges (each retry costs more than the last; on the
        # full LIDC CT it had not ended after 25 min; a second refinement took 11 -> 10
        # folds); the bone around the folds is carved out once, then folded pieces of at
        # most 2 % of the mask (the volume target is 3 %) are dropped, larger ones refused.
        pieces = not lung and o not in GENUS_ZERO_REGIONS
        organ_jobs.append(
            ForkedCall(
                surface_from_implicit,
                implicit[name],
                edge,
                name,
                keep="largest" if lung else "all",
                genus_zero=o in GENUS_ZERO_REGIONS,
                # thin bone is not followed below half its edge: a rib's margin would
                # cost thousands of tiny triangles and tets
                min_edge=None if lung else 0.5 * edge,
                retries=0 if pieces else 2,
                refine_levels=1 if pieces else 2,
                min_piece_ml=0.0 if lung else sizes.min_piece_ml,
                max_folded_ml=0.02 * lining[o].volume_ml if pieces else None,
                # not piece_volumes: on the full LIDC CT the per-piece offsets (the largest
                # piece's folds, so only the ribs apart from it moved) took the mesh from
                # 519 to 543 of 612 mL but left 0.14 % of the tets above aspect 10 in the
                # gaps to skin and lungs (0.04 % without)
            )
        )
    # organs first: should one fail, its error is the one raised, as before
    organ_surfs = [job.result() for job in organ_jobs]
    thorax, inverse = (job.result() for job in skins)
    log.info(
        "surfaces remeshed in %.2f s: thorax %d, inverse thorax %d, %s faces",
        time.perf_counter() - t1,
        thorax.faces.shape[0],
        inverse.faces.shape[0],
        ", ".join(f"{s.name} {s.faces.shape[0]}" for s in organ_surfs),
    )
    t2 = time.perf_counter()
    # the other core idles here (both halves of the check at once: fork)
    check_surfaces(
        thorax, organ_surfs, clearance=c if len(lungs) == len(organs) else min(c, g), fork=True
    )
    check_surfaces(inverse, [])
    topology = check_genus(
        organ_surfs,
        surface_organs,
        implicit=implicit,
        masks=lining,
        edge=0.4 * sizes.lung_edge,
        several=(BLOOD_NAME,),
    )
    for name, c in cuts.items():
        topology[name]["repairs"] += c
    for name, t in topology.items():
        for p in t["repairs"]:
            log.warning(
                "%s: repaired a tunnel (%s) near RAS (%.1f, %.1f, %.1f) mm (%.3f mL)",
                name, p["stage"], *p["location_mm"], p["volume_ml"],
            )  # fmt: skip
    log.info(
        "surfaces checked in %.2f s; genus %s",
        time.perf_counter() - t2,
        ", ".join(f"{k} {v['genus']}" for k, v in topology.items()),
    )
    # The segmentation's own volumes (before smoothing, opening, clearances), to compare
    # the meshes with.
    vox = labels.voxel_volume_ml
    volumes = {"thorax": float(n_body) * vox}
    volumes.update({L.NAMES.get(o, f"label_{o}"): float(present[o]) * vox for o in organs})
    log.info(
        "segmented volumes (mL): %s; after cleaning: thorax %.1f, %s",
        ", ".join(f"{k} {v:.1f}" for k, v in volumes.items()),
        body.volume_ml,
        ", ".join(f"{L.NAMES.get(o, o)} {masks[o].volume_ml:.1f}" for o in organs),
    )
    return ThoraxSurfaces(
        thorax=thorax,
        organs=tuple(organ_surfs),
        organ_regions=tuple(int(o) for o in surface_organs),
        inverse_thorax=inverse,
        segmented_volumes=volumes,
        implicit=implicit,
        sizes=sizes,
        topology=topology,
    )
