"""thoraxmesh.solver: EIDORS-compatible finite-element EIT numerics on plain arrays.

The model types live in :mod:`solver.model`; the numerical entry points
(``forward``, ``jacobian``, ``coarse2fine``, ``reconstruct``) are re-exported here as the
modules that implement them land.
"""

from solver.errors import ConductivityError, ModelError, SolverError
from solver.model import Electrode, ForwardModel, InverseModel, Stimulation, boundary_faces

__all__ = [
    "ConductivityError",
    "Electrode",
    "ForwardModel",
    "InverseModel",
    "ModelError",
    "SolverError",
    "Stimulation",
    "boundary_faces",
]
