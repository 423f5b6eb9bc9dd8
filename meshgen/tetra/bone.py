"""Bone as a region of the tetrahedral mesh, assigned from the labels (no bone surface).

Ribs are a few millimetres thick: a closed bone surface that keeps them needs edges finer
than the ribs, gaps to the skin (ribs come within 1.2 mm of it) and to the lungs (they
touch), and folds where the surface doubles back; on the full LIDC CT the surface route
kept 519 of 742 mL and took most of a 7 min build. EIDORS sets conductivity per element,
so bone needs no surface of its own:

1. :func:`bone_lattice` puts a body-centred cubic lattice of points (spacing ``h``) over
   the bone labels, away from the skin and the other surfaces by ``h / 2``; TetGen keeps
   them as vertices, so the tets there are about ``h`` across and of TetGen's quality;
2. :func:`label_fractions` estimates each tet's share of bone from the labels at fixed
   barycentric sample points;
3. :func:`assign_label_region` relabels the soft-tissue tets with the largest shares as
   bone until they hold the labels' volume inside the soft tissue (the meshable bone:
   lungs and heart keep their tets), the threshold found by sorting.

The bone then touches the lungs and the skin as the labels do, with conformal faces.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from meshgen import labels as L
from meshgen.errors import TetgenError
from meshgen.surface.check import closest_distance, winding_number
from meshgen.surface.extract import ThoraxSurfaces
from meshgen.surface.field import ImplicitSurface
from meshgen.types import ML, MM, TetMesh, TriSurface, Volume, transform_points
from solver.topology import face_adjacency

__all__ = [
    "assign_label_region",
    "bone_lattice",
    "label_fractions",
    "mesh_bone_lattice",
    "region_dice",
]

log = logging.getLogger(__name__)

#: Barycentric sample points per tet (fixed: the same mesh gives the same regions).
_SAMPLES = np.random.default_rng(20261217).dirichlet(np.ones(4), size=32)
#: Tets per chunk of the sampling (bounds the memory to a few tens of MB).
_CHUNK = 50_000


def bone_lattice(
    labels: Volume,
    label: int,
    spacing: float,
    surfaces: Sequence[tuple[TriSurface, ImplicitSurface | None, bool]],
    *,
    margin: float | None = None,
    clearance: float | None = None,
) -> np.ndarray:
    """Points (metres) of a body-centred cubic lattice over the voxels of ``label``.

    Parameters
    ----------
    labels : Volume
        Label volume, voxel-to-RAS-mm affine.
    label : int
        The label the points cover (bone).
    spacing : float
        Lattice spacing ``h`` (mm); nearest neighbours are ``h * sqrt(3) / 2`` apart.
    surfaces : sequence of (TriSurface, ImplicitSurface or None, bool)
        The mesh's surfaces (metres) with their implicit surface (mm, inside positive;
        ``None``: the triangulation's winding number decides) and whether the points
        must lie inside (the skin) or outside (lungs, heart).
    margin : float, optional
        Points up to this far (mm) beyond the voxels of ``label`` are kept, so that the
        tets across the bone's edge have vertices on both sides; default ``h / 4`` (LIDC
        3 mm CT at 7 mm: 99k tets and a Dice of 0.825 by volume; ``h / 2``: 117k, 0.823;
        none: 0.81 at 6 mm).
    clearance : float, optional
        Smallest distance (mm) of a point from each surface; default ``h / 2`` (nearer
        points would make tets smaller than the surface's edges there).

    Returns
    -------
    ndarray of shape (n, 3)
        Lattice points in metres, in lattice order (deterministic).

    Raises
    ------
    TetgenError
        A spacing that is not positive.
    """
    if not spacing > 0:
        raise TetgenError(f"bone lattice spacing {spacing!r} must be positive (mm)")
    h = float(spacing)
    margin = 0.25 * h if margin is None else float(margin)
    clearance = 0.5 * h if clearance is None else float(clearance)
    idx = np.argwhere(np.asarray(labels.data) == label)
    if idx.size == 0:
        return np.zeros((0, 3))
    centres = transform_points(idx, labels.affine[:3, :3], labels.affine[:3, 3])
    # the lattice is anchored at the RAS origin: the same bone gives the same points
    lo = np.floor((centres.min(axis=0) - margin) / h) * h
    hi = centres.max(axis=0) + margin
    axes = [np.arange(lo[a], hi[a] + 0.5 * h, h) for a in range(3)]
    cube = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = np.concatenate([cube, cube + 0.5 * h])
    # a point is "on the bone" when a voxel centre lies within the margin (plus half a
    # voxel diagonal, so thin bone between two voxel centres is not missed)
    reach = margin + 0.5 * float(np.linalg.norm(labels.spacing))
    d, _ = cKDTree(centres).query(pts, distance_upper_bound=reach)
    pts = pts[np.isfinite(d)]
    for surf, implicit, inside in surfaces:
        if pts.shape[0] == 0:
            break
        if implicit is None:  # no smooth surface to ask: the triangulation's winding number
            w = winding_number(pts * MM, surf.points, surf.faces)
            pts = pts[w > 0.5 if inside else w < 0.5]
        else:
            f = implicit.value(pts)
            pts = pts[f > 0 if inside else f < 0]
        if pts.shape[0]:
            gap = closest_distance(pts * MM, surf.points, surf.faces) / MM
            pts = pts[gap >= clearance]
    log.info(
        "bone lattice: %d points at %.1f mm (margin %.1f mm, %.1f mm from the surfaces)",
        pts.shape[0], h, margin, clearance,
    )  # fmt: skip
    return pts * MM


def label_fractions(
    mesh: TetMesh, labels: Volume, label: int, elems: np.ndarray | None = None
) -> np.ndarray:
    """Each tet's share of ``label``: the fraction of its sample points in such voxels.

    Parameters
    ----------
    mesh : TetMesh
        Mesh in metres.
    labels : Volume
        Label volume (RAS mm affine).
    label : int
    elems : ndarray of int, optional
        Indices of the tets to look at (default all).

    Returns
    -------
    ndarray of float
        One fraction in [0, 1] per tet looked at (32 fixed barycentric samples each, the
        voxel containing each sample decides).
    """
    sel = np.arange(mesh.elems.shape[0]) if elems is None else np.asarray(elems)
    data = np.asarray(labels.data) == label
    inv = np.linalg.inv(labels.affine)
    shape = np.array(data.shape)
    out = np.empty(sel.size)
    for start in range(0, sel.size, _CHUNK):
        part = sel[start : start + _CHUNK]
        corners = mesh.nodes[mesh.elems[part]] / MM  # (m, 4, 3) mm
        x = np.einsum("sk,mkd->msd", _SAMPLES, corners).reshape(-1, 3)
        ijk = np.rint(transform_points(x, inv[:3, :3], inv[:3, 3])).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
        hit = np.zeros(ijk.shape[0], dtype=bool)
        i = ijk[inside]
        hit[inside] = data[i[:, 0], i[:, 1], i[:, 2]]
        out[start : start + part.size] = hit.reshape(part.size, -1).mean(axis=1)
    return out


def assign_label_region(
    mesh: TetMesh,
    labels: Volume,
    label: int,
    *,
    region: int | None = None,
    from_region: int = 1,
    off_skin: bool = True,
) -> tuple[TetMesh, dict[str, float]]:
    """Relabel the ``from_region`` tets richest in ``label`` as ``region`` until they hold
    the labels' volume inside ``from_region``.

    Parameters
    ----------
    mesh : TetMesh
    labels : Volume
    label : int
        The label assigned (bone).
    region : int, optional
        Region id given to the chosen tets (default ``label``).
    from_region : int
        Only tets of this region change (soft tissue); lungs and heart keep theirs.
    off_skin : bool
        Tets with a face on the mesh boundary stay ``from_region``: ribs come within a
        millimetre of the skin in the labels, and a bone tet there would put an electrode
        straight onto bone; the volume goes to the next richest tets instead.

    Returns
    -------
    TetMesh, dict
        The mesh with the new region, and ``labels_ml`` (all voxels of ``label``),
        ``meshable_ml`` (their volume inside ``from_region``, the target), ``mesh_ml``,
        ``threshold`` (smallest share assigned) and ``dice`` (against all the labels).

    Raises
    ------
    TetgenError
        No tet of ``from_region`` overlaps the label.
    """
    region = int(label if region is None else region)
    cand = np.flatnonzero(mesh.elem_regions == from_region)
    frac = label_fractions(mesh, labels, label, cand)
    vol = np.abs(mesh.volumes[cand])
    target = float(np.sum(vol * frac))  # numpy's pairwise sum, not BLAS: any CPU
    if target <= 0:
        raise TetgenError(
            f"no tet of region {from_region} overlaps label {label}: nothing to assign"
        )
    if off_skin:
        inner = (face_adjacency(mesh.elems, mesh.nodes.shape[0]).neighbor[cand] >= 0).all(axis=1)
        cand, frac, vol = cand[inner], frac[inner], vol[inner]
    # richest first, ties in tet order: the first tets whose volume reaches the target
    order = np.lexsort((cand, -frac))
    cum = np.cumsum(vol[order])
    k = int(np.searchsorted(cum, target))
    # the last tet is taken when that brings the total nearer the target
    if k < cum.size and (k == 0 or cum[k] - target < target - cum[k - 1]):
        k += 1
    chosen = cand[order[:k]]
    regions = mesh.elem_regions.copy()
    regions[chosen] = region
    out = TetMesh(
        mesh.nodes, mesh.elems, regions, mesh.boundary, mesh.boundary_markers, meta=mesh.meta
    )
    labels_ml = float(np.count_nonzero(np.asarray(labels.data) == label)) * labels.voxel_volume_ml
    mesh_ml = float(vol[order[:k]].sum()) / ML
    overlap = float(np.sum(vol[order[:k]] * frac[order[:k]])) / ML
    stats = {
        "labels_ml": round(labels_ml, 3),
        "meshable_ml": round(target / ML, 3),
        "mesh_ml": round(mesh_ml, 3),
        "threshold": round(float(frac[order[k - 1]]) if k else 1.0, 4),
        "dice": round(2.0 * overlap / (mesh_ml + labels_ml), 4),
    }
    log.info(
        "label %d: %d tets assigned to region %d (shares >= %.2f): %.1f mL of %.1f meshable "
        "(%.1f labelled), Dice %.3f",
        label, k, region, stats["threshold"], mesh_ml, target / ML, labels_ml, stats["dice"],
    )  # fmt: skip
    return out, stats


def region_dice(mesh: TetMesh, labels: Volume, region: int, label: int | None = None) -> float:
    """Dice of the mesh's tets of a region against a label, by volume.

    ``2 |M and L| / (|M| + |L|)`` with ``|M and L|`` the region's tet volumes times their
    label share (:func:`label_fractions`) and ``|L|`` all voxels of the label.

    Parameters
    ----------
    mesh : TetMesh
    labels : Volume
    region : int
        Region id of the mesh.
    label : int, optional
        Label value (default the region id).
    """
    region = int(region)
    label = region if label is None else int(label)
    sel = np.flatnonzero(mesh.elem_regions == region)
    labels_ml = float(np.count_nonzero(np.asarray(labels.data) == label)) * labels.voxel_volume_ml
    vol = np.abs(mesh.volumes[sel])
    frac = label_fractions(mesh, labels, label, sel)
    mesh_ml = float(vol.sum()) / ML
    if mesh_ml + labels_ml == 0:
        return 0.0
    return 2.0 * float(np.sum(vol * frac)) / ML / (mesh_ml + labels_ml)


def mesh_bone_lattice(surfaces: ThoraxSurfaces, labels: Volume, spacing: float) -> np.ndarray:
    """:func:`bone_lattice` of :data:`meshgen.labels.BONE` kept inside the skin and outside
    every organ surface of ``surfaces`` (metres)."""
    keep = [(surfaces.thorax, surfaces.implicit["thorax"], True)]
    for s in surfaces.organs:
        keep.append((s, surfaces.implicit.get(s.name), False))
    return bone_lattice(labels, L.BONE, spacing, keep)
