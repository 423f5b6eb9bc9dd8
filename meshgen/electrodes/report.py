"""Checks and numbers for imprinted electrodes (what the issue asks to be shown).

:func:`electrode_report` measures, on the imprinted surface itself: electrode areas
against the requested shape (largest relative error, coefficient of variation), centre
spacing along each ring's perimeter, centre distance to the surface, the smallest gap
between two electrodes (and whether any share a vertex), that every electrode is one
simply connected patch, outline fidelity, and triangle angles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from meshgen.electrodes.geometry import closest_point_on_surface
from meshgen.electrodes.imprint import ElectrodeInfo
from meshgen.electrodes.perimeter import perimeter_at
from meshgen.electrodes.tri2d import triangle_min_angles
from meshgen.types import TriSurface
from solver.topology import TRI_EDGES, face_keys

__all__ = ["ElectrodeReport", "electrode_report", "ring_spacing"]


@dataclass
class ElectrodeReport:
    """Electrode figures of merit; lengths in metres, areas m^2, angles degrees."""

    n_electrodes: int
    areas: list[float]
    requested_areas: list[float]
    area_max_rel_error: float
    area_cv: float
    spacing_max_rel_dev: float
    spacing: dict[str, list[float]] = field(default_factory=dict)
    centre_max_distance: float = 0.0
    min_gap: float = 0.0
    shared_vertices: int = 0
    all_simply_connected: bool = True
    outline_max_error: float = 0.0
    n_faces: list[int] = field(default_factory=list)
    min_angle_electrodes: float = 0.0
    min_angle_surface: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict."""
        return asdict(self)


def ring_spacing(surface: TriSurface, centres: np.ndarray, z: float) -> np.ndarray:
    """Arc lengths between consecutive centres along the cut of ``surface`` at ``z``.

    The loop direction is chosen so that the centres, in the given order, go once around.

    Returns
    -------
    ndarray of shape (n,)
        ``gap[j]`` from centre ``j`` to ``j + 1`` (the last one back to the first), metres.
    """
    per = perimeter_at(surface.points, surface.faces, z)
    s = per.arc_position(centres)
    length = per.length
    fwd = np.mod(np.diff(s, append=s[:1]), length)
    bwd = np.mod(-np.diff(s, append=s[:1]), length)
    return fwd if abs(fwd.sum() - length) <= abs(bwd.sum() - length) else bwd


def _loops(faces: np.ndarray) -> int:
    if faces.size == 0:
        return 0
    e = faces[:, TRI_EDGES].reshape(-1, 2)
    _, first, c = np.unique(
        face_keys(e, int(faces.max()) + 1), return_index=True, return_counts=True
    )
    b = np.sort(e[first[c == 1]], axis=1)  # edges of one face: the patch boundary
    if b.size == 0:
        return 0
    ids, inv = np.unique(b, return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = sp.coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(ids.size, ids.size))
    return int(connected_components(g, directed=False)[0])


def electrode_report(surface: TriSurface, infos: Sequence[ElectrodeInfo]) -> ElectrodeReport:
    """Measure imprinted electrodes on their surface.

    Parameters
    ----------
    surface : TriSurface
        The imprinted surface (markers ``k`` on electrode ``k``).
    infos : sequence of ElectrodeInfo

    Returns
    -------
    ElectrodeReport
    """
    n = len(infos)
    m = surface.markers
    fa = surface.face_areas
    areas = np.array([fa[m == i.number].sum() for i in infos])
    req = np.array([i.shape.area for i in infos])
    cen = np.array([i.centre for i in infos])
    _, _, dist = closest_point_on_surface(surface.points, surface.faces, cen)
    # Spacing per ring plane (a zig-zag belt has two planes per ring).
    spacing: dict[str, list[float]] = {}
    worst = 0.0
    groups: dict[tuple[int, float], list[int]] = {}
    for j, i in enumerate(infos):
        if i.ring:
            z = i.plane_z if i.plane_z is not None else round(float(i.centre[2]), 4)
            groups.setdefault((i.ring, z), []).append(j)
    for (ring, z), idx in sorted(groups.items()):
        if len(idx) < 2:
            continue
        gaps = ring_spacing(surface, cen[idx], z)
        spacing[f"ring {ring} z={z * 1000:.1f}mm"] = gaps.tolist()
        worst = max(worst, float(np.abs(gaps / gaps.mean() - 1).max()))
    # Gaps between electrodes: nearest vertices of two different electrodes.
    node_sets = [np.unique(surface.faces[m == i.number]) for i in infos]
    all_nodes = np.concatenate(node_sets)
    owner = np.repeat(np.arange(n), [s.size for s in node_sets])
    shared = int(all_nodes.size - np.unique(all_nodes).size)
    min_gap = np.inf
    for j in range(n):  # one KD-tree query per electrode
        other = owner != j
        if other.any():
            d, _ = cKDTree(surface.points[all_nodes[other]]).query(surface.points[node_sets[j]])
            min_gap = min(min_gap, float(d.min()))
    simple = all(_loops(surface.faces[m == i.number]) == 1 for i in infos)
    ang = triangle_min_angles(surface.points, surface.faces)
    return ElectrodeReport(
        n_electrodes=n,
        areas=areas.tolist(),
        requested_areas=req.tolist(),
        area_max_rel_error=float(np.abs(areas / req - 1).max()) if n else 0.0,
        area_cv=float(areas.std() / areas.mean()) if n else 0.0,
        spacing_max_rel_dev=worst,
        spacing=spacing,
        centre_max_distance=float(dist.max()) if n else 0.0,
        min_gap=float(min_gap) if n > 1 else float("inf"),
        shared_vertices=shared,
        all_simply_connected=bool(simple),
        outline_max_error=float(max((i.outline_error for i in infos), default=0.0)),
        n_faces=[int((m == i.number).sum()) for i in infos],
        min_angle_electrodes=float(ang[m > 0].min()) if np.any(m > 0) else 0.0,
        min_angle_surface=float(ang.min()),
    )
