"""Forward and inverse tetrahedral meshes through TetGen (the ``tetgen`` package).

* :func:`tetrahedralize` meshes a thorax surface with inner organ surfaces as regions:
  region id per tet (the label values), facet markers carried to the boundary faces
  (skin 0, electrode ``k``), per-region maximum volume, TetGen's quality bounds.
* :func:`build_forward_mesh` = that + :func:`meshgen.improve.improve_mesh`;
  :func:`build_inverse_mesh` does the same for the thorax alone; :func:`build_meshes`
  makes both from :class:`~meshgen.surface.ThoraxSurfaces`.

TetGen runs in a forked child process: on some invalid inputs it corrupts its heap and
aborts, which would otherwise kill the caller. The child's C-level stdout (TetGen's
``-V`` report) is captured through a file descriptor and returned.

TetGen is AGPL-licensed; it is used through the separately installed ``tetgen`` package.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from meshgen import labels as L
from meshgen.childproc import ForkedCall
from meshgen.errors import SurfaceError, TetgenError
from meshgen.improve.pipeline import improve_mesh, orient_positive
from meshgen.regions import (
    BLOOD,
    BLOOD_NAME,
    DEFAULT_REGIONS,
    REGION_GROUPS,
    clear_crop_ends,
    drop_small_pieces,
)
from meshgen.sizes import MeshSizes, get_sizes
from meshgen.surface.extract import ThoraxMaskJob, check_surfaces, extract_surfaces
from meshgen.surface.field import ImplicitSurface
from meshgen.tetra.bone import assign_label_region, mesh_bone_lattice
from meshgen.tetra.run import capture_c_stdout, interior_point, run_tetgen, surface_components
from meshgen.tetra.split import split_region
from meshgen.types import ML, TetMesh, TriSurface, Volume
from solver.topology import face_adjacency, face_keys

__all__ = [
    "ThoraxMeshes",
    "build_forward_mesh",
    "build_inverse_mesh",
    "build_meshes",
    "capture_c_stdout",
    "interior_point",
    "mesh_labels",
    "split_blood",
    "tetrahedralize",
    "volume_comparison",
]

log = logging.getLogger(__name__)

#: TetGen facet marker = surface marker + offset (TetGen's 0 means "no marker").
SKIN_OFFSET = 1
#: Facet marker of an organ surface = offset + region id.
ORGAN_OFFSET = 1000
#: Refuse runs that would make more tets than this (memory and time guard).
MAX_TETS = 5_000_000


def tetrahedralize(
    thorax: TriSurface,
    organs: Sequence[TriSurface] = (),
    organ_regions: Sequence[int] | None = None,
    *,
    max_volume: dict[int, float] | None = None,
    radius_edge: float = 1.4,
    min_dihedral: float = 8.0,
    tissue_region: int = L.SOFT_TISSUE,
    verbose_report: bool = False,
    interior_points: np.ndarray | None = None,
    meanwhile: Callable[[], None] | None = None,
) -> tuple[TetMesh, str]:
    """Tetrahedralise the thorax with the organs as regions.

    Parameters
    ----------
    thorax : TriSurface
        Closed outer surface (metres); its ``markers`` (0 skin, k electrode k) are carried
        to ``TetMesh.boundary_markers``.
    organs : sequence of TriSurface
        Closed surfaces strictly inside the thorax, not touching each other.
    organ_regions : sequence of int, optional
        Region id of each organ; by default from the surface names
        (``"right_lung"`` -> 2, ``"left_lung"`` -> 3, ``"bone"`` -> 4).
    max_volume : dict, optional
        Maximum tet volume in m^3 per region id; regions not listed are unconstrained.
    radius_edge, min_dihedral : float
        TetGen's ``-q`` bounds (ratio, degrees).
    tissue_region : int
        Region id of the space between the thorax and the organs.
    verbose_report : bool
        Run TetGen with ``V`` and return its full report (otherwise ``Q``).
    interior_points : ndarray of shape (n, 3), optional
        Points (metres) strictly inside the thorax, off every surface, that TetGen keeps
        as vertices (the bone lattice, :mod:`meshgen.tetra.bone`).
    meanwhile : callable, optional
        Called while TetGen runs in its child process (:func:`run_tetgen`), e.g. the
        surface check; its exception comes before any error of this function.

    Returns
    -------
    TetMesh, str
        The mesh (positively oriented tets, outer boundary with markers) and TetGen's
        console output.

    Raises
    ------
    TetgenError
        TetGen failed or crashed, a region got no tets, or the sizes ask for too many tets.
    """
    try:
        points, faces, markers, regions, switches = _tetgen_input(
            thorax, organs, organ_regions, max_volume, radius_edge, min_dihedral,
            tissue_region, verbose_report, interior_points,
        )  # fmt: skip
    except Exception:
        if meanwhile is not None:
            meanwhile()  # a failed surface check explains more than what follows from it
        raise
    t0 = time.perf_counter()
    nodes, elems, attr, tri, tri_m, text = run_tetgen(
        points, faces, markers, regions, switches, meanwhile=meanwhile
    )
    return _tetgen_output(nodes, elems, attr, tri, tri_m, text, regions, switches, t0)


def _tetgen_input(
    thorax, organs, organ_regions, max_volume, radius_edge, min_dihedral, tissue_region,
    verbose_report, interior_points,
):  # fmt: skip
    """TetGen's points, facets, facet markers, region seeds and switches (see
    :func:`tetrahedralize`)."""
    if organ_regions is None:
        by_name = {v: k for k, v in L.NAMES.items()}
        try:
            organ_regions = [by_name[s.name] for s in organs]
        except KeyError as exc:
            raise TetgenError(f"no region id for organ surface {exc}; pass organ_regions") from None
    organ_regions = [int(r) for r in organ_regions]
    if len(organ_regions) != len(organs):
        raise TetgenError(f"{len(organs)} organ surfaces but {len(organ_regions)} region ids")
    max_volume = dict(max_volume or {})
    total = abs(thorax.enclosed_volume)
    min_vol = min(max_volume.values(), default=np.inf)
    if total / min_vol > MAX_TETS:
        raise TetgenError(
            f"a maximum tet volume of {min_vol / ML:.3g} mL would give more than "
            f"{total / min_vol:.3g} tets for a {total / ML:.0f} mL thorax (limit {MAX_TETS}); "
            "use larger volumes"
        )
    surfaces = [thorax, *organs]
    offsets = np.cumsum([0] + [s.points.shape[0] for s in surfaces])
    points = np.concatenate([s.points for s in surfaces])
    faces = np.concatenate([s.faces + o for s, o in zip(surfaces, offsets, strict=False)])
    if interior_points is not None and len(interior_points):
        # vertices of no facet: TetGen inserts them and keeps them
        points = np.concatenate([points, np.asarray(interior_points, dtype=np.float64)])
    markers = np.concatenate(
        [thorax.markers + SKIN_OFFSET]
        + [
            np.full(s.faces.shape[0], ORGAN_OFFSET + r)
            for s, r in zip(organs, organ_regions, strict=True)
        ]
    )
    pieces = [
        (p, r) for s, r in zip(organs, organ_regions, strict=True) for p in surface_components(s)
    ]
    regions = [
        (r, interior_point(p, [q for q, _ in pieces if q is not p]), max_volume.get(r, 0.0))
        for p, r in pieces
    ]
    regions.append(
        (
            tissue_region,
            interior_point(thorax, [p for p, _ in pieces]),
            max_volume.get(tissue_region, 0.0),
        )
    )
    switches = f"pq{radius_edge:g}/{min_dihedral:g}aA" + ("V" if verbose_report else "Q")
    return points, faces, markers, regions, switches


def _tetgen_output(nodes, elems, attr, tri, tri_m, text, regions, switches, t0):
    """The :class:`TetMesh` from TetGen's output: regions checked, tets oriented, boundary
    faces with their facet markers."""
    log.info(
        "TetGen -%s: %d nodes, %d tets in %.2f s",
        switches,
        nodes.shape[0],
        elems.shape[0],
        time.perf_counter() - t0,
    )
    if elems.shape[0] == 0:
        raise TetgenError(f"TetGen made no tets from the surfaces: {text.strip()[-300:]}")
    elem_regions = np.rint(attr).astype(np.int64)
    expected = {r for r, _, _ in regions}
    got = set(np.unique(elem_regions).tolist())
    if got != expected:
        raise TetgenError(
            f"TetGen regions {sorted(got)} differ from the seeded regions "
            f"{sorted(expected)}: a surface is not closed or surfaces overlap"
        )
    elems = orient_positive(nodes, elems)
    boundary, _, _ = face_adjacency(elems, nodes.shape[0]).boundary()
    n = nodes.shape[0]
    key = face_keys(boundary, n)
    tkey = face_keys(tri, n)
    order = np.argsort(tkey)
    pos = np.clip(np.searchsorted(tkey[order], key), 0, tkey.size - 1)
    found = tkey[order][pos] == key
    bmark = tri_m[order][pos] - SKIN_OFFSET
    if not found.all() or np.any(bmark < 0) or np.any(bmark >= ORGAN_OFFSET - SKIN_OFFSET):
        raise TetgenError(
            "TetGen's boundary faces do not all come from the thorax surface; "
            "an organ surface probably touches the skin"
        )
    mesh = TetMesh(nodes, elems, elem_regions, boundary, bmark, meta={"tetgen_switches": switches})
    return mesh, text


def _region_volumes(sizes: MeshSizes, organ_regions: Sequence[int]) -> dict[int, float]:
    """Maximum tet volume (m^3) per region: soft tissue, lungs, heart, bone each their own."""
    return {int(r): sizes.volume_of(int(r)) * ML for r in (L.SOFT_TISSUE, *organ_regions)}


def build_forward_mesh(
    thorax: TriSurface,
    organs: Sequence[TriSurface],
    organ_regions: Sequence[int] | None = None,
    *,
    sizes: str | MeshSizes = "default",
    improve: bool = True,
    check: bool = True,
    interior_points: np.ndarray | None = None,
    checked_before: tuple[TriSurface, Sequence[TriSurface]] | None = None,
) -> TetMesh:
    """The forward mesh: thorax with the organs (lungs) as regions, improved.

    Parameters
    ----------
    thorax : TriSurface
        Skin (metres), markers 0 or electrode numbers.
    organs : sequence of TriSurface
        Lung surfaces (and any other inner region).
    organ_regions : sequence of int, optional
        Region ids; by default from the names.
    sizes : str or MeshSizes
        Preset name or sizes (volumes and TetGen bounds are used here).
    improve : bool
        Run :func:`meshgen.improve.improve_mesh` after TetGen.
    check : bool
        Check the surfaces first (:func:`meshgen.surface.check_surfaces`): TetGen
        crashes or fails on intersecting surfaces, this says which and where.
    interior_points : ndarray, optional
        Extra vertices (metres) inside the thorax (:func:`tetrahedralize`).
    checked_before : (TriSurface, sequence of TriSurface), optional
        The thorax and organs these were made from by a local change (e.g. imprinting
        electrodes) that passed the check: triangle pairs unchanged in both are not
        tested for intersections again (``check_surfaces(unchanged_from=)``).

    Raises
    ------
    SurfaceError
        A surface is open, inside out, self-intersecting, or the surfaces intersect.
    TetgenError
        TetGen failed, or the sizes cannot be met.

    Examples
    --------
    >>> import pyvista as pv
    >>> def sphere(r, c=(0, 0, 0), name=""):
    ...     s = pv.Icosphere(radius=r, center=c, nsub=3)
    ...     return TriSurface(s.points, s.faces.reshape(-1, 4)[:, 1:], name=name)
    >>> outer = sphere(0.1, name="thorax")
    >>> lungs = [sphere(0.03, (0.04, 0, 0), "right_lung"), sphere(0.03, (-0.04, 0, 0), "left_lung")]
    >>> m = build_forward_mesh(outer, lungs, sizes="coarse")
    >>> sorted(set(m.elem_regions.tolist()))
    [1, 2, 3]
    """
    sizes = get_sizes(sizes)
    organs = list(organs)
    if organ_regions is None:
        by_name = {v: k for k, v in L.NAMES.items()}
        organ_regions = [by_name.get(s.name, -1) for s in organs]
        if -1 in organ_regions:
            raise TetgenError("organ surfaces need names from meshgen.labels or organ_regions")
    # the check runs here while TetGen works in its child (its error still comes first)
    mesh, _ = tetrahedralize(
        thorax, organs, organ_regions,
        max_volume=_region_volumes(sizes, organ_regions),
        radius_edge=sizes.radius_edge, min_dihedral=sizes.min_dihedral,
        interior_points=interior_points,
        meanwhile=(
            partial(check_surfaces, thorax, organs, unchanged_from=checked_before)
            if check
            else None
        ),
    )  # fmt: skip
    return _improved(mesh, improve, "forward")


def build_inverse_mesh(
    thorax: TriSurface,
    *,
    sizes: str | MeshSizes = "default",
    improve: bool = True,
    check: bool = True,
) -> TetMesh:
    """The inverse (reconstruction) mesh: the thorax alone, coarse, one region (soft tissue).

    ``thorax`` should be a remeshing of the forward skin at the inverse resolution
    (:attr:`ThoraxSurfaces.inverse_thorax`), not the forward surface itself, so that the
    two meshes share no nodes (no inverse crime). Raises as :func:`build_forward_mesh`.
    """
    sizes = get_sizes(sizes)
    mesh, _ = tetrahedralize(
        thorax, [], [], max_volume={L.SOFT_TISSUE: sizes.inverse_volume * ML},
        radius_edge=sizes.radius_edge, min_dihedral=sizes.min_dihedral,
        meanwhile=partial(check_surfaces, thorax, []) if check else None,
    )  # fmt: skip
    return _improved(mesh, improve, "inverse")


def _improved(mesh: TetMesh, improve: bool, what: str) -> TetMesh:
    if not improve:
        return mesh
    t0 = time.perf_counter()
    out, stats = improve_mesh(mesh)
    log.info(
        "%s mesh improved in %.2f s: %d -> %d tets off target (%d nodes moved, "
        "%d edge collapses, %d edge removals, %d face flips, %d caps)",
        what,
        time.perf_counter() - t0,
        stats.bad_before,
        stats.bad_after,
        stats.moved_nodes,
        stats.edge_collapses,
        stats.edge_removals,
        stats.face_flips,
        stats.caps_removed,
    )
    return TetMesh(
        out.nodes,
        out.elems,
        out.elem_regions,
        out.boundary,
        out.boundary_markers,
        meta={**out.meta, "improve": stats.__dict__},
    )


def build_meshes(surfaces, *, sizes: str | MeshSizes = "default", improve: bool = True):
    """Forward and inverse meshes from :class:`~meshgen.surface.ThoraxSurfaces`.

    Returns
    -------
    (TetMesh, TetMesh)
        ``(forward, inverse)``.
    """
    if not surfaces.organs:
        raise SurfaceError("no organ surfaces: the forward mesh needs the lungs")
    fwd = build_forward_mesh(
        surfaces.thorax, surfaces.organs, surfaces.organ_regions, sizes=sizes, improve=improve
    )
    inv = build_inverse_mesh(surfaces.inverse_thorax, sizes=sizes, improve=improve)
    return split_blood(fwd, surfaces), inv


def _blood_share(surfaces, region: int) -> float:
    """Fraction of the blood labels that are ``region`` (heart or vessels)."""
    seg = surfaces.segmented_volumes
    return seg[L.NAMES[region]] / sum(seg[L.NAMES[o]] for o in BLOOD)


def split_blood(mesh: TetMesh, surfaces) -> TetMesh:
    """The forward mesh with its blood region split into heart and great vessels.

    When :func:`~meshgen.surface.extract.extract_surfaces` made one blood surface (both
    organs chosen, :data:`meshgen.regions.BLOOD`), its tets (region ``heart``) are given to
    the vessels by the labels (:func:`meshgen.tetra.split.split_region` on the two smoothed
    masks), the vessels taking their share of the blood labels; otherwise ``mesh`` as is.
    """
    if BLOOD_NAME not in surfaces.implicit:
        return mesh
    first, second = BLOOD
    out, _ = split_region(
        mesh, first, surfaces.implicit[L.NAMES[first]].primary,
        surfaces.implicit[L.NAMES[second]].primary, second, _blood_share(surfaces, second),
    )  # fmt: skip
    return out


@dataclass(frozen=True, eq=False)
class ThoraxMeshes:
    """Everything :func:`mesh_labels` makes.

    Attributes
    ----------
    surfaces : ThoraxSurfaces
        The surfaces both meshes were built from.
    forward, inverse : TetMesh
        Forward mesh (lungs as regions 2 and 3) and inverse mesh (region 1 only), metres.
    timings : dict
        Seconds per stage (``surfaces``, ``prepare_surfaces``, ``forward``, ``inverse``;
        the inverse mesh is made in parallel with the forward one, ``inverse`` is the wait
        for it after the forward mesh).
    organ_volumes : dict
        Per organ other than the lungs (``--regions``): ``labels_ml`` (the segmentation),
        ``crop_ends_ml`` (within a skin edge of where the image cuts the body),
        ``dropped_ml`` (pieces below ``min_piece_ml``), ``smoothed_ml`` (the smoothed mask)
        and ``cleared_ml`` (after the gap to skin, lungs and other organs, and the heart's
        and vessels' growth back into soft tissue; as one blood surface: their share of
        it), mL; ``grown_mm``: that growth.
    """

    surfaces: object
    forward: TetMesh
    inverse: TetMesh
    timings: dict[str, float] = field(default_factory=dict)
    organ_volumes: dict[str, dict[str, float]] = field(default_factory=dict)


def _drop_small_surface_pieces(surfaces, min_ml: float):
    """Drop closed pieces of non-lung organ surfaces that enclose less than ``min_ml``.

    The gap to skin and lungs can cut a rib into bits that the voxel rule
    (:func:`meshgen.regions.drop_small_pieces`) did not see.
    """
    organs, regions = [], []
    for s, r in zip(surfaces.organs, surfaces.organ_regions, strict=True):
        if r in REGION_GROUPS["lungs"]:
            organs.append(s)
            regions.append(r)
            continue
        pieces = surface_components(s)
        keep = [p for p in pieces if abs(p.enclosed_volume) / ML >= min_ml]
        if len(keep) < len(pieces):
            lost = sum(abs(p.enclosed_volume) for p in pieces if p not in keep) / ML
            log.info(
                "%s surface: dropped %d of %d pieces below %.2g mL after the gaps (%.2f mL)",
                s.name,
                len(pieces) - len(keep),
                len(pieces),
                min_ml,
                lost,
            )
        if not keep:
            log.warning("%s: nothing left after the gaps and the piece rule; not meshed", s.name)
            continue
        faces = np.concatenate([p.faces for p in keep])
        used = np.unique(faces)
        remap = np.full(s.points.shape[0], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        organs.append(TriSurface(s.points[used], remap[faces], name=s.name))
        regions.append(r)
    return dataclasses.replace(surfaces, organs=tuple(organs), organ_regions=tuple(regions))


def _organ_volumes(surfaces, dropped: dict, cropped: dict) -> dict[str, dict[str, float]]:
    """Volumes of the non-lung organs at each step from the labels to the cleared surface."""
    # the label volumes extract_surfaces counted in these labels (no second count of them)
    segmented = surfaces.segmented_volumes
    out: dict[str, dict[str, float]] = {}
    blood = surfaces.implicit.get(BLOOD_NAME)
    for name, stats in dropped.items():
        implicit = surfaces.implicit[name]
        smoothed = ImplicitSurface([(implicit.primary, 1.0, 0.0)]).volume()
        region = next(k for k, v in L.NAMES.items() if v == name)
        share = 1.0
        if blood is not None and region in BLOOD:
            # heart and vessels as one blood surface: its gaps and growth, their share
            implicit, share = blood, _blood_share(surfaces, region)
        out[name] = {
            "labels_ml": round(segmented[name] + stats["dropped_ml"] + cropped.get(name, 0.0), 3),
            "crop_ends_ml": cropped.get(name, 0.0),
            "dropped_ml": stats["dropped_ml"],
            "smoothed_ml": round(smoothed / 1000.0, 3),
            "cleared_ml": round(share * implicit.volume() / 1000.0, 3),
            # how far it grew back into soft tissue (extract_surfaces: RESTORES_VOLUME)
            "grown_mm": round(max(0.0, -float(implicit.terms[0][2])), 3),
        }  # fmt: skip
    return out


def mesh_labels(
    labels: Volume,
    sizes: str | MeshSizes = "default",
    *,
    improve: bool = True,
    prepare_surfaces: Callable[[Any], Any] | None = None,
    organs: Sequence[int] = DEFAULT_REGIONS,
    thorax_mask: ThoraxMaskJob | None = None,
) -> ThoraxMeshes:
    """Label volume to forward and inverse tet meshes (surfaces, TetGen, improvement).

    Parameters
    ----------
    labels : Volume
        :mod:`meshgen.labels` values, voxel-to-RAS-mm affine.
    sizes : str or MeshSizes
        Preset name (``"coarse"``, ``"default"``, ``"ultra-fine"``) or sizes.
    improve : bool
        Run the mesh improvement after TetGen.
    prepare_surfaces : callable, optional
        Applied to the :class:`~meshgen.surface.ThoraxSurfaces` before TetGen and
        returning new ones, e.g. imprinting electrodes
        (:func:`meshgen.electrodes.imprint_thorax_surfaces`).
    organs : sequence of int
        Organ labels meshed as regions (:func:`meshgen.regions.parse_regions`); the lungs
        by default. Heart, vessels and bone get their own edge length, tet volume and a
        gap to the skin and the lungs (``sizes.gap_of``); their pieces below
        ``sizes.min_piece_ml`` are dropped. Heart and vessels chosen together are one
        blood surface, its tets split between them by the labels (:func:`split_blood`).
        The inverse mesh never has organs.
    thorax_mask : ThoraxMaskJob, optional
        The thorax mask started before (:func:`~meshgen.surface.extract.start_thorax_mask`),
        for :func:`~meshgen.surface.extract.extract_surfaces` (which checks it was made
        from these labels' body).

    Raises
    ------
    SurfaceError, TetgenError
        Missing lungs, surfaces that cannot be made valid, sizes TetGen cannot meet.
    """

    sizes = get_sizes(sizes)
    organs = tuple(int(o) for o in organs)
    t0 = time.perf_counter()
    # bone as tets (sizes.bone_spacing): no bone surface, its tets taken from the labels
    tet_bone = L.BONE in organs and sizes.bone_spacing > 0
    with_surface = tuple(o for o in organs if not (tet_bone and o == L.BONE))
    cleaned, cropped = clear_crop_ends(labels, with_surface, sizes.thorax_edge)
    cleaned, dropped = drop_small_pieces(cleaned, with_surface, sizes.min_piece_ml)
    surfaces = extract_surfaces(cleaned, sizes, organs=with_surface, thorax_mask=thorax_mask)
    organ_volumes = _organ_volumes(surfaces, dropped, cropped)
    if dropped:
        surfaces = _drop_small_surface_pieces(surfaces, sizes.min_piece_ml)
    t1 = time.perf_counter()
    timings = {"surfaces": t1 - t0}
    checked = surfaces
    if prepare_surfaces is not None:
        surfaces = prepare_surfaces(surfaces)
        timings["prepare_surfaces"] = time.perf_counter() - t1
        t1 = time.perf_counter()
    # extract_surfaces has checked its surfaces; prepared (e.g. imprinted) ones are new,
    # made from those by local changes: what they kept needs no second intersection test
    check = prepare_surfaces is not None
    extracted = (checked.thorax, checked.organs) if check else None
    lattice = mesh_bone_lattice(surfaces, labels, sizes.bone_spacing) if tet_bone else None
    # The inverse mesh is independent of the forward one: a forked child makes it meanwhile
    # (the same mesh as made here; "inverse" is then the time waited for it afterwards).
    with ForkedCall(
        build_inverse_mesh, surfaces.inverse_thorax, sizes=sizes, improve=improve, check=check
    ) as inverse:
        fwd = build_forward_mesh(
            surfaces.thorax, surfaces.organs, surfaces.organ_regions, sizes=sizes,
            improve=improve, check=check, interior_points=lattice, checked_before=extracted,
        )  # fmt: skip
        fwd = split_blood(fwd, surfaces)
        if tet_bone:
            fwd, organ_volumes[L.NAMES[L.BONE]], surfaces = _bone_tets(fwd, labels, surfaces)
        t2 = time.perf_counter()
        inv = inverse.result()
    t3 = time.perf_counter()
    timings.update(forward=t2 - t1, inverse=t3 - t2)
    return ThoraxMeshes(
        surfaces=surfaces, forward=fwd, inverse=inv, timings=timings, organ_volumes=organ_volumes
    )


def _bone_tets(fwd: TetMesh, labels: Volume, surfaces):
    """``fwd`` with its bone tets (:func:`meshgen.tetra.bone.assign_label_region`), the
    bone's volume chain for :attr:`ThoraxMeshes.organ_volumes` and the surfaces with the
    bone's label volume among their ``segmented_volumes``."""
    fwd, stats = assign_label_region(fwd, labels, L.BONE, from_region=L.SOFT_TISSUE)
    chain = {
        "labels_ml": stats["labels_ml"], "crop_ends_ml": 0.0, "dropped_ml": 0.0,
        # the labels inside the soft tissue (not in the lungs or heart, not cut by the skin)
        "smoothed_ml": stats["meshable_ml"], "cleared_ml": stats["meshable_ml"],
        "grown_mm": 0.0, "dice": stats["dice"], "threshold": stats["threshold"],
    }  # fmt: skip
    seg = {**surfaces.segmented_volumes, L.NAMES[L.BONE]: stats["labels_ml"]}
    return fwd, chain, dataclasses.replace(surfaces, segmented_volumes=seg)


def volume_comparison(meshes: ThoraxMeshes) -> dict[str, dict[str, float]]:
    """Mesh volumes against the segmented ones (mL and relative difference).

    Returns ``{name: {"segmented_ml", "mesh_ml", "relative"}}`` for ``thorax`` (forward
    mesh), ``inverse_thorax`` and each organ region of the forward mesh. Heart, vessels
    and bone also get ``cleared_ml`` and ``relative_cleared``: against the mask after the
    gap to skin and lungs (``relative`` is against the labels, so it includes the gap).
    """
    seg = meshes.surfaces.segmented_volumes  # type: ignore[attr-defined]
    fwd, inv = meshes.forward, meshes.inverse
    vol_f = np.abs(fwd.volumes)
    out: dict[str, dict[str, float]] = {}

    def entry(name: str, segmented: float, mesh_ml: float) -> None:
        out[name] = {
            "segmented_ml": round(float(segmented), 3),
            "mesh_ml": round(float(mesh_ml), 3),
            "relative": round(float(mesh_ml / segmented - 1.0), 5),
        }

    entry("thorax", seg["thorax"], vol_f.sum() / ML)
    entry("inverse_thorax", seg["thorax"], np.abs(inv.volumes).sum() / ML)
    for name, region in zip(L.NAMES.values(), L.NAMES.keys(), strict=True):
        if name in seg and region != L.SOFT_TISSUE:
            entry(name, seg[name], vol_f[fwd.elem_regions == region].sum() / ML)
    for name, v in meshes.organ_volumes.items():
        if name in out:
            # the labels before small pieces were dropped: what the user segmented
            out[name]["segmented_ml"] = v["labels_ml"]
            out[name]["relative"] = round(out[name]["mesh_ml"] / v["labels_ml"] - 1.0, 5)
            out[name]["cleared_ml"] = v["cleared_ml"]
            out[name]["relative_cleared"] = round(out[name]["mesh_ml"] / v["cleared_ml"] - 1.0, 5)
    return out
