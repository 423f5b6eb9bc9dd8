"""EIDORS ``.mat`` files: MATLAB v7 (scipy) and v7.3 (HDF5), structs both ways.

``v7`` / ``v73`` read and write the plain-value form of a file; ``structs`` dispatches on an
EIDORS struct's ``type`` (``fwd_struct``, ``electrode_struct`` for the model parts);
``index`` turns 1-based EIDORS indices into checked 0-based arrays; ``matfile`` is the
public face: :func:`read_mat`, :func:`write_mat`.
"""

from eidors_bridge.mat.matfile import (
    V7_LIMIT_BYTES,
    read_forward_model,
    read_inverse_model,
    read_mat,
    read_plain,
    write_mat,
    write_plain,
)

__all__ = [
    "V7_LIMIT_BYTES",
    "read_forward_model",
    "read_inverse_model",
    "read_mat",
    "read_plain",
    "write_mat",
    "write_plain",
]
