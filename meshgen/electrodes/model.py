"""Electrodes of a tetrahedral mesh: marked boundary faces to solver electrodes.

TetGen carries the surface markers to ``TetMesh.boundary_markers`` (it may split an
electrode triangle into several coplanar ones, which changes neither the area nor the
marker), so electrode ``k`` is exactly the set of boundary faces with marker ``k``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from meshgen.electrodes.imprint import ElectrodeInfo
from meshgen.electrodes.layout import DEFAULT_CONTACT_IMPEDANCE
from meshgen.errors import ElectrodeError
from meshgen.types import TetMesh
from solver.model import Electrode

__all__ = ["electrode_faces", "electrodes_from_mesh", "mesh_electrode_infos"]


def electrode_faces(boundary: np.ndarray, markers: np.ndarray, n_elec: int) -> list[np.ndarray]:
    """Boundary faces of each electrode ``1..n_elec``.

    Parameters
    ----------
    boundary : ndarray of shape (n_bdy, 3)
    markers : ndarray of shape (n_bdy,)
    n_elec : int

    Returns
    -------
    list of ndarray of shape (f_k, 3)

    Raises
    ------
    ElectrodeError
        If an electrode has no face (e.g. lost in tetrahedralisation).

    Examples
    --------
    >>> f = electrode_faces(np.array([[0, 1, 2], [1, 2, 3]]), np.array([0, 1]), 1)
    >>> f[0].tolist()
    [[1, 2, 3]]
    """
    boundary = np.asarray(boundary, dtype=np.int64)
    markers = np.asarray(markers, dtype=np.int64)
    order = np.argsort(markers, kind="stable")
    ms = markers[order]
    lo = np.searchsorted(ms, np.arange(1, n_elec + 1), side="left")
    hi = np.searchsorted(ms, np.arange(1, n_elec + 1), side="right")
    empty = np.flatnonzero(hi == lo) + 1
    if empty.size:
        raise ElectrodeError(
            f"electrode(s) {empty.tolist()} have no boundary faces in the mesh; the surface "
            "markers were lost (tetrahedralise with facet markers and boundary preservation)"
        )
    return [boundary[order[a:b]] for a, b in zip(lo, hi, strict=True)]


def electrodes_from_mesh(
    mesh: TetMesh,
    n_elec: int | None = None,
    z_contact: float | Sequence[float] = DEFAULT_CONTACT_IMPEDANCE,
    infos: Sequence[ElectrodeInfo] | None = None,
) -> list:
    """Solver electrodes (complete electrode model) from a mesh's marked boundary.

    Parameters
    ----------
    mesh : TetMesh
        ``boundary_markers`` hold electrode numbers (0 elsewhere).
    n_elec : int, optional
        Number of electrodes; default the largest marker (or ``len(infos)``).
    z_contact : float or sequence of float
        Contact impedance in ohm m^2, one for all or one per electrode; ignored where
        ``infos`` are given (their ``z_contact`` is used).
    infos : sequence of ElectrodeInfo, optional
        For contact impedances and names (``"ring r electrode k"``).

    Returns
    -------
    list of solver.model.Electrode
        Faces = the boundary faces with marker ``k``; nodes = exactly their union.

    Raises
    ------
    ElectrodeError
        Missing electrodes or a wrong number of contact impedances.
    """
    if n_elec is None:
        n_elec = len(infos) if infos is not None else int(mesh.boundary_markers.max(initial=0))
    if n_elec < 1:
        raise ElectrodeError("the mesh has no electrode faces (all boundary markers are 0)")
    if infos is not None:
        if len(infos) != n_elec:
            raise ElectrodeError(f"{len(infos)} electrode descriptions for {n_elec} electrodes")
        zc = [i.z_contact for i in infos]
        names = [
            f"ring {i.ring} electrode {i.number}" if i.ring else f"electrode {i.number}"
            for i in infos
        ]
    else:
        zc = np.atleast_1d(np.asarray(z_contact)).ravel()
        if zc.size == 1:
            zc = np.repeat(zc, n_elec)
        zc = zc.tolist()
        if len(zc) != n_elec:
            raise ElectrodeError(
                f"{len(zc)} contact impedances for {n_elec} electrodes; give one or one each"
            )
        names = [f"electrode {k}" for k in range(1, n_elec + 1)]
    faces = electrode_faces(mesh.boundary, mesh.boundary_markers, n_elec)
    return [
        Electrode(nodes=np.unique(f), faces=f, z_contact=z, name=nm)
        for f, z, nm in zip(faces, zc, names, strict=True)
    ]


def mesh_electrode_infos(mesh: TetMesh, infos: Sequence[ElectrodeInfo]) -> list[ElectrodeInfo]:
    """The descriptions with area and face count measured on the mesh's boundary.

    Raises
    ------
    ElectrodeError
        If an electrode is missing from the mesh.
    """
    faces = electrode_faces(mesh.boundary, mesh.boundary_markers, len(infos))
    out = []
    for info, f in zip(infos, faces, strict=True):
        p = mesh.nodes[f]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        out.append(replace(info, area=float(area.sum()), n_faces=int(f.shape[0])))
    return out
