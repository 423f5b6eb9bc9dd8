"""thoraxmesh.eidors_bridge: EIDORS .mat structs both ways, GNU Octave + EIDORS cross-checks,
and the ``thoraxmesh`` command line.

>>> from eidors_bridge import read_mat, write_mat  # doctest: +SKIP
>>> variables = read_mat("model.mat")  # doctest: +SKIP
"""

from eidors_bridge.errors import BridgeError, FormatError, OctaveError
from eidors_bridge.matfile import (
    read_forward_model,
    read_inverse_model,
    read_mat,
    write_mat,
)
from eidors_bridge.types import Data, Image, StructArray

__all__ = [
    "BridgeError",
    "Data",
    "FormatError",
    "Image",
    "OctaveError",
    "StructArray",
    "read_forward_model",
    "read_inverse_model",
    "read_mat",
    "write_mat",
]
