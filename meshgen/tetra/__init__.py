"""Forward and inverse tetrahedral meshes through TetGen.

``mesh`` builds the fine forward mesh (organs as regions) and the coarse inverse mesh;
``run`` runs TetGen in a forked child with its C-level output captured.
"""

from meshgen.tetra.mesh import (
    ThoraxMeshes,
    build_forward_mesh,
    build_inverse_mesh,
    build_meshes,
    capture_c_stdout,
    interior_point,
    mesh_labels,
    tetrahedralize,
    volume_comparison,
)

__all__ = [
    "ThoraxMeshes",
    "build_forward_mesh",
    "build_inverse_mesh",
    "build_meshes",
    "capture_c_stdout",
    "interior_point",
    "mesh_labels",
    "tetrahedralize",
    "volume_comparison",
]
