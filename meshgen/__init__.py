"""thoraxmesh.meshgen: chest CT to segmentation, surfaces, tetrahedral meshes and electrodes."""

from meshgen.errors import (
    CTReadError,
    ElectrodeError,
    MeshgenError,
    SegmentationError,
    SurfaceError,
    TetgenError,
)
from meshgen.types import TetMesh, TriSurface, Volume

__all__ = [
    "CTReadError",
    "ElectrodeError",
    "MeshgenError",
    "SegmentationError",
    "SurfaceError",
    "TetMesh",
    "TetgenError",
    "TriSurface",
    "Volume",
]
