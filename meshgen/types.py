"""Data types exchanged between the stages of :mod:`meshgen`.

Coordinate convention, fixed for the whole project: **patient RAS** (NIfTI / nibabel):
``+x`` towards the patient's right, ``+y`` anterior, ``+z`` superior (foot to head).
Volumes keep millimetres (as the CT does); surfaces and tetrahedral meshes are in
**metres**, like every EIDORS model.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from solver.assembly import elem_volumes

__all__ = ["ML", "MM", "TetMesh", "TriSurface", "Volume", "affine_rows", "transform_points"]

#: Metres per millimetre (volume grids) and cubic metres per millilitre (mesh volumes).
MM = 1e-3
ML = 1e-6


def affine_rows(
    points: np.ndarray, matrix: np.ndarray, shift: np.ndarray | None = None
) -> np.ndarray:
    """``(points @ matrix.T + shift).T`` without BLAS: points (n, d) mapped, as (k, n).

    Each output row is ``p[:, 0] * m[a, 0] + p[:, 1] * m[a, 1] + ...`` (then ``+ shift[a]``),
    one rounded multiply and add at a time in that order.  A BLAS product rounds as its
    kernel does: OpenBLAS's gemv and gemm kernels fuse multiplies and adds on CPUs with
    FMA, and the electrode charts made by ``@`` gave the phantom another forward mesh on
    an AMD EPYC than with the kernels without FMA.  So every point map that decides where
    a mesh vertex goes uses this, and a mesh is the same on any CPU.  It is also faster
    for n x 3 points: OpenBLAS spends about 4 times as long starting and syncing its
    threads as computing.

    Parameters
    ----------
    points : ndarray of shape (n, d)
    matrix : ndarray of shape (k, d)
    shift : ndarray of shape (k,), optional

    Returns
    -------
    ndarray of float64, shape (k, n), C-contiguous (what ``map_coordinates`` reads)

    Examples
    --------
    >>> affine_rows(np.array([[1.0, 2.0, 3.0]]), np.eye(3)[::-1], np.array([0.5, 0, 0]))
    array([[3.5],
           [2. ],
           [1. ]])
    """
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(matrix, dtype=np.float64)
    out = np.empty((m.shape[0], p.shape[0]))
    for a in range(m.shape[0]):  # a few output coordinates, each a whole-array expression
        row = out[a]
        np.multiply(p[:, 0], m[a, 0], out=row)
        for j in range(1, m.shape[1]):
            row += p[:, j] * m[a, j]
        if shift is not None:
            row += shift[a]
    return out


def transform_points(
    points: np.ndarray, matrix: np.ndarray, shift: np.ndarray | None = None
) -> np.ndarray:
    """``points @ matrix.T + shift`` as :func:`affine_rows` computes it, shape (n, k).

    For a vector ``v`` of shape (d,), ``transform_points(p, v[None])[:, 0]`` is ``p @ v``.
    """
    return affine_rows(points, matrix, shift).T


@dataclass(frozen=True, eq=False)
class Volume:
    """A 3D image on a regular grid.

    Parameters
    ----------
    data : ndarray of shape (nx, ny, nz)
        Voxel values (HU for CT, label numbers for a segmentation). Readers return the
        axes ordered and flipped to the closest RAS orientation, so that index ``i`` grows
        towards the patient's right, ``j`` anterior and ``k`` towards the head.
    affine : ndarray of shape (4, 4)
        Voxel index ``(i, j, k, 1)`` to RAS millimetres.
    meta : dict
        Provenance (source file, original orientation code, series UID ...).
    """

    data: np.ndarray
    affine: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        affine = np.asarray(self.affine, dtype=np.float64)
        if affine.shape != (4, 4):
            raise ValueError(f"affine must be 4x4, got {affine.shape}")
        object.__setattr__(self, "affine", affine)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid size ``(nx, ny, nz)``."""
        return tuple(int(s) for s in self.data.shape[:3])  # type: ignore[return-value]

    @property
    def spacing(self) -> np.ndarray:
        """Voxel edge lengths in mm, shape ``(3,)``."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def voxel_volume_ml(self) -> float:
        """Volume of one voxel in millilitres."""
        return float(abs(np.linalg.det(self.affine[:3, :3])) / 1000.0)

    def index_to_ras(self, ijk: np.ndarray) -> np.ndarray:
        """Map voxel indices ``(..., 3)`` (float allowed) to RAS millimetres."""
        ijk = np.asarray(ijk, dtype=np.float64)
        flat = ijk.reshape(-1, 3)
        return transform_points(flat, self.affine[:3, :3], self.affine[:3, 3]).reshape(ijk.shape)

    def with_data(self, data: np.ndarray, **meta: Any) -> Volume:
        """Same grid, other voxel values."""
        return replace(self, data=data, meta={**self.meta, **meta})


@dataclass(frozen=True, eq=False)
class TriSurface:
    """A triangulated surface.

    Parameters
    ----------
    points : ndarray of shape (n_points, 3)
        Vertex coordinates in metres (RAS).
    faces : ndarray of shape (n_faces, 3)
        Triangles, 0-based, oriented with outward normals (right-hand rule).
    markers : ndarray of shape (n_faces,)
        Integer tag per triangle; TetGen carries it to the boundary faces of the tet mesh.
        ``0`` is plain skin / organ surface, ``k >= 1`` electrode number ``k``.
    name : str
        What the surface bounds, e.g. ``"thorax"``, ``"right_lung"``.
    """

    points: np.ndarray
    faces: np.ndarray
    markers: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        tri = np.asarray(self.faces, dtype=np.int64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (n, 3), got {pts.shape}")
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"faces must be (m, 3), got {tri.shape}")
        markers = (
            np.zeros(tri.shape[0], dtype=np.int64)
            if self.markers is None
            else np.asarray(self.markers, dtype=np.int64).ravel()
        )
        if markers.shape[0] != tri.shape[0]:
            raise ValueError(f"{markers.shape[0]} markers for {tri.shape[0]} faces")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "faces", tri)
        object.__setattr__(self, "markers", markers)

    @property
    def face_areas(self) -> np.ndarray:
        """Area of every triangle in m^2."""
        p = self.points[self.faces]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    @property
    def enclosed_volume(self) -> float:
        """Signed volume enclosed (m^3); positive for outward orientation."""
        p = self.points[self.faces]
        return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


@dataclass(frozen=True, eq=False)
class TetMesh:
    """A tetrahedral mesh with regions and tagged boundary faces.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, 3)
        Coordinates in metres (RAS).
    elems : ndarray of shape (n_elems, 4)
        Tetrahedra, 0-based, positively oriented.
    elem_regions : ndarray of shape (n_elems,)
        Region id of every tet, the label values of :mod:`meshgen.labels`
        (1 soft tissue, 2 right lung, 3 left lung, ...).
    boundary : ndarray of shape (n_bdy, 3)
        Outer boundary triangles.
    boundary_markers : ndarray of shape (n_bdy,)
        The surface marker each boundary triangle came from (0 skin, ``k`` electrode ``k``).
    """

    nodes: np.ndarray
    elems: np.ndarray
    elem_regions: np.ndarray
    boundary: np.ndarray
    boundary_markers: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", np.asarray(self.nodes, dtype=np.float64))
        object.__setattr__(self, "elems", np.asarray(self.elems, dtype=np.int64))
        object.__setattr__(self, "elem_regions", np.asarray(self.elem_regions, dtype=np.int64))
        object.__setattr__(self, "boundary", np.asarray(self.boundary, dtype=np.int64))
        object.__setattr__(
            self, "boundary_markers", np.asarray(self.boundary_markers, dtype=np.int64)
        )

    @property
    def volumes(self) -> np.ndarray:
        """Signed volume of every tet in m^3."""
        return elem_volumes(self.nodes, self.elems, signed=True)
