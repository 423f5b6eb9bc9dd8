"""Genus of the region surfaces: the check that lungs (and the heart) are spheres.

Masks are kept free of tunnels where they are smoothed
(:func:`meshgen.surface.field.smoothed_mask` with ``genus_zero``, which plugs them with
:func:`meshgen.segment.topology.fill_handles`); :func:`check_genus` then verifies the
triangulated surfaces and refuses a lung or heart surface with a handle, naming the
region and where the handle is. Other regions (bone: a vertebra has its canal) are
reported, never repaired. :func:`region_genus` reads the genus of every region boundary
of a tetrahedral mesh, the final word (what TetGen made of the surfaces).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

import numpy as np

from meshgen import labels as L
from meshgen.errors import SegmentationError, SurfaceError
from meshgen.segment.topology import fill_handles, mask_topology
from meshgen.surface.field import ImplicitSurface, SmoothedMask
from meshgen.surface.topology import component_genus
from meshgen.types import TetMesh, TriSurface
from solver.topology import face_adjacency

__all__ = [
    "GENUS_ZERO_REGIONS",
    "check_genus",
    "cut_handles",
    "handle_location",
    "region_genus",
    "topology_record",
]

#: Regions whose surfaces must be spheres topologically (one piece, genus 0).
GENUS_ZERO_REGIONS: tuple[int, ...] = (L.RIGHT_LUNG, L.LEFT_LUNG, L.HEART)


def handle_location(implicit: ImplicitSurface, step: float) -> str:
    """Where a tunnel of ``implicit`` is: ``"near RAS (x, y, z) mm"`` or a reason.

    The level set is sampled on a grid of ``step`` mm and the smallest closing that plugs a
    tunnel of it (:func:`~meshgen.segment.topology.fill_handles`) gives the place.
    """
    values, origin = implicit.sample_grid(step, margin=2.0 * step)

    def to_ras(ijk: np.ndarray) -> np.ndarray:
        return origin + step * ijk

    try:
        _, plugs = fill_handles(values > 0, name=implicit.name, where=to_ras)
    except SegmentationError as exc:
        return f"(not located: {exc})"
    if not plugs:
        return f"not seen on a {step:g} mm grid (the triangulation made it)"
    x = to_ras(np.asarray([plugs[0].index]))[0]
    return f"near RAS ({x[0]:.1f}, {x[1]:.1f}, {x[2]:.1f}) mm"


def cut_handles(implicit: ImplicitSurface) -> tuple[ImplicitSurface, list[dict]]:
    """``implicit`` with the handles its other terms cut into its (genus-0) primary mask.

    The lungs are intersected with "clearance inside the skin" and "outside the other
    lung": where a thin sheet of lung lies within the clearance, the intersection takes a
    window out of it and leaves a frame, a handle. Filling it would break the clearance,
    so the frame is *cut*: a tunnel of the complement is plugged
    (:func:`~meshgen.segment.topology.fill_handles` on the outside, on the primary mask's
    grid), which removes the thinnest bridge of the organ, and the primary mask is zeroed
    there. Returns the new surface and one record per cut (``stage`` ``"cut"``).
    """
    m = implicit.primary
    values = m.values
    repairs: list[dict] = []
    voxel_ml = abs(float(np.linalg.det(m.affine[:3, :3]))) / 1000.0
    for _ in range(3):
        # the surface keeps these voxels: its volume (the mesh report) reads them again
        idx, ok = implicit.inside_voxels()
        inside = np.zeros(values.shape, dtype=bool)
        inside[tuple(idx.T)] = ok
        if mask_topology(inside).handles <= 0:
            break
        outside, plugs = fill_handles(~inside, name=f"outside of the {implicit.name}")
        cut = inside & outside
        values = values.copy()
        values[cut] = 0.0
        for h in plugs:
            x = m.affine[:3, :3] @ np.asarray(h.index) + m.affine[:3, 3]
            repairs.append(
                {
                    "stage": "cut",
                    "location_mm": [round(float(v), 1) for v in x],
                    "volume_ml": round(h.voxels * voxel_ml, 4),
                    "radius_mm": round(h.radius * float(np.abs(m.affine[:3, :3]).max()), 2),
                }
            )
        new = SmoothedMask(values, m.affine, m.sigma, m.volume_ml, m.repairs)
        implicit = ImplicitSurface(
            [(new, *implicit.terms[0][1:]), *implicit.terms[1:]], implicit.name
        )
        m = new
    return implicit, repairs


def check_genus(
    surfaces: Sequence[TriSurface],
    regions: Sequence[int],
    *,
    implicit: Mapping[str, ImplicitSurface] | None = None,
    masks: Mapping[int, SmoothedMask] | None = None,
    edge: float = 5.0,
    several: Collection[str] = (),
) -> dict[str, dict]:
    """Genus of each organ surface; refuse lungs and heart with a handle.

    Parameters
    ----------
    surfaces : sequence of TriSurface
        Closed organ surfaces.
    regions : sequence of int
        Region id (label) of each.
    implicit : mapping, optional
        Reference surface per name, to locate a handle.
    masks : mapping, optional
        Smoothed mask per region, whose ``repairs`` (plugged tunnels) are recorded.
    edge : float
        Grid step (mm) for locating a handle.
    several : collection of str
        Names of genus-0 surfaces that may have several pieces, each of genus 0 (the blood
        surface: vessel pieces the lungs' gap cut off the heart).

    Returns
    -------
    dict
        ``{name: {"genus": [per piece], "repairs": [plugs]}}``.

    Raises
    ------
    SurfaceError
        A lung or heart surface has more than one piece or a handle.
    """
    out: dict[str, dict] = {}
    for s, r in zip(surfaces, regions, strict=True):
        name = s.name or L.NAMES.get(int(r), f"label_{r}")
        genus = component_genus(s.faces)
        repairs = list(masks[r].repairs) if masks is not None and r in masks else []
        out[name] = {"genus": [int(g) for g in genus], "repairs": repairs}
        one_piece = genus.size == 1 or name in several
        if int(r) not in GENUS_ZERO_REGIONS or (one_piece and not np.any(genus > 0)):
            continue
        if not one_piece:
            raise SurfaceError(f"the {name} surface has {genus.size} pieces; a {name} is one")
        where = handle_location(implicit[name], edge) if implicit and name in implicit else ""
        raise SurfaceError(
            f"the {name} surface has genus {int(genus.max())} (a tunnel through it) {where}; "
            f"a {name.replace('_', ' ')} has none: check the segmentation there"
        )
    return out


def region_genus(mesh: TetMesh) -> dict[str, list[int] | str]:
    """Genus of each piece of every region's boundary in a tet mesh, by region name.

    A boundary with an edge of more than two faces (tets of the region touching along an
    edge only) has no genus; its entry says so.

    Examples
    --------
    >>> elems = np.array([[0, 1, 2, 3]])
    >>> m = TetMesh(np.eye(4, 3), elems, np.array([2]), np.zeros((0, 3), int), np.zeros(0, int))
    >>> region_genus(m)
    {'right_lung': [0]}
    """
    out: dict[str, list[int] | str] = {}
    n = mesh.nodes.shape[0]
    for r in np.unique(mesh.elem_regions):
        faces, _, _ = face_adjacency(mesh.elems[mesh.elem_regions == r], n).boundary()
        name = L.NAMES.get(int(r), f"region_{int(r)}")
        try:
            out[name] = [int(g) for g in component_genus(faces)]
        except ValueError as exc:
            out[name] = f"non-manifold boundary: {exc}"
    return out


def topology_record(surfaces, forward: TetMesh) -> dict[str, dict]:
    """What ``quality.json`` keeps of the topology: genus and repairs per organ surface
    (:attr:`~meshgen.surface.ThoraxSurfaces.topology`) and the genus of every region
    boundary of the forward mesh (:func:`region_genus`)."""
    return {
        "surfaces": dict(getattr(surfaces, "topology", {})),
        "forward_regions": region_genus(forward),
    }
