"""Write meshes and surfaces: VTU and Gmsh through meshio, STL; every write is atomic.

A file is first written to a temporary name in the destination folder and then moved over
the destination (:func:`meshgen.io.atomic.atomic_path`), so a reader never sees a
half-written file and an interrupted run leaves the previous version in place.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import meshio
import numpy as np

from meshgen.io.atomic import atomic_path
from meshgen.types import TetMesh, TriSurface

__all__ = [
    "tetmesh_to_meshio",
    "write_msh",
    "write_stl",
    "write_tetmesh",
    "write_tetmesh_vtu",
]

#: Physical-group id offset for boundary triangles in Gmsh files: marker k -> 100 + k,
#: so that triangle groups never collide with the region ids of the tets.
MSH_BOUNDARY_OFFSET = 100


def tetmesh_to_meshio(mesh: TetMesh, *, with_boundary: bool = False) -> meshio.Mesh:
    """The tet mesh as a :class:`meshio.Mesh`; cell data ``region`` (and ``marker``).

    With ``with_boundary`` the boundary triangles are a second cell block; their
    ``region`` is 0 and ``marker`` the surface marker, the tets' ``marker`` is -1.
    """
    cells = [("tetra", mesh.elems)]
    region = [mesh.elem_regions]
    marker = [np.full(mesh.elems.shape[0], -1, dtype=np.int64)]
    if with_boundary:
        cells.append(("triangle", mesh.boundary))
        region.append(np.zeros(mesh.boundary.shape[0], dtype=np.int64))
        marker.append(mesh.boundary_markers)
    data = {"region": region}
    if with_boundary:
        data["marker"] = marker
    return meshio.Mesh(mesh.nodes, cells, cell_data=data)


def _write(path: str | Path, mesh: meshio.Mesh, fmt: str, **kw) -> None:
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=fmt, **kw)


def write_tetmesh_vtu(path: str | Path, mesh: TetMesh) -> None:
    """Write a meshgen tet mesh as VTU, atomically.

    Tets carry cell data ``region`` (label id), the boundary triangles ``marker`` (0 skin,
    ``k`` electrode ``k``). For a solver :class:`~solver.model.ForwardModel` use
    :func:`eidors_bridge.meshes.meshio_io.write_model_vtu`.

    Parameters
    ----------
    path : str or Path
        Output ``.vtu`` file; missing folders are created.
    mesh : TetMesh
        Coordinates in metres.
    """
    _write(path, tetmesh_to_meshio(mesh, with_boundary=True), "vtu")


def write_msh(path: str | Path, mesh: TetMesh) -> None:
    """Gmsh 2.2 (ASCII) file: tets with physical id = region, boundary triangles with
    physical id ``100 + marker`` (100 skin, 100 + k electrode k)."""
    m = tetmesh_to_meshio(mesh, with_boundary=True)
    phys = [mesh.elem_regions, MSH_BOUNDARY_OFFSET + mesh.boundary_markers]
    m.cell_data = {"gmsh:physical": phys, "gmsh:geometrical": phys}
    _write(path, m, "gmsh22", binary=False)


def write_stl(path: str | Path, surface: TriSurface) -> None:
    """Binary STL of a surface (metres)."""
    m = meshio.Mesh(surface.points, [("triangle", surface.faces)])
    _write(path, m, "stl", binary=True)


_WRITERS: dict[str, Callable[[str | Path, TetMesh], None]] = {
    ".vtu": write_tetmesh_vtu,
    ".msh": write_msh,
}


def write_tetmesh(path: str | Path, mesh: TetMesh) -> None:
    """Write ``mesh`` in the format given by the extension (.vtu or .msh)."""
    suffix = Path(path).suffix.lower()
    if suffix not in _WRITERS:
        raise ValueError(
            f"unknown mesh format {suffix!r} for {path}; choose one of {sorted(_WRITERS)}"
        )
    _WRITERS[suffix](path, mesh)
