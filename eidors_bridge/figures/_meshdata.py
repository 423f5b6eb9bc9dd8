"""What the 3D figures need of a mesh, from either a ``TetMesh`` or a ``ForwardModel``.

Both carry the same geometry under different names: :class:`meshgen.types.TetMesh` has
``elem_regions`` (label ids) and ``boundary_markers``; :class:`solver.model.ForwardModel`
has named ``regions`` and :class:`~solver.model.Electrode` faces. :func:`mesh_data`
brings either to one small record.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from eidors_bridge.figures._output import FigureError
from eidors_bridge.meshes.meshio_io import region_label_ids
from meshgen import labels as L
from meshgen.types import TetMesh
from solver.model import ForwardModel
from solver.topology import TET_FACES, face_keys

__all__ = ["MeshData", "electrode_frames", "mesh_data", "subset_boundary"]


@dataclass(frozen=True, eq=False)
class MeshData:
    """Geometry, regions and electrodes of a tet mesh (metres, 0-based).

    ``regions`` holds label ids (:mod:`meshgen.labels`), ``markers`` the electrode number
    (1-based) of each boundary face or 0, ``electrodes`` the faces of electrode ``k + 1``
    at position ``k``.
    """

    nodes: np.ndarray
    elems: np.ndarray
    regions: np.ndarray
    boundary: np.ndarray
    markers: np.ndarray
    electrodes: tuple[np.ndarray, ...]

    @cached_property
    def centroids(self) -> np.ndarray:
        """Tet centroids ``(n_elems, 3)``, metres (computed once; several figures ask)."""
        return self.nodes[self.elems].mean(axis=1)

    @cached_property
    def frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`electrode_frames` of this mesh, computed once."""
        return _electrode_frames(self)

    @cached_property
    def _outer(self) -> tuple[np.ndarray, np.ndarray]:
        """Owner tet of every boundary face, and the sorted face keys to look faces up."""
        faces, owner = subset_boundary(self.elems)
        keys = face_keys(faces, self.nodes.shape[0])
        order = np.argsort(keys)
        return owner[order], keys[order]

    def face_owners(self, faces: np.ndarray) -> np.ndarray:
        """The tet each of ``faces`` ``(k, 3)`` bounds the mesh with, ``-1`` for a face that
        is not on the boundary."""
        owner, keys = self._outer
        if keys.size == 0 or len(faces) == 0:
            return np.full(len(faces), -1, dtype=np.int64)
        fk = face_keys(np.asarray(faces), self.nodes.shape[0])
        pos = np.minimum(np.searchsorted(keys, fk), keys.size - 1)
        return np.where(keys[pos] == fk, owner[pos], -1)


def subset_boundary(
    elems: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Triangles that bound a set of tets, and the tet each belongs to.

    Parameters
    ----------
    elems : ndarray of shape (n_elems, 4)
    mask : ndarray of bool, shape (n_elems,), optional
        Tets of the set; default all.

    Returns
    -------
    faces : ndarray of shape (k, 3)
        Outward for positively oriented tets.
    owner : ndarray of shape (k,)
        Index of the tet each face belongs to.

    Examples
    --------
    >>> faces, owner = subset_boundary(np.array([[0, 1, 2, 3], [1, 2, 3, 4]]))
    >>> faces.shape, sorted(set(owner.tolist()))
    ((6, 3), [0, 1])
    """
    elems = np.asarray(elems, dtype=np.int64)
    idx = np.arange(elems.shape[0]) if mask is None else np.flatnonzero(mask)
    if idx.size == 0:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    faces = elems[idx][:, TET_FACES].reshape(-1, 3)
    owner = np.repeat(idx, 4)
    keys = face_keys(faces, int(elems.max()) + 1)
    _, first, counts = np.unique(keys, return_index=True, return_counts=True)
    once = first[counts == 1]
    return faces[once], owner[once]


#: The record of each mesh still alive: the figures of a build draw the same two (the
#: forward mesh and model) several times, and the record keeps what it computed once.
_MESH_DATA: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def mesh_data(mesh: TetMesh | ForwardModel | MeshData) -> MeshData:
    """Normalise a ``TetMesh`` or a 3D ``ForwardModel`` to :class:`MeshData`.

    The same record for the same (immutable) mesh object while it lives.

    Raises
    ------
    FigureError
        For a 2D model or another type.
    """
    if isinstance(mesh, MeshData):
        return mesh
    md = _MESH_DATA.get(mesh) if isinstance(mesh, TetMesh | ForwardModel) else None
    if md is None:
        md = _mesh_data(mesh)
        _MESH_DATA[mesh] = md
    return md


def _mesh_data(mesh: TetMesh | ForwardModel) -> MeshData:
    if isinstance(mesh, TetMesh):
        nodes, elems = mesh.nodes, mesh.elems
        regions = mesh.elem_regions
        boundary, markers = mesh.boundary, mesh.boundary_markers
        if boundary.size == 0:
            boundary, _ = subset_boundary(elems)
            markers = np.zeros(boundary.shape[0], dtype=np.int64)
        n_el = int(markers.max(initial=0))
        electrodes = tuple(boundary[markers == k] for k in range(1, n_el + 1))
    elif isinstance(mesh, ForwardModel):
        if mesh.dim != 3:
            raise FigureError(f"figures need a 3D model, got a {mesh.dim}D one")
        nodes, elems, boundary = mesh.nodes, mesh.elems, mesh.boundary
        regions = region_label_ids(mesh, default=L.SOFT_TISSUE)
        electrodes = tuple(e.faces for e in mesh.electrodes)
        markers = np.zeros(boundary.shape[0], dtype=np.int64)
        keys = face_keys(boundary, mesh.n_nodes)
        order = np.argsort(keys)
        for k, faces in enumerate(electrodes, start=1):
            if faces.size == 0:
                continue
            fk = face_keys(faces, mesh.n_nodes)
            pos = np.searchsorted(keys, fk, sorter=order)
            pos = order[np.minimum(pos, order.size - 1)]
            hit = keys[pos] == fk
            markers[pos[hit]] = k
    else:
        raise FigureError(
            f"expected a meshgen TetMesh or a solver ForwardModel, got {type(mesh).__name__}"
        )
    if elems.ndim != 2 or elems.shape[1] != 4:
        raise FigureError(f"elems must be tetrahedra (n, 4), got shape {elems.shape}")
    return MeshData(nodes, elems, np.asarray(regions, dtype=np.int64), boundary, markers,
                    electrodes)  # fmt: skip


def electrode_frames(md: MeshData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, outward unit normal and area of every electrode.

    Returns
    -------
    centres : ndarray of shape (n_elec, 3)
        Area-weighted centroid of the electrode's faces, metres (NaN for point electrodes).
    normals : ndarray of shape (n_elec, 3)
        Mean outward normal (away from the tets that own the faces).
    areas : ndarray of shape (n_elec,)
        m^2.
    """
    return tuple(a.copy() for a in md.frames)  # type: ignore[return-value]


def _electrode_frames(md: MeshData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(md.electrodes)
    centres = np.full((n, 3), np.nan)
    normals = np.full((n, 3), np.nan)
    areas = np.zeros(n)
    if n == 0:
        return centres, normals, areas
    cent = md.centroids
    for k, ef in enumerate(md.electrodes):
        if ef.size == 0:
            continue
        p = md.nodes[ef]
        fc = p.mean(axis=1)
        av = 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        own = md.face_owners(ef)
        inward = np.where((own >= 0)[:, None], cent[np.maximum(own, 0)] - fc, 0.0)
        # Flip each face's area vector so that it points away from its own tet.
        av *= np.where(np.einsum("ij,ij->i", av, inward) > 0, -1.0, 1.0)[:, None]
        a = np.linalg.norm(av, axis=1)
        areas[k] = a.sum()
        centres[k] = (fc * a[:, None]).sum(axis=0) / max(a.sum(), 1e-300)
        nv = av.sum(axis=0)
        normals[k] = nv / max(np.linalg.norm(nv), 1e-300)
    return centres, normals, areas
