"""Meshes in other tools' formats: meshio (VTU, Gmsh, ...) both ways, VTU time series."""

from eidors_bridge.meshes.meshio_io import (
    REGION_KEYS,
    mesh_to_forward_model,
    read_mesh,
    write_model_vtu,
)
from eidors_bridge.meshes.vtu_series import (
    write_vtu_series,
)

__all__ = [
    "REGION_KEYS",
    "mesh_to_forward_model",
    "read_mesh",
    "write_model_vtu",
    "write_vtu_series",
]
